"""A generic folder: depth/ (uint16 PNG or float .npy), optional rgb/, poses.txt, intrinsics.

Layout (documented in the README):
  depth/NNNN.png|npy     one file per frame, ordered by the number in its name (0, 5, 10, 100)
  rgb/NNNN.png|jpg       optional, the same numbers (also accepted: color/)
  poses.txt              one camera-to-world 4x4 per line (16 floats), optical frame
  intrinsics.txt         'fx fy cx cy' or a 3x3 K (or --intrinsics)
  timestamps.txt         optional, one time in seconds per line (else index / --fps)
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from rnbf_cli.errors import InputError
from rnbf_cli.readers.base import ReadOptions, check_monotonic
from rnbf_cli.readers.folders import FolderEntry, FolderReader, load_matrix_poses
from rnbf_cli.readers.tum import find_intrinsics

_IMG = (".png", ".jpg", ".jpeg")


_NUMBER = re.compile(r"^(.*?)(\d+(?:\.\d+)?)$")


def numbered(files: list[Path], where: Path) -> list[tuple[float, Path]]:
    """(number, file) in numeric order: every name must be one prefix and a number (frame_0010,
    10, 1.250000), the same prefix throughout, and no number may repeat (10 and 010)."""
    keyed, prefixes = [], set()
    for p in files:
        m = _NUMBER.match(p.stem)
        if m is None:
            raise InputError(f"{p}: file name has no frame number; name frames like 000010{p.suffix}")
        prefixes.add(m.group(1))
        keyed.append((float(m.group(2)), p))
    if len(prefixes) > 1:
        raise InputError(f"{where}: mixed file names (prefixes {sorted(prefixes)}); cannot tell the frame order")
    keyed.sort(key=lambda kp: kp[0])
    dup = [b for a, b in zip(keyed, keyed[1:]) if a[0] == b[0]]
    if dup:
        raise InputError(f"{dup[0][1]}: frame number {dup[0][0]:g} appears twice in {where} (ambiguous order)")
    return keyed


def read_timestamps(path: Path, n: int) -> np.ndarray:
    try:
        stamps = np.loadtxt(path, ndmin=1, dtype=np.float64)
    except ValueError as err:
        raise InputError(f"{path}: not one number per line ({str(err).splitlines()[0][:80]})") from None
    if stamps.ndim != 1 or len(stamps) != n or not np.all(np.isfinite(stamps)):
        raise InputError(f"{path}: {stamps.size} stamps for {n} frames (need one finite time per frame)")
    check_monotonic(stamps, str(path))
    return stamps


class GenericReader(FolderReader):
    format_name = "folder"

    def __init__(self, root: Path, opts: ReadOptions):
        root = Path(root)
        keyed = numbered([p for p in (root / "depth").glob("*") if p.suffix in (".png", ".npy")], root / "depth")
        if not keyed:
            raise InputError(f"{root / 'depth'}: no depth images (.png or .npy)")
        depth = [p for _, p in keyed]
        cdir = next((root / d for d in ("rgb", "color") if (root / d).is_dir()), None)
        ckeyed = numbered([p for p in cdir.glob("*") if p.suffix.lower() in _IMG], cdir) if cdir else []
        if ckeyed and [k for k, _ in ckeyed] != [k for k, _ in keyed]:
            raise InputError(f"{cdir}: its {len(ckeyed)} colour images do not have the numbers of the {len(depth)} depth images")
        colors = [p for _, p in ckeyed]
        if not (root / "poses.txt").exists():
            raise InputError(f"{root}: depth without poses (poses.txt missing)")
        poses = load_matrix_poses(root / "poses.txt")
        if len(poses) != len(depth):
            raise InputError(f"{root / 'poses.txt'}: {len(poses)} poses for {len(depth)} depth images")
        if (root / "timestamps.txt").exists():
            stamps = read_timestamps(root / "timestamps.txt", len(depth))
        else:
            stamps = np.arange(len(depth)) / opts.fps
        entries = [FolderEntry(float(stamps[i]), depth[i], colors[i] if colors else None, poses[i]) for i in range(len(depth))]
        super().__init__(root, entries, find_intrinsics(root), opts.depth_scale or 1000.0, opts)
