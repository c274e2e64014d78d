"""The nearest surface point of each sample point, for the batch-distance bounds and the
floor's free-space samples: exact, on a CPU with a k-d tree and on a GPU by brute force."""

from __future__ import annotations

import torch


def nearest_surface(pts: torch.Tensor, surf: torch.Tensor, chunk: int = 2048) -> torch.Tensor:
    """Index of each point's nearest surface point: a k-d tree on a CPU, brute force on a GPU.

    On a CPU the brute force below is memory-bound (one min over a 27,000 x 1,000-3,000 matrix):
    80-300 ms against 12-16 ms for open3d's k-d tree, built anew each step, on one thread of a
    2-core AMD EPYC (see D12). Both are exact; they may differ only
    where two surface points are equally near."""
    if pts.device.type == "cpu":
        from rnbf_cli.geometry.nearest import NearestPoints

        _, idx = NearestPoints(surf.detach().numpy()).query(pts.detach().numpy())
        return torch.from_numpy(idx)
    return nearest_surface_brute(pts, surf, chunk)


def nearest_surface_brute(pts: torch.Tensor, surf: torch.Tensor, chunk: int = 2048) -> torch.Tensor:
    """Index of each point's nearest surface point, brute force (one matmul per chunk: fast on a GPU).

    |p - s|^2 - |p|^2 = -2 p.s + |s|^2, as one plain matmul per chunk of points of [p, 1] with
    [-2 s, |s|^2] (|p|^2 does not change the argmin). The chunk keeps the (chunk x surface)
    matrix in cache: 2048 x 1000 floats is 8 MB, against 33 MB for 8192 rows, which ran at half
    the speed. The caller measures the distance to the chosen point directly, which is exact,
    where the expansion loses ~1 mm to cancellation."""
    s_aug = torch.cat([surf * -2.0, (surf * surf).sum(1, keepdim=True)], dim=1)  # (M, 4)
    p_aug = torch.cat([pts, torch.ones_like(pts[:, :1])], dim=1)
    near = torch.empty(pts.shape[0], dtype=torch.long, device=pts.device)
    for i in range(0, pts.shape[0], chunk):
        near[i : i + chunk] = (p_aug[i : i + chunk] @ s_aug.T).min(dim=1).indices
    return near
