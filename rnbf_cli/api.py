"""rnbf from Python: the main commands as calls, with the CLI's defaults (its default preset
included), its checks and its typed errors (rnbf_cli.errors; each carries the CLI's exit code).

The calls change no process-wide state. For the CLI's speed settings (a short OpenMP spin, freed
memory kept), call `rnbf_cli.configure_process()` before anything imports torch.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path


def ingest(source: str | Path, out: str | Path, *, fmt: str | None = None, every: int = 1, force: bool = False) -> dict:
    """`rnbf ingest SOURCE OUT`: a bag or a folder read into an rnbf dataset; returns its manifest."""
    from rnbf_cli.dataset.ingest import IngestOptions
    from rnbf_cli.dataset.ingest import ingest as ingest_source
    from rnbf_cli.readers.base import ReadOptions

    return ingest_source(Path(source), Path(out), ReadOptions(every=every), IngestOptions(fmt=fmt, force=force))


def train(
    dataset: str | Path,
    out: str | Path,
    *,
    preset: str | None = None,
    config: str | Path | None = None,
    sets: Sequence[str] = (),
    seed: int | None = None,
    max_updates: int | None = None,
    device: str | None = None,
    force: bool = False,
) -> dict:
    """`rnbf train DATASET --out OUT`: the preset (None: the default one), then a YAML `config`,
    then `sets` ("section.key=value"), then the keyword flags; returns the run's summary."""
    from rnbf_cli.config import build_config
    from rnbf_cli.presets import resolve_preset
    from rnbf_cli.training import train as train_any

    flags = {"train.seed": seed, "train.max_updates": max_updates, "train.device": device}
    cfg = build_config(Path(config) if config else None, list(sets), flags, preset)
    return train_any(Path(dataset), Path(out), cfg, force=force, preset=resolve_preset(preset))


def load_run(path: str | Path, *, snapshot: int | None = None, at: float | None = None):
    """A trained run's field (its final model, or a snapshot by index or replay time) with
    `query(points) -> (sdf, grad)` and `sdf(points)`: the DistanceField of fields/base.py."""
    from rnbf_cli.fields.run import Run

    return Run(Path(path)).field(snapshot, at)


def cbf_check(
    run: str | Path,
    *,
    out: str | Path | None = None,
    field: str = "auto",
    fail_below: float = 0.05,
    seed: int = 0,
    force: bool = False,
    barrier: str = "point",
    robot_radius: float = 0.0,
    robot_height: float = 1.2,
    camera_height: float | None = None,
    **controller,
) -> dict:
    """`rnbf cbf-check RUN`: the CBF-QP filter replayed along the recorded trajectory; `controller`
    takes control.cbf.CBFConfig's fields (margin, gamma, a, rate ...). Returns the report's
    summary, whose "passed" is False where the CLI exits 5."""
    from rnbf_cli.control.cbf import CBFConfig
    from rnbf_cli.control.check import CheckOptions
    from rnbf_cli.control.check import cbf_check as check

    opts = CheckOptions(
        field=field,
        fail_below=fail_below,
        seed=seed,
        out=Path(out) if out else None,
        force=force,
        barrier=barrier,
        robot_radius=robot_radius,
        robot_height=robot_height,
        camera_height=camera_height,
    ).validate()
    return check(Path(run), CBFConfig(**controller), opts)
