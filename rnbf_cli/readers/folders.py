"""Shared machinery for image-folder formats: a list of (stamp, depth file, colour file, pose)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rnbf_cli.errors import InputError
from rnbf_cli.geometry.camera import Intrinsics
from rnbf_cli.readers.base import DropLog, Frame, Reader, ReadOptions, check_image_sizes, clean_depth, select_indices
from rnbf_cli.readers.images import read_color_file, read_depth_file


@dataclass
class FolderEntry:
    stamp: float
    depth: Path
    color: Path | None
    pose: np.ndarray


def load_intrinsics_file(path: Path, width: int | None = None, height: int | None = None) -> Intrinsics:
    """A 3x3 K (7-Scenes style) or one line 'fx fy cx cy [width height]'."""
    try:
        vals = np.loadtxt(path, dtype=np.float64).reshape(-1)
    except Exception as err:
        raise InputError(f"{path}: cannot parse intrinsics ({err})") from None
    if vals.size == 9:
        fx, fy, cx, cy = vals[0], vals[4], vals[2], vals[5]
    elif vals.size in (4, 6):
        fx, fy, cx, cy = vals[:4]
        if vals.size == 6:
            width, height = int(vals[4]), int(vals[5])
    else:
        raise InputError(f"{path}: intrinsics need 9 values (3x3 K) or 'fx fy cx cy [w h]'; got {vals.size}")
    return Intrinsics(int(width or 0), int(height or 0), float(fx), float(fy), float(cx), float(cy))


def load_matrix_poses(path: Path) -> np.ndarray:
    """One 4x4 row-major camera-to-world matrix per line (16 floats), as in NICE-SLAM's traj.txt."""
    try:
        vals = np.loadtxt(path, dtype=np.float64, ndmin=2)
    except Exception as err:
        raise InputError(f"{path}: cannot parse poses ({err})") from None
    if vals.shape[1] != 16:
        raise InputError(f"{path}: expected 16 floats per line (a 4x4 matrix), got {vals.shape[1]}")
    return vals.reshape(-1, 4, 4)


class FolderReader(Reader):
    """A reader over FolderEntry items; subclasses only parse their layout into entries."""

    def __init__(
        self,
        root: Path,
        entries: list[FolderEntry],
        intrinsics: Intrinsics | None,
        depth_scale: float,
        opts: ReadOptions,
        drops: DropLog | None = None,
        depth_invalid_value: int | None = None,
    ):
        self.root = Path(root)
        self.opts = opts
        self.drops = drops or DropLog()
        self.depth_scale = float(depth_scale)
        self.depth_invalid = depth_invalid_value
        if opts.intrinsics is not None:
            intrinsics = opts.intrinsics
        if intrinsics is None:
            raise InputError(f"{root}: no camera intrinsics found; pass --intrinsics 'fx fy cx cy'")
        bad = [e for e in entries if not np.all(np.isfinite(e.pose))]
        if bad:
            self.drops.drop("non-finite pose", len(bad))
        entries = [e for e in entries if np.all(np.isfinite(e.pose))]
        stamps = np.array([e.stamp for e in entries])
        self.entries = [entries[i] for i in select_indices(stamps, opts)]
        if not self.entries:
            raise InputError(f"{root}: no frames left to read (after pose matching and --start/--end/--every)")
        if intrinsics.width == 0:  # size from the first depth image
            h, w = read_depth_file(self.entries[0].depth, self.depth_scale).shape
            intrinsics = Intrinsics(w, h, intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy)
        self.intrinsics = intrinsics
        # Integer sources are stored at their own scale (lossless); float sources get the default.
        self.lossless_depth_scale = None if self.entries[0].depth.suffix == ".npy" else self.depth_scale

    def __len__(self) -> int:
        return len(self.entries)

    def __getitem__(self, i: int) -> Frame:
        e = self.entries[i]
        depth = read_depth_file(e.depth, self.depth_scale)
        if self.depth_invalid is not None:  # the format's own "no reading" value: zeroed, and counted
            invalid = depth == np.float32(self.depth_invalid / self.depth_scale)
            depth[invalid] = 0.0
            self.drops.invalid_depth_pixels += int(invalid.sum())
        depth = clean_depth(depth, self.drops)
        rgb = read_color_file(e.color) if e.color is not None else None
        check_image_sizes(depth, rgb, self.intrinsics, str(e.depth), str(e.color), "the sequence is")
        return Frame(i, e.stamp, depth, e.pose.copy(), self.intrinsics, rgb, name=e.depth.name)

    def describe(self) -> dict:
        stamps = [e.stamp for e in self.entries]
        return {
            "format": self.format_name,
            "path": str(self.root),
            "frames": len(self),
            "duration_s": round(stamps[-1] - stamps[0], 6) if stamps else 0.0,
            "intrinsics": self.intrinsics.to_dict(),
            "depth_scale": self.depth_scale,
            "has_color": self.entries[0].color is not None,
            "dropped": dict(self.drops.dropped),
        }
