"""Score floor masks against ground truth from a mesh: its upward faces at floor height."""

from __future__ import annotations

import numpy as np


def floor_triangles(
    vertices: np.ndarray, triangles: np.ndarray, up=(0, 0, 1), tol: float = 0.05, normal_cos: float = 0.9
) -> np.ndarray:
    """Boolean per triangle: faces up and lies at the floor height.

    The floor height is the lowest height band (5 cm bins) that holds at least a quarter of the
    up-facing area, which skips stray low triangles in scanned meshes.
    """
    up = np.asarray(up, float)
    tri = vertices[triangles]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = np.linalg.norm(n, axis=1)
    facing = (n @ up) > normal_cos * np.maximum(area, 1e-18)
    h = tri.mean(1) @ up
    if not facing.any():
        return facing
    hb = np.floor(h[facing] / 0.05).astype(int)
    w = np.bincount(hb - hb.min(), weights=area[facing])
    band = int(np.nonzero(w >= 0.25 * w.max())[0][0]) + hb.min()
    floor_h = np.average(h[facing][hb == band], weights=area[facing][hb == band])
    return facing & (np.abs(h - floor_h) < tol)


def score_sequence(renderer, poses, intr, cfg) -> dict:
    """Render the mesh at each pose, segment the floor with `cfg`, and pool the scores over all
    frames: floor pixels masked and other pixels masked, against the mesh's floor faces."""
    from rnbf_cli.geometry.normals import depth_normals
    from rnbf_cli.geometry.up import resolve_up
    from rnbf_cli.perception.floor import make_floor

    floor_tri = floor_triangles(renderer.vertices, renderer.triangles)
    seg = make_floor(cfg, 0, resolve_up(cfg.up, np.asarray(poses)))
    t = np.zeros(4)
    for T in poses:
        r = renderer.render(T, intr)
        gt = (r.triangle >= 0) & floor_tri[np.maximum(r.triangle, 0)]
        s = score_mask(seg.mask(r.rgb, r.depth, T, intr, depth_normals(r.depth, intr, T)), gt, r.depth > 0)
        t += [s["floor_masked"] * s["floor_pixels"], s["floor_pixels"], s["other_masked"] * s["other_pixels"], s["other_pixels"]]
    return {"floor_masked": t[0] / t[1], "other_masked": t[2] / t[3], "frames": len(poses)}


def score_mask(pred: np.ndarray, gt: np.ndarray, valid: np.ndarray) -> dict:
    """Recall on floor pixels and false-positive rate on the other valid pixels."""
    pred, gt, valid = pred & valid, gt & valid, valid
    floor, other = gt.sum(), (valid & ~gt).sum()
    return {
        "floor_pixels": int(floor),
        "other_pixels": int(other),
        "floor_masked": float((pred & gt).sum() / max(floor, 1)),
        "other_masked": float((pred & ~gt & valid).sum() / max(other, 1)),
    }
