"""The one entry behind `rnbf train`: a new neural run (sdf/run.py), the continuation of an
interrupted one, or the TSDF fusion baseline (baselines/tsdf.py), chosen by the config."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from rnbf_cli.config import Config
from rnbf_cli.errors import ConfigError
from rnbf_cli.sdf.run import RunProgress, StopFlag, resume_target, train_run


def train(dataset: Path | None, out: Path | None, cfg: Config | None, *, resume: Path | None = None,
          device: str | None = None, force: bool = False, stop: StopFlag | None = None,
          on_update: Callable[[RunProgress], None] | None = None,
          on_frame: Callable[[int], None] | None = None) -> dict:
    """Train (or fuse) and return the summary, with "method" saying which; `resume` continues the
    interrupted run folder it names, whose dataset and config it reads (`device` may override)."""
    if resume is not None:
        if dataset is not None or out is not None:
            raise ConfigError("--resume RUN takes no DATASET or --out: the run folder knows both")
        dataset, cfg = resume_target(resume, device)
        return {"method": "neural"} | train_run(dataset, resume, cfg, resume=True, stop=stop, on_update=on_update)
    if dataset is None or out is None or cfg is None:
        raise ConfigError("give DATASET and --out RUN (or --resume RUN)")
    if cfg.train.method == "tsdf":
        from rnbf_cli.baselines.tsdf import fuse_run
        return fuse_run(dataset, out, cfg, force=force, on_frame=on_frame, stop=stop)
    return {"method": "neural"} | train_run(dataset, out, cfg, force=force, stop=stop, on_update=on_update)
