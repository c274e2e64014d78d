"""`rnbf train` and `rnbf dump-config`."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from rnbf_cli.cli.common import console, emit_json, handle_errors, progress, stdout


def build_config(config_file, sets, **flags):
    """Defaults, then --config YAML, then --set key=value, then the explicit flags."""
    import yaml

    from rnbf_cli.config import Config
    from rnbf_cli.errors import ConfigError
    cfg = Config.load(config_file) if config_file else Config()
    for item in sets or []:
        key, eq, val = item.partition("=")
        if not eq:
            raise ConfigError(f"--set expects section.key=value, got '{item}'")
        cfg.set(key.strip(), yaml.safe_load(val))
    for dotted, value in flags.items():
        if value is not None:
            cfg.set(dotted, value)
    cfg.validate()
    return cfg


def register(app: typer.Typer) -> None:
    @app.command()
    @handle_errors
    def train(
        dataset: Optional[Path] = typer.Argument(None, help="An rnbf dataset (from `rnbf ingest`)."),
        out: Optional[Path] = typer.Option(None, "--out", "-o", help="Run folder to write."),
        resume: Optional[Path] = typer.Option(None, "--resume", help="Continue an interrupted run folder."),
        config: Optional[Path] = typer.Option(None, "--config", help="A YAML config (see `rnbf dump-config`)."),
        sets: Optional[List[str]] = typer.Option(None, "--set", help="Override any config key: section.key=value."),
        clock: Optional[str] = typer.Option(None, help="simulated | wall | every-frame."),
        rate: Optional[float] = typer.Option(None, help="SDF update rate (Hz) of the simulated clock."),
        loss: Optional[str] = typer.Option(None, "--loss", help="Near-surface loss: huber | l1."),
        huber_delta: Optional[float] = typer.Option(None, help="Huber delta in metres."),
        floor: Optional[str] = typer.Option(None, "--floor", help="Floor segmentation: color | geometric | none."),
        bounds: Optional[str] = typer.Option(None, help="Batch-distance bound: ray | normal | pc."),
        method: Optional[str] = typer.Option(None, "--method", help="neural (default) | tsdf (the TSDF fusion baseline)."),
        device: Optional[str] = typer.Option(None, help="auto | cpu | cuda."),
        seed: Optional[int] = typer.Option(None, help="Random seed (CPU runs are bit-for-bit reproducible)."),
        max_updates: Optional[int] = typer.Option(None, help="Stop after N updates (0: the whole sequence)."),
        checkpoint_every: Optional[int] = typer.Option(None, help="Checkpoint every N updates."),
        snapshot_every: Optional[float] = typer.Option(None, help="Snapshot the model every S seconds of replay."),
        reference: bool = typer.Option(False, "--reference", help="Use the plain autograd path (slow; for checks)."),
        force: bool = typer.Option(False, "--force", help="Overwrite an existing run folder."),
        json_out: bool = typer.Option(False, "--json", help="Print the summary as JSON on stdout."),
    ):
        """Train the online neural SDF frame by frame, replaying a dataset under a clock."""
        import signal

        from rnbf_cli.errors import ConfigError
        from rnbf_cli.sdf.run import StopFlag, train_run

        if resume is not None:
            if dataset is not None or out is not None:
                raise ConfigError("--resume RUN takes no DATASET or --out: the run folder knows both")
            import json as _json
            from rnbf_cli.config import Config
            run_json = resume / "run.json"
            if not run_json.exists():
                raise ConfigError(f"{resume}: not a run folder (no run.json)")
            dataset = Path(_json.loads(run_json.read_text())["dataset"])
            cfg = Config.load(resume / "config.yaml")
            if device:
                cfg.train.device = device
            out = resume
        else:
            if dataset is None or out is None:
                raise ConfigError("give DATASET and --out RUN (or --resume RUN)")
            cfg = build_config(config, sets, **{
                "train.clock": clock, "train.rate": rate, "loss.near_surface": loss,
                "loss.huber_delta": huber_delta, "floor.method": floor, "sampling.bounds": bounds,
                "train.device": device, "train.seed": seed, "train.max_updates": max_updates,
                "train.checkpoint_every": checkpoint_every, "train.snapshot_every_s": snapshot_every,
                "train.fast": False if reference else None, "train.method": method})
        if cfg.train.method == "tsdf":
            if resume is not None:
                raise ConfigError("a TSDF baseline run cannot be resumed; run it again")
            from rnbf_cli.baselines.tsdf import fuse_run
            with progress() as bar:
                task = bar.add_task("tsdf", total=None, rate="")
                summary = fuse_run(dataset, out, cfg, force=force, on_frame=lambda i: bar.update(task, completed=i + 1))
            emit_json(summary) if json_out else stdout.print(
                f"TSDF fused {summary['frames_used']} frames in {summary['wall_s']:.1f} s "
                f"({summary['ms_per_frame']:.0f} ms/frame): {summary['triangles']} triangles -> {out}")
            return
        stop = StopFlag()

        def on_signal(signum, frame):
            stop.requested = True
            console.print("[yellow]stopping after this update; writing a checkpoint...[/yellow]")
        old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            with progress() as bar:
                task = bar.add_task("train", total=None, rate="")

                def on_update(p):
                    speed = bar.tasks[0].speed or 0.0
                    bar.update(task, completed=p.done, total=p.total,
                               rate=f"{speed:.2f} upd/s  frames {p.frames_used}  kf {p.keyframes}")
                summary = train_run(dataset, out, cfg, resume=resume is not None, force=force, stop=stop,
                                    on_update=on_update)
        finally:
            for s, h in old.items():
                signal.signal(s, h)
        if json_out:
            emit_json(summary)
        else:
            from rich.table import Table
            t = Table(title=f"run {out}", show_header=False)
            for k in ("updates", "frames_used", "frames_skipped", "keyframes", "snapshots", "wall_s",
                      "updates_per_s", "real_time_factor"):
                t.add_row(k.replace("_", " "), str(summary[k]))
            for k, v in summary["final_losses"].items():
                t.add_row(f"loss {k}", f"{v:.5f}")
            stdout.print(t)

    @app.command("dump-config")
    @handle_errors
    def dump_config(out: Optional[Path] = typer.Argument(None, help="Write here (default: stdout).")):
        """Write the default config (the paper's and iSDF's values) as YAML."""
        import yaml

        from rnbf_cli.config import Config
        text = yaml.safe_dump(Config().to_dict(), sort_keys=False)
        if out is None:
            stdout.print(text, end="", markup=False, highlight=False)
        else:
            from rnbf_cli.io import atomic_write_text
            atomic_write_text(out, text)
