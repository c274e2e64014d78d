"""Visible-region points: samples along the rays of frames seen, in observed free space."""

from __future__ import annotations

import numpy as np

from rnbf_cli.geometry.camera import pixel_directions


def sample_on_rays(
    pose, dirs: np.ndarray, depth: np.ndarray, ok: np.ndarray, n: int, near: float, band: float, rng
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """n points on random rays of one frame (pixels where `ok`), uniform in depth from `near` to
    `band` behind the surface `depth`: (world points, their depth, the ray's surface depth)."""
    idx = np.nonzero(ok)[0]
    if not len(idx):
        return None
    pix = rng.choice(idx, n)
    z = rng.uniform(near, depth[pix] + band)
    return pose[:3, 3] + (dirs[pix] * z[:, None]) @ pose[:3, :3].T, z, depth[pix]


def points_along_rays(dataset, frames, per_frame: int = 300, near: float = 0.07, seed: int = 0, pixel_filter=None) -> np.ndarray:
    """World points uniformly between `near` and the measured depth on random valid pixels.

    `pixel_filter(i, depth) -> bool mask` restricts which pixels are used (e.g. not the floor).
    """
    rng = np.random.default_rng(seed)
    dirs = pixel_directions(dataset.intrinsics).reshape(-1, 3)
    out = []
    for i in frames:
        d = dataset.depth(i).reshape(-1)
        ok = d > near
        if pixel_filter is not None:
            ok &= pixel_filter(i, d.reshape(dataset.intrinsics.height, dataset.intrinsics.width)).reshape(-1)
        got = sample_on_rays(dataset.poses[i], dirs, d, ok, per_frame, near, 0.0, rng)
        if got is not None:
            out.append(got[0])
    return np.concatenate(out)
