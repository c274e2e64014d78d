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
    max_pose_gap: float = 0.25  # seconds: never interpolate a pose across a longer gap in the track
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

    def validate(self) -> "ReadOptions":
        """Refuse options no reader can honour, naming the flag."""
        import math

        from rnbf_cli.errors import ConfigError

        checks = (
            ("--every", self.every, self.every >= 1),
            ("--fps", self.fps, math.isfinite(self.fps) and self.fps > 0),
            ("--max-dt", self.max_dt, math.isfinite(self.max_dt) and self.max_dt >= 0),
            ("--max-pose-gap", self.max_pose_gap, self.max_pose_gap > 0),
            ("--max-frames", self.max_frames, self.max_frames is None or self.max_frames >= 1),
            (
                "--depth-scale",
                self.depth_scale,
                self.depth_scale is None or (math.isfinite(self.depth_scale) and self.depth_scale > 0),
            ),
        )
        for flag, value, ok in checks:
            if not ok:
                raise ConfigError(f"{flag} {value}: out of range (frames and rates must be positive)")
        for flag, value in (("--start", self.start), ("--end", self.end)):
            if value is not None and value < 0:
                raise ConfigError(f"{flag} {value}: seconds from the first frame, so at least 0")
        if self.start is not None and self.end is not None and self.end < self.start:
            raise ConfigError(f"--end {self.end} is before --start {self.start}")
        return self

    def window_text(self) -> str:
        """The time window and selection flags given, for a message about an empty selection."""
        parts = [f"{f} {v:g}" for f, v in (("--start", self.start), ("--end", self.end)) if v is not None]
        return " ".join(parts + ([f"--every {self.every}"] if self.every > 1 else []))


@dataclass
class DropLog:
    """What a reader dropped and why, for the manifest and the summary."""

    dropped: Counter = field(default_factory=Counter)
    invalid_depth_pixels: int = 0  # NaN / inf / negative values, and a format's invalid marker, set to 0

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


def check_image_sizes(
    depth: np.ndarray, rgb: np.ndarray | None, intr: Intrinsics, depth_where: str, color_where: str, expected: str
) -> None:
    """Refuse a frame whose depth (or colour) size differs from the camera's; `expected` says
    where the camera's size came from ('camera info says', 'the sequence is')."""
    want = (intr.height, intr.width)
    if depth.shape != want:
        raise InputError(
            f"{depth_where}: depth is {depth.shape[1]}x{depth.shape[0]}, but {expected} {want[1]}x{want[0]} (mixed image sizes)"
        )
    if rgb is not None and rgb.shape[:2] != want:
        raise InputError(
            f"{color_where}: colour is {rgb.shape[1]}x{rgb.shape[0]}, but depth is {want[1]}x{want[0]} (mixed image sizes)"
        )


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
    """Stamps strictly increasing: one repeated (a duplicated line or message) is as wrong as one
    out of order, since which of the two a frame would get is arbitrary."""
    stamps = np.asarray(stamps, dtype=np.float64)
    if not np.all(np.isfinite(stamps)):
        i = int(np.nonzero(~np.isfinite(stamps))[0][0])
        raise InputError(f"{what}: timestamp {stamps[i]} at entry {i} is not a finite number")
    if len(stamps) > 1:
        bad = np.nonzero(np.diff(stamps) <= 0)[0]
        if len(bad):
            i = int(bad[0]) + 1
            how = "repeated" if stamps[i] == stamps[i - 1] else "out of order"
            raise InputError(f"{what}: timestamp {how} at entry {i} ({stamps[i]:.6f} s after {stamps[i - 1]:.6f} s)")


class Reader:
    """Protocol: `len(reader)` frames, `reader[i]` is frame i, `reader.drops` says what was lost.

    What every reader tells the dataset writer besides its frames:
    - `intrinsics`: the camera of every frame;
    - `lossless_depth_scale`: units per metre that store the source's depth without loss
      (integer sources), or None for float depth (the writer's default applies);
    - `pose_source`: where the poses came from (a TF chain, a topic), when there was a choice;
    - `distortion`: the camera's distortion coefficients, when the source records them;
    - `topics`: which of a bag's topics it read (depth, colour, camera info), for the manifest.
    """

    format_name = "?"
    drops: DropLog
    intrinsics: Intrinsics
    lossless_depth_scale: float | None = None
    pose_source: str | None = None
    distortion: list[float] | None = None
    topics: dict[str, str | None] | None = None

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
