"""A recording read into the normalized dataset: the reader the format calls for, then the
atomic writer (store.py). What `rnbf ingest` does, for batch scripts too."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from rnbf_cli.errors import ConfigError
from rnbf_cli.readers.base import ReadOptions

DEFAULT_DEPTH_SCALE = 5000.0  # stored uint16 units per metre for float-depth sources (0.2 mm steps)


@dataclass
class IngestOptions:
    fmt: str | None = None  # guessed from the path when None
    out_depth_scale: float | None = None  # default: the source's own (lossless), else 5000
    color_format: str = "png"  # png | jpg
    force: bool = False
    inputs: tuple[Path, ...] = ()  # other files the read uses (an --extrinsic file): never replaced

    def validate(self) -> None:
        if self.color_format not in ("png", "jpg"):
            raise ConfigError(f"--color-format must be png or jpg (got '{self.color_format}')")
        if self.out_depth_scale is not None and not 0 < self.out_depth_scale < 1e7:
            raise ConfigError(f"--out-depth-scale must be > 0 (got {self.out_depth_scale})")


def ingest(
    src: Path, out: Path, read: ReadOptions, opts: IngestOptions, on_start: Callable[[int], Callable[[int], None]] | None = None
) -> dict:
    """Read `src` and write the dataset `out`; returns the manifest, with "warnings" for a person.
    `on_start(n)` may return a callable told of each frame written."""
    from rnbf_cli.dataset.sources import guess_format, open_source
    from rnbf_cli.dataset.store import MANIFEST, write_dataset
    from rnbf_cli.output import check_not_an_input, check_replaceable

    opts.validate()
    check_not_an_input(out, (src, *opts.inputs))  # before the (possibly long) read: fail fast
    check_replaceable(out, opts.force, MANIFEST, "dataset", "pass --force to overwrite it")
    fmt = opts.fmt or guess_format(src)
    reader = open_source(src, fmt, read)
    extra, warnings = {}, []
    if reader.pose_source:
        extra["pose_source"] = reader.pose_source
    if reader.topics:
        extra["topics"] = reader.topics
    if reader.distortion and any(abs(d) > 1e-9 for d in reader.distortion):
        extra["distortion"] = reader.distortion
        warnings.append("camera has non-zero distortion; frames are stored as recorded (not undistorted)")
    scale = opts.out_depth_scale or reader.lossless_depth_scale or DEFAULT_DEPTH_SCALE
    manifest = write_dataset(
        iter(reader),
        out,
        source=str(src),
        source_format=fmt,
        drops=reader.drops,
        depth_scale=scale,
        color_format=opts.color_format,
        force=opts.force,
        extra=extra,
        on_frame=on_start(len(reader)) if on_start else None,
        inputs=(Path(src), *opts.inputs),
    )
    if manifest.get("color_missing_at"):
        warnings.append(
            f"{manifest['color_missing_at']} has no colour image, so the dataset keeps none "
            f"(the colour floor segmenter needs colour; the geometric one does not)"
        )
    return manifest | {"warnings": warnings}
