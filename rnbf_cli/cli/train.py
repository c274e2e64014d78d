"""`rnbf train` and `rnbf dump-config`."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from rnbf_cli.cli.common import emit_json, handle_errors, progress, stdout, stop_on_signals


def _default(dotted: str) -> str:
    """'; default X': the value `rnbf train` uses when the flag is not given (the default preset's)."""
    from rnbf_cli.presets import DEFAULT_PRESET, preset_values

    if dotted in preset_values(None):
        return f"; default {preset_values(None)[dotted]} (preset {DEFAULT_PRESET})."
    from rnbf_cli.config import Config

    section, _, key = dotted.partition(".")
    return f"; default {getattr(getattr(Config(), section), key)}."


def train(
    dataset: Optional[Path] = typer.Argument(None, help="An rnbf dataset (from `rnbf ingest`)."),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="Run folder to write."),
    resume: Optional[Path] = typer.Option(None, "--resume", help="Continue an interrupted run folder."),
    preset: Optional[str] = typer.Option(None, "--preset", help="paper (default) | fast | bare (the paper's exact settings)"),
    config: Optional[Path] = typer.Option(None, "--config", help="A YAML config (see `rnbf dump-config`)."),
    sets: Optional[List[str]] = typer.Option(None, "--set", help="Override any config key: section.key=value."),
    clock: Optional[str] = typer.Option(None, help="simulated | wall | every-frame" + _default("train.clock")),
    rate: Optional[float] = typer.Option(None, help="SDF update rate (Hz) of the simulated clock" + _default("train.rate")),
    loss: Optional[str] = typer.Option(None, "--loss", help="Near-surface loss: huber | l1" + _default("loss.near_surface")),
    huber_delta: Optional[float] = typer.Option(None, help="Huber delta in metres" + _default("loss.huber_delta")),
    floor: Optional[str] = typer.Option(
        None, "--floor", help="Floor segmentation: color | geometric | none" + _default("floor.method")
    ),
    bounds: Optional[str] = typer.Option(None, help="Batch-distance bound: ray | normal | pc" + _default("sampling.bounds")),
    method: Optional[str] = typer.Option(None, "--method", help="neural (default) | tsdf (the TSDF fusion baseline)."),
    device: Optional[str] = typer.Option(None, help="auto | cpu | cuda" + _default("train.device")),
    seed: Optional[int] = typer.Option(None, help="Random seed (CPU runs are bit-for-bit reproducible)" + _default("train.seed")),
    max_updates: Optional[int] = typer.Option(
        None, help="Stop after N updates (0: the whole sequence)" + _default("train.max_updates")
    ),
    checkpoint_every: Optional[int] = typer.Option(None, help="Checkpoint every N updates" + _default("train.checkpoint_every")),
    snapshot_every: Optional[float] = typer.Option(
        None, help="Snapshot the model every S seconds of replay (0: none)" + _default("train.snapshot_every_s")
    ),
    reference: bool = typer.Option(False, "--reference", help="Use the plain autograd path (slow; for checks)."),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing run folder."),
    rerun: Optional[Path] = typer.Option(None, "--rerun", help="Log live to this Rerun recording (.rrd; view extra)."),
    json_out: bool = typer.Option(False, "--json", help="Print the summary as JSON on stdout."),
):
    """Train the online neural SDF frame by frame, replaying a dataset under a clock."""
    from rnbf_cli.presets import resolve_preset
    from rnbf_cli.training import train as train_any

    cfg = (
        None
        if resume is not None
        else _config_for(
            dataset,
            out,
            config,
            sets,
            {
                "train.clock": clock,
                "train.rate": rate,
                "loss.near_surface": loss,
                "loss.huber_delta": huber_delta,
                "floor.method": floor,
                "sampling.bounds": bounds,
                "train.device": device,
                "train.seed": seed,
                "train.max_updates": max_updates,
                "train.checkpoint_every": checkpoint_every,
                "train.snapshot_every_s": snapshot_every,
                "train.fast": False if reference else None,
                "train.method": method,
            },
            preset,
        )
    )
    with stop_on_signals() as stop, progress() as bar:
        task = bar.add_task("train", total=None, rate="")
        summary = train_any(
            dataset,
            out,
            cfg,
            resume=resume,
            device=device,
            force=force,
            stop=stop,
            on_update=lambda p: _show(bar, task, p),
            on_frame=lambda i: bar.update(task, completed=i + 1),
            rerun=rerun,
            preset=resolve_preset(preset),
        )
    if json_out:
        emit_json(summary)
    else:
        print_summary(summary, out or resume)


def dump_config(
    out: Optional[Path] = typer.Argument(None, help="Write here (default: stdout)."),
    preset: Optional[str] = typer.Option(
        None, "--preset", help="paper (default) | fast | bare: the preset `rnbf train --preset` starts from."
    ),
    force: bool = typer.Option(False, "--force", help="Replace OUT (only an rnbf config file)."),
):
    """Write the config `rnbf train` trains with (the default preset, or --preset) as YAML."""
    from rnbf_cli.config import build_config

    cfg = build_config(None, None, {}, preset)
    if out is None:
        stdout.print(cfg.to_yaml(), end="", markup=False, highlight=False)
    else:
        cfg.write_file(out, force)


def _config_for(dataset: Path, out: Path | None, config, sets, flags: dict, preset):
    """The run's config, once `dataset` is known to be one: a path that is not gives its one
    line before the progress bar draws. A --config file inside the run it would replace is
    refused: --force would delete it."""
    from rnbf_cli.config import build_config
    from rnbf_cli.dataset.store import Dataset
    from rnbf_cli.output import check_not_an_input

    if dataset is not None:  # none given: training.train says what to give
        Dataset(dataset)
    if out is not None:
        check_not_an_input(out, (config,))
    return build_config(config, sets, flags, preset)


def _show(bar, task, p) -> None:
    speed = bar.tasks[0].speed or 0.0
    bar.update(task, completed=p.done, total=p.total, rate=f"{speed:.2f} upd/s  frames {p.frames_used}  kf {p.keyframes}")


def print_summary(summary: dict, out: Path) -> None:
    if summary["method"] == "tsdf":
        stdout.print(
            f"TSDF fused {summary['frames_used']} frames in {summary['wall_s']:.1f} s "
            f"({summary['ms_per_frame']:.0f} ms/frame): {summary['triangles']} triangles -> {out}"
        )
        return
    from rich.table import Table

    from rnbf_cli.sdf.run import SUMMARY_ROWS

    t = Table(title=f"run {out}", show_header=False)
    for k in SUMMARY_ROWS:
        t.add_row(k.replace("_", " "), str(summary[k]))
    for k, v in summary["final_losses"].items():
        t.add_row(f"loss {k}", f"{v:.5f}")
    stdout.print(t)


def register(app: typer.Typer) -> None:
    app.command()(handle_errors(train))
    app.command("dump-config")(handle_errors(dump_config))
