"""The one entry behind `rnbf train`: a new neural run (sdf/run.py), the continuation of an
interrupted one, or the TSDF fusion baseline (baselines/tsdf.py), chosen by the config."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from rnbf_cli.config import Config
from rnbf_cli.errors import ConfigError
from rnbf_cli.sdf.run import RunProgress, StopFlag, resume_target, train_run


def train(
    dataset: Path | None,
    out: Path | None,
    cfg: Config | None,
    *,
    resume: Path | None = None,
    device: str | None = None,
    force: bool = False,
    stop: StopFlag | None = None,
    on_update: Callable[[RunProgress], None] | None = None,
    on_frame: Callable[[int], None] | None = None,
    rerun: Path | None = None,
    preset: str | None = None,
) -> dict:
    """Train (or fuse) and return the summary, with "method" saying which; `resume` continues the
    interrupted run folder it names, whose dataset and config it reads (`device` may override).
    `rerun` logs the training live to that Rerun recording (written even when interrupted).
    `preset` names the preset `cfg` was built on (config.build_config), recorded in run.json."""
    if resume is not None:
        if dataset is not None or out is not None:
            raise ConfigError("--resume RUN takes no DATASET or --out: the run folder knows both")
        dataset, cfg = resume_target(resume, device)
        out = resume
    elif dataset is None or out is None or cfg is None:
        raise ConfigError("give DATASET and --out RUN (or --resume RUN)")
    if cfg.train.method == "tsdf":
        if rerun is not None:
            raise ConfigError("--rerun logs neural training; the TSDF baseline (--method tsdf) has none to log")
        from rnbf_cli.baselines.tsdf import fuse_run

        return fuse_run(dataset, out, cfg, force=force, on_frame=on_frame, stop=stop)
    observer = _live_recorder(rerun, dataset, cfg, force) if rerun is not None else None
    try:
        summary = train_run(
            dataset,
            out,
            cfg,
            resume=resume is not None,
            force=force,
            stop=stop,
            on_update=on_update,
            observer=observer,
            preset=preset,
        )
    finally:
        if observer is not None:
            live = observer.close()
    return {"method": "neural"} | summary | ({"rerun": live} if observer is not None else {})


def _live_recorder(path: Path, dataset: Path, cfg: Config, force: bool):
    from rnbf_cli.dataset.store import Dataset
    from rnbf_cli.geometry.up import resolve_up
    from rnbf_cli.output import check_file_output
    from rnbf_cli.viz.live import LiveRecorder
    from rnbf_cli.viz.recording import is_recording

    check_file_output(path, force, kind="Rerun recording", inputs=(dataset,), accept=is_recording)
    ds = Dataset(dataset)
    return LiveRecorder(path, ds, resolve_up(cfg.floor.up, ds.poses))
