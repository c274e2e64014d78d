"""The frame every reader produces and the small protocol readers follow."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from rnbf_cli.errors import InputError
from rnbf_cli.geometry.camera import Intrinsics


@dataclass
class Frame:
    """One posed RGB-D frame. Depth in metres (0 = no reading); pose is camera-to-world, optical."""

    index: int
    timestamp: float
    depth: np.ndarray  # (H, W) float32 metres
    pose: np.ndarray  # (4, 4) float64
    intrinsics: Intrinsics
    rgb: np.ndarray | None = None  # (H, W, 3) uint8 RGB
    name: str = ""  # where it came from: a file name or topic@stamp, for messages


@dataclass
class ReadOptions:
    """Options every reader honours (the CLI maps flags onto these)."""

    every: int = 1
    start: float | None = None  # seconds from the first frame
    end: float | None = None
    max_frames: int | None = None
    max_dt: float = 0.02  # seconds: colour/pose matching tolerance
    intrinsics: Intrinsics | None = None  # overrides the source's
    depth_scale: float | None = None  # units per metre for integer depth sources, when not known
    fps: float = 30.0  # for folders whose frames carry no timestamps
    # bag options
    depth_topic: str | None = None
    color_topic: str | None = None
    info_topic: str | None = None
    pose_topic: str | None = None
    world_frame: str | None = None
    camera_frame: str | None = None
    extrinsic: np.ndarray | None = None  # pose-source child frame -> camera optical frame


@dataclass
class DropLog:
    """What a reader dropped and why, for the manifest and the summary."""

    dropped: Counter = field(default_factory=Counter)
    invalid_depth_pixels: int = 0  # NaN / inf / negative values set to 0

    def drop(self, reason: str, n: int = 1) -> None:
        self.dropped[reason] += n


def clean_depth(depth: np.ndarray, log: DropLog, max_value: float | None = None) -> np.ndarray:
    """Depth in metres as float32 with NaN, inf and negative readings zeroed (and counted)."""
    d = np.asarray(depth, dtype=np.float32)
    bad = ~np.isfinite(d) | (d < 0)
    if max_value is not None:
        bad |= d > max_value
    n = int(bad.sum())
    if n:
        d = d.copy()
        d[bad] = 0.0
        log.invalid_depth_pixels += n
    return d


def select_indices(stamps: np.ndarray, opts: ReadOptions) -> np.ndarray:
    """Indices kept by --start/--end (seconds from the first stamp), --every and --max-frames."""
    idx = np.arange(len(stamps))
    if len(stamps):
        rel = stamps - stamps[0]
        keep = np.ones(len(stamps), bool)
        if opts.start is not None:
            keep &= rel >= opts.start - 1e-9
        if opts.end is not None:
            keep &= rel <= opts.end + 1e-9
        idx = idx[keep]
    idx = idx[:: max(1, opts.every)]
    if opts.max_frames is not None:
        idx = idx[: opts.max_frames]
    return idx


def check_monotonic(stamps, what: str) -> None:
    stamps = np.asarray(stamps, dtype=np.float64)
    if len(stamps) > 1:
        bad = np.nonzero(np.diff(stamps) < 0)[0]
        if len(bad):
            i = int(bad[0]) + 1
            raise InputError(f"{what}: timestamps out of order at entry {i} "
                             f"({stamps[i]:.6f} s after {stamps[i - 1]:.6f} s)")


class Reader:
    """Protocol: `len(reader)` frames, `reader[i]` is frame i, `reader.drops` says what was lost."""

    format_name = "?"

    def __len__(self) -> int:
        raise NotImplementedError

    def __getitem__(self, i: int) -> Frame:
        raise NotImplementedError

    def describe(self) -> dict:
        """What `rnbf info` prints about the source."""
        raise NotImplementedError

    def __iter__(self):
        for i in range(len(self)):
            yield self[i]
