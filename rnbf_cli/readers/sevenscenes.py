"""7-Scenes / 3DMatch layout: frame-N.color.*, frame-N.depth.png, frame-N.pose.txt, camera-intrinsics.txt."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from rnbf_cli.errors import InputError
from rnbf_cli.readers.base import ReadOptions
from rnbf_cli.readers.folders import FolderEntry, FolderReader, load_intrinsics_file

_DEPTH = re.compile(r"frame-(\d+)\.depth\.png$")


def frames_dir(root: Path) -> Path | None:
    for d in (root, root / "frames", root / "seq-01"):
        if d.is_dir() and any(d.glob("frame-*.depth.png")):
            return d
    return None


class SevenScenesReader(FolderReader):
    """Depth in millimetres (0 and 65535 mean no reading); frame N was taken at N / fps seconds."""

    format_name = "7scenes"

    def __init__(self, root: Path, opts: ReadOptions):
        root = Path(root)
        fdir = frames_dir(root)
        if fdir is None:
            raise InputError(f"{root}: no frame-N.depth.png files (7-Scenes layout)")
        entries = []
        for p in sorted(fdir.glob("frame-*.depth.png")):
            n = int(_DEPTH.search(p.name).group(1))
            pose_file = fdir / f"frame-{n:06d}.pose.txt"
            if not pose_file.exists():
                raise InputError(f"{p}: depth frame has no pose file ({pose_file.name} missing)")
            try:
                pose = np.loadtxt(pose_file).reshape(4, 4)
            except Exception as err:
                raise InputError(f"{pose_file}: cannot parse a 4x4 pose ({err})") from None
            colors = sorted(fdir.glob(f"frame-{n:06d}.color.*"))
            entries.append(FolderEntry(n / opts.fps, p, colors[0] if colors else None, pose))
        entries.sort(key=lambda e: e.stamp)
        intr_file = next((f for f in (root / "camera-intrinsics.txt", fdir / "camera-intrinsics.txt") if f.exists()), None)
        intr = load_intrinsics_file(intr_file) if intr_file else None
        super().__init__(root, entries, intr, opts.depth_scale or 1000.0, opts, depth_invalid_value=65535)
