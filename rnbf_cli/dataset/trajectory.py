"""A camera trajectory on its own (what `rnbf render` follows): a traj.txt of 4x4 matrices, a TUM
groundtruth.txt, or the poses of an rnbf dataset. Parsed by the readers that own each format."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rnbf_cli.errors import InputError


def load_trajectory(path: Path) -> tuple[np.ndarray | None, np.ndarray]:
    """(stamps, or None when the file has none; camera-to-world poses (N, 4, 4))."""
    path = Path(path)
    if path.is_dir():
        from rnbf_cli.dataset.store import Dataset

        ds = Dataset(path)
        return ds.timestamps, ds.poses
    if not path.is_file():
        raise InputError(f"{path}: pose file not found")
    try:
        widths = {len(line.split()) for line in path.read_text().splitlines() if line.strip() and not line.startswith("#")}
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a text pose file") from None
    if widths == {16}:
        from rnbf_cli.readers.folders import load_matrix_poses

        return None, load_matrix_poses(path)
    if widths == {8}:
        from rnbf_cli.readers.tum import read_groundtruth

        return read_groundtruth(path)
    raise InputError(f"{path}: poses need 16 floats (a 4x4) or 8 (TUM) per line")
