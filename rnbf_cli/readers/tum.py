"""TUM RGB-D layout: rgb.txt, depth.txt, groundtruth.txt (t tx ty tz qx qy qz qw), depth scale 5000."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rnbf_cli.errors import InputError
from rnbf_cli.geometry.poses import PoseMiss, PoseTrack, pose_from_tq
from rnbf_cli.readers.base import DropLog, ReadOptions, check_monotonic
from rnbf_cli.readers.folders import FolderEntry, FolderReader, load_intrinsics_file

INTRINSICS_FILES = ("intrinsics.txt", "camera-intrinsics.txt")


def read_list(path: Path, ncols: int) -> list[list[str]]:
    """Non-comment rows of a TUM list file, each with at least `ncols` fields."""
    if not path.exists():
        raise InputError(f"{path}: missing (TUM layout needs rgb.txt, depth.txt, groundtruth.txt)")
    try:
        text = path.read_text()
    except UnicodeDecodeError as err:
        raise InputError(f"{path}: not a text list (byte {err.start} is not UTF-8)") from None
    rows = []
    for n, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        if "\x00" in line:
            raise InputError(f"{path}:{n}: a NUL byte in the line (a damaged file)")
        parts = line.split()
        if len(parts) < ncols:
            raise InputError(f"{path}:{n}: expected {ncols} fields, got {len(parts)}")
        rows.append(parts)
    return rows


def list_stamps(rows: list[list[str]], path: Path) -> np.ndarray:
    """A list file's first column as timestamps: numbers, finite, strictly increasing."""
    try:
        stamps = np.array([float(r[0]) for r in rows], np.float64)
    except ValueError as err:
        raise InputError(f"{path}: a timestamp that is not a number ({err})") from None
    check_monotonic(stamps, str(path))
    return stamps


def read_groundtruth(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """A TUM trajectory ('t tx ty tz qx qy qz qw' per line): stamps (N,) and poses (N, 4, 4)."""
    rows = read_list(path, 8)
    if not rows:
        raise InputError(f"{path}: no poses in the trajectory")
    stamps = list_stamps(rows, path)
    try:
        poses = np.array([pose_from_tq([float(v) for v in r[1:4]], [float(v) for v in r[4:8]]) for r in rows])
    except ValueError as err:
        raise InputError(f"{path}: not a TUM trajectory ({err})") from None
    return stamps, poses.reshape(-1, 4, 4)


def find_intrinsics(root: Path):
    f = next((root / n for n in INTRINSICS_FILES if (root / n).exists()), None)
    return load_intrinsics_file(f) if f else None


class TumReader(FolderReader):
    format_name = "tum"

    def __init__(self, root: Path, opts: ReadOptions):
        root = Path(root)
        drops = DropLog()
        depth_rows = read_list(root / "depth.txt", 2)
        rgb_rows = read_list(root / "rgb.txt", 2) if (root / "rgb.txt").exists() else []
        d_t = list_stamps(depth_rows, root / "depth.txt")
        c_t = list_stamps(rgb_rows, root / "rgb.txt")
        track = PoseTrack(*read_groundtruth(root / "groundtruth.txt"), str(root / "groundtruth.txt"))
        entries = []
        for t, row in zip(d_t, depth_rows):
            color = None
            if len(c_t):
                j = int(np.argmin(np.abs(c_t - t)))
                if abs(c_t[j] - t) > opts.max_dt:
                    drops.drop("no colour within max-dt")
                    continue
                color = root / rgb_rows[j][1]
            pose = track.at(t, opts.max_dt, opts.max_pose_gap)
            if isinstance(pose, PoseMiss):
                drops.drop(pose.value)
                continue
            entries.append(FolderEntry(float(t), root / row[1], color, pose))
        super().__init__(root, entries, find_intrinsics(root), opts.depth_scale or 5000.0, opts, drops)
