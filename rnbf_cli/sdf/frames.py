"""Training frames as device tensors: masked depth, world normals, pose, pixel directions."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from rnbf_cli.geometry.camera import Intrinsics, pixel_directions


@dataclass
class TrainFrame:
    index: int  # index in the dataset
    timestamp: float
    depth: torch.Tensor  # (H, W) metres; 0 = not supervised (no reading, out of range or floor)
    normals: torch.Tensor | None  # (H, W, 3) world-frame unit normals, 0 where unknown; None: not formed
    pose: torch.Tensor  # (4, 4) camera-to-world
    valid_idx: torch.Tensor  # (M,) flat indices of supervised pixels
    floor_pixels: int = 0
    floor_idx: torch.Tensor | None = None  # flat indices of in-range floor pixels (floor_free_rays > 0)
    floor_depth: torch.Tensor | None = None  # their depth

    @property
    def position(self) -> torch.Tensor:
        return self.pose[:3, 3]

    @property
    def nbytes(self) -> int:
        """What the frame holds in memory (the keyframe budget counts this)."""
        held = (self.depth, self.normals, self.pose, self.valid_idx, self.floor_idx, self.floor_depth)
        return sum(t.numel() * t.element_size() for t in held if t is not None)


class PixelRays:
    """Camera-frame ray directions (z = 1) for one intrinsics, shared by all frames."""

    def __init__(self, intr: Intrinsics, device):
        self.intr = intr
        self.dirs = torch.from_numpy(pixel_directions(intr).reshape(-1, 3).astype(np.float32)).to(device)


def make_train_frame(
    index,
    timestamp,
    depth: np.ndarray,
    normals: np.ndarray | None,
    pose: np.ndarray,
    floor_mask: np.ndarray,
    min_depth: float,
    max_depth: float,
    device,
    keep_floor: bool = False,
) -> TrainFrame:
    """`keep_floor`: also hold the floor pixels' rays, as free-space evidence (floor_free_rays).
    `normals` None: a frame that only feeds the frame cloud (OnlineSDF.observe_frame)."""
    in_range = (depth >= min_depth) & (depth <= max_depth)
    d = np.where(in_range & ~floor_mask, depth, 0).astype(np.float32)
    dt = torch.from_numpy(d).to(device)
    valid = torch.nonzero(dt.reshape(-1) > 0)[:, 0]
    floor_idx = floor_depth = None
    if keep_floor:
        flat = np.flatnonzero(in_range & floor_mask)
        floor_idx = torch.from_numpy(flat).to(device)
        floor_depth = torch.from_numpy(depth.reshape(-1)[flat].astype(np.float32)).to(device)
    return TrainFrame(
        index,
        float(timestamp),
        dt,
        None if normals is None else torch.from_numpy(normals).to(device),
        torch.from_numpy(pose.astype(np.float32)).to(device),
        valid,
        int(floor_mask.sum()),
        floor_idx,
        floor_depth,
    )
