"""The explicit registry of source formats, and the guess from a path (overridable by --format)."""

from __future__ import annotations

from pathlib import Path

from rnbf_cli.errors import ConfigError, InputError
from rnbf_cli.readers.base import Reader, ReadOptions


def _ros(path, opts):
    from rnbf_cli.readers.rosbag import BagReader

    return BagReader(bag_path(Path(path)), opts)


def _tum(path, opts):
    from rnbf_cli.readers.tum import TumReader

    return TumReader(path, opts)


def _sevenscenes(path, opts):
    from rnbf_cli.readers.sevenscenes import SevenScenesReader

    return SevenScenesReader(path, opts)


def _replica(path, opts):
    from rnbf_cli.readers.replica import ReplicaReader

    return ReplicaReader(path, opts)


def _folder(path, opts):
    from rnbf_cli.readers.generic import GenericReader

    return GenericReader(path, opts)


def _dataset(path, opts):
    from rnbf_cli.dataset.store import Dataset

    return Dataset(path)


READERS = {
    "ros1": _ros,
    "ros2": _ros,
    "tum": _tum,
    "7scenes": _sevenscenes,
    "replica": _replica,
    "folder": _folder,
    "rnbf": _dataset,  # an already normalized dataset
}


def bag_path(path: Path) -> Path:
    """A ROS2 bag is its folder; a .mcap/.db3 file inside one stands for the folder."""
    if path.suffix in (".mcap", ".db3") and (path.parent / "metadata.yaml").exists():
        return path.parent
    return path


def guess_format(path: Path) -> str:
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file or directory")
    if path.is_file():
        if path.suffix == ".bag":
            return "ros1"
        if path.suffix in (".mcap", ".db3"):
            return "ros2"
        raise InputError(f"{path}: unknown source file type (expected .bag, .mcap or .db3, or a folder)")
    if (path / "metadata.yaml").exists():
        return "ros2"
    from rnbf_cli.dataset.store import MANIFEST

    if (path / MANIFEST).exists():
        return "rnbf"
    if (path / "depth.txt").exists():
        return "tum"
    if (path / "traj.txt").exists() and (path / "cam_params.json").exists():
        return "replica"
    from rnbf_cli.readers.sevenscenes import frames_dir

    if frames_dir(path) is not None:
        return "7scenes"
    if (path / "depth").is_dir():
        return "folder"
    raise InputError(f"{path}: cannot tell the source format; pass --format ({', '.join(READERS)})")


def open_source(path: Path, fmt: str | None = None, opts: ReadOptions | None = None) -> Reader:
    fmt = fmt or guess_format(path)
    if fmt not in READERS:
        raise ConfigError(f"unknown --format '{fmt}' (known: {', '.join(READERS)})")
    if not Path(path).exists():
        raise InputError(f"{path}: no such file or directory")
    return READERS[fmt](Path(path), opts or ReadOptions())


def describe_source(path: Path, fmt: str | None = None, opts: ReadOptions | None = None) -> dict:
    """What `rnbf info` shows: topics, types, counts and the TF tree of a bag (without choosing
    topics), or the frames and camera of a folder or dataset."""
    fmt = fmt or guess_format(path)
    if fmt in ("ros1", "ros2"):
        from rnbf_cli.readers.tf_tree import inspect_bag

        return inspect_bag(bag_path(Path(path)))
    return open_source(path, fmt, opts).describe()
