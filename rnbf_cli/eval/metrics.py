"""Metrics, following iSDF: SDF error binned by true distance, gradient cosine distance, and mesh
accuracy / completion / completion ratio / F-score."""

from __future__ import annotations

import numpy as np

BINS = (0.0, 0.1, 0.2, 0.5, 1.0, np.inf)
# The barrier's danger figure: where a robot drives (0.2-1 m from surfaces), the share of points
# whose field is over the truth by more than 5 cm. One rule for `rnbf eval` and the benchmarks.
DANGER_BAND, DANGER_OVER = (0.2, 1.0), 0.05


def danger_band(gt: np.ndarray) -> np.ndarray:
    """The points where a robot drives: |true distance| in [0.2, 1) m."""
    a = np.abs(gt)
    return (a >= DANGER_BAND[0]) & (a < DANGER_BAND[1])


def overestimated_share(pred: np.ndarray, gt: np.ndarray, keep: np.ndarray) -> float:
    """The share of the kept points whose prediction is over the truth by more than 5 cm."""
    return float((pred[keep] - gt[keep] > DANGER_OVER).mean()) if keep.any() else float("nan")


def sdf_errors(pred: np.ndarray, gt: np.ndarray, bins=BINS) -> dict:
    """Mean |error|, signed mean error and the share of overestimates, overall and per |gt| bin."""
    ok = np.isfinite(gt)
    pred, gt = np.asarray(pred, float)[ok], np.asarray(gt, float)[ok]
    e = pred - gt
    out = {
        "l1": float(np.abs(e).mean()) if len(e) else float("nan"),
        "signed": float(e.mean()) if len(e) else float("nan"),
        "overestimated": float((e > 0).mean()) if len(e) else float("nan"),
        "n": int(len(e)),
        "bins": [],
    }
    a = np.abs(gt)
    out["overestimated_5cm"] = overestimated_share(pred, gt, danger_band(gt))
    for lo, hi in zip(bins[:-1], bins[1:]):
        k = (a >= lo) & (a < hi)
        out["bins"].append(
            {
                "from": lo,
                "to": None if np.isinf(hi) else hi,
                "n": int(k.sum()),
                "l1": float(np.abs(e[k]).mean()) if k.any() else None,
                "signed": float(e[k].mean()) if k.any() else None,
            }
        )
    return out


def cosine_distance(pred_grad: np.ndarray, gt_grad: np.ndarray) -> float:
    """Mean 1 - cos between predicted and true gradients (rows with a zero vector are skipped)."""
    a = np.asarray(pred_grad, float)
    b = np.asarray(gt_grad, float)
    na, nb = np.linalg.norm(a, axis=1), np.linalg.norm(b, axis=1)
    ok = (na > 1e-9) & (nb > 1e-9)
    cos = (a[ok] * b[ok]).sum(1) / (na[ok] * nb[ok])
    return float(np.mean(1 - cos)) if ok.any() else float("nan")


def mesh_metrics(ours, gt, threshold: float = 0.05, n: int = 200_000, crop=None, seed: int = 0) -> dict:
    """Accuracy (ours -> GT), completion (GT -> ours), completion ratio and F-score at `threshold`.

    `ours` and `gt` are trimesh meshes; point-to-mesh distances (open3d) over `n` area samples of
    each. `crop(points) -> bool` keeps only samples in the observed region.
    """
    from rnbf_cli.thirdparty import open3d

    o3d = open3d()

    from rnbf_cli.render.raycast import MeshRenderer

    def renderer(m):
        return MeshRenderer(
            o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(m.vertices), o3d.utility.Vector3iVector(m.faces))
        )

    po = ours.sample(n, seed=seed)
    pg = gt.sample(n, seed=seed + 1)
    if crop is not None:
        po, pg = po[crop(po)], pg[crop(pg)]
    d_acc = renderer(gt).unsigned_distance(po)
    d_comp = renderer(ours).unsigned_distance(pg)
    precision = float((d_acc < threshold).mean())
    recall = float((d_comp < threshold).mean())
    f = 2 * precision * recall / max(precision + recall, 1e-12)
    return {
        "accuracy": float(d_acc.mean()),
        "completion": float(d_comp.mean()),
        "completion_ratio": recall,
        "precision": precision,
        "f_score": f,
        "threshold": threshold,
    }
