"""Replica / NICE-SLAM layout: results/frameN.jpg, results/depthN.png, traj.txt, cam_params.json."""

from __future__ import annotations

import json
import re
from pathlib import Path

from rnbf_cli.errors import InputError
from rnbf_cli.geometry.camera import Intrinsics
from rnbf_cli.readers.base import ReadOptions
from rnbf_cli.readers.folders import FolderEntry, FolderReader, load_matrix_poses

_DEPTH = re.compile(r"depth(\d+)\.png$")


def load_cam_params(path: Path) -> tuple[Intrinsics, float]:
    try:
        cam = json.loads(Path(path).read_text())["camera"]
        intr = Intrinsics(int(cam["w"]), int(cam["h"]), float(cam["fx"]), float(cam["fy"]), float(cam["cx"]), float(cam["cy"]))
        return intr, float(cam["scale"])
    except (KeyError, ValueError, json.JSONDecodeError) as err:
        raise InputError(f"{path}: not a NICE-SLAM cam_params.json ({err})") from None


class ReplicaReader(FolderReader):
    """traj.txt line N is the camera-to-world pose (optical frame) of frame N; N / fps is its time."""

    format_name = "replica"

    def __init__(self, root: Path, opts: ReadOptions):
        root = Path(root)
        for need in ("traj.txt", "cam_params.json", "results"):
            if not (root / need).exists():
                raise InputError(f"{root}: missing {need} (Replica / NICE-SLAM layout)")
        intr, scale = load_cam_params(root / "cam_params.json")
        poses = load_matrix_poses(root / "traj.txt")
        entries = []
        for p in sorted((root / "results").glob("depth*.png")):
            n = int(_DEPTH.search(p.name).group(1))
            if n >= len(poses):
                raise InputError(f"{p}: frame {n} has no pose (traj.txt has {len(poses)} lines)")
            color = next(iter(sorted((root / "results").glob(f"frame{n:06d}.*"))), None)
            entries.append(FolderEntry(n / opts.fps, p, color, poses[n]))
        if not entries:
            raise InputError(f"{root / 'results'}: no depthN.png frames")
        super().__init__(root, entries, intr, opts.depth_scale or scale, opts)
