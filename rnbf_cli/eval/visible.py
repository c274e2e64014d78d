"""Visible-region points: samples along the rays of frames seen, in observed free space."""

from __future__ import annotations

import numpy as np

from rnbf_cli.geometry.camera import pixel_directions


def points_along_rays(dataset, frames, per_frame: int = 300, near: float = 0.07, seed: int = 0,
                      pixel_filter=None) -> np.ndarray:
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
        idx = np.nonzero(ok)[0]
        if not len(idx):
            continue
        pix = rng.choice(idx, per_frame)
        z = near + rng.uniform(0, 1, per_frame) * (d[pix] - near)
        T = dataset.poses[i]
        out.append(T[:3, 3] + (dirs[pix] * z[:, None]) @ T[:3, :3].T)
    return np.concatenate(out)
