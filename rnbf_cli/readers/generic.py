"""A generic folder: depth/ (uint16 PNG or float .npy), optional rgb/, poses.txt, intrinsics.

Layout (documented in the README):
  depth/NNNN.png|npy     one file per frame, sorted by name
  rgb/NNNN.png|jpg       optional, same count and order (also accepted: color/)
  poses.txt              one camera-to-world 4x4 per line (16 floats), optical frame
  intrinsics.txt         'fx fy cx cy' or a 3x3 K (or --intrinsics)
  timestamps.txt         optional, one time in seconds per line (else index / --fps)
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rnbf_cli.errors import InputError
from rnbf_cli.readers.base import ReadOptions, check_monotonic
from rnbf_cli.readers.folders import FolderEntry, FolderReader, load_matrix_poses
from rnbf_cli.readers.tum import find_intrinsics

_IMG = (".png", ".jpg", ".jpeg")


class GenericReader(FolderReader):
    format_name = "folder"

    def __init__(self, root: Path, opts: ReadOptions):
        root = Path(root)
        depth = sorted(p for p in (root / "depth").glob("*") if p.suffix in (".png", ".npy"))
        if not depth:
            raise InputError(f"{root / 'depth'}: no depth images (.png or .npy)")
        cdir = next((root / d for d in ("rgb", "color") if (root / d).is_dir()), None)
        colors = sorted(p for p in cdir.glob("*") if p.suffix.lower() in _IMG) if cdir else []
        if colors and len(colors) != len(depth):
            raise InputError(f"{cdir}: {len(colors)} colour images for {len(depth)} depth images")
        if not (root / "poses.txt").exists():
            raise InputError(f"{root}: depth without poses (poses.txt missing)")
        poses = load_matrix_poses(root / "poses.txt")
        if len(poses) != len(depth):
            raise InputError(f"{root / 'poses.txt'}: {len(poses)} poses for {len(depth)} depth images")
        if (root / "timestamps.txt").exists():
            stamps = np.loadtxt(root / "timestamps.txt", ndmin=1)
            if len(stamps) != len(depth):
                raise InputError(f"{root / 'timestamps.txt'}: {len(stamps)} stamps for {len(depth)} frames")
            check_monotonic(stamps, str(root / "timestamps.txt"))
        else:
            stamps = np.arange(len(depth)) / opts.fps
        entries = [FolderEntry(float(stamps[i]), depth[i], colors[i] if colors else None, poses[i])
                   for i in range(len(depth))]
        super().__init__(root, entries, find_intrinsics(root), opts.depth_scale or 1000.0, opts)
