"""`rnbf sweep` and `rnbf compare-losses`: batch jobs run as cells by the sweep runner."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from rnbf_cli.cli.common import emit_json, handle_errors, parse_floats, progress, stdout

EXECUTOR_HELP = "local (a process pool, --jobs) or ray (Ray tasks; a local Ray, or --ray-address)."


def _executor(executor: str, jobs: int, cpus_per_task: int, ray_address: Optional[str], device: Optional[str]):
    from rnbf_cli.sweep.executors import make_executor

    return make_executor(executor, jobs=jobs, cpus_per_task=cpus_per_task, ray_address=ray_address, device=device or "cpu")


def sweep(
    spec: Path = typer.Argument(..., help="The sweep spec (YAML: datasets, gt, seeds, set, grid, train, eval)."),
    work: Path = typer.Option(
        Path("sweep-work"),
        "--work",
        help="Cells, results.json and report.md go here; rerunning into it skips the cells already complete.",
    ),
    executor: str = typer.Option("local", "--executor", help=EXECUTOR_HELP),
    jobs: int = typer.Option(1, "--jobs", help="local: cells at a time (the cores are split between them)."),
    cpus_per_task: int = typer.Option(1, "--cpus-per-task", help="ray: CPUs (and torch threads) per cell."),
    ray_address: Optional[str] = typer.Option(
        None, "--ray-address", help="ray: join this cluster (e.g. ray://head:10001 or auto); default: start a local Ray."
    ),
    device: Optional[str] = typer.Option(
        None, "--device", help="Passed to every `rnbf train`; cuda asks Ray for a GPU per cell."
    ),
    script_only: bool = typer.Option(False, "--script-only", help="Only write WORK/sweep.sh and its lines."),
    as_json: bool = typer.Option(False, "--json", help="Print the outcome as JSON on stdout."),
):
    """A grid of config overrides over datasets and seeds: each cell a `rnbf train` (+ `rnbf eval`)."""
    from rnbf_cli.sweep.generic import run_spec

    ex = _executor(executor, jobs, cpus_per_task, ray_address, device)
    with progress() as bar:
        out = run_spec(spec, work, ex, _cell_bar(bar), device=device, script_only=script_only)
    if as_json:
        emit_json(out)
    elif out["results"]:
        stdout.print(
            f"{out['cells']} cells ({out['run']['skipped']} already complete); table: {out['report']}; records: {out['results']}",
            soft_wrap=True,
        )
    else:
        stdout.print(f"{out['cells']} cells as a script: {out['script']}")


def compare_losses(
    datasets: List[Path] = typer.Argument(..., help="One dataset per noise level (e.g. from `rnbf render --noise`)."),
    gt: Path = typer.Option(..., "--gt", help="The ground-truth mesh."),
    work: Path = typer.Option(
        Path("sweep-work"),
        "--work",
        help="Cells, results and sweep.sh go here; rerunning into it skips the cells already complete.",
    ),
    report_dir: Optional[Path] = typer.Option(None, "--report", help="Report folder (default WORK/report)."),
    deltas: str = typer.Option("0.01 0.05 0.1", help="Huber deltas to compare with L1."),
    seeds: str = typer.Option("0 1 2", help="Seeds."),
    floor: str = typer.Option("both", help="Floor segmentation: on (geometric), off (none) or both."),
    tsdf: bool = typer.Option(False, "--tsdf", help="Add the TSDF fusion baseline per dataset and floor setting."),
    executor: str = typer.Option("local", "--executor", help=EXECUTOR_HELP),
    jobs: int = typer.Option(1, "--jobs", help="local: runs at a time (torch threads are split between them)."),
    cpus_per_task: int = typer.Option(1, "--cpus-per-task", help="ray: CPUs (and torch threads) per run."),
    ray_address: Optional[str] = typer.Option(None, "--ray-address", help="ray: join this cluster."),
    sets: Optional[List[str]] = typer.Option(None, "--set", help="Config overrides for every neural run."),
    preset: str = typer.Option(
        "bare",
        "--preset",
        help="Starting config of every neural run: bare (the paper's exact settings, the default) | paper | fast.",
    ),
    script_only: bool = typer.Option(False, "--script-only", help="Only write WORK/sweep.sh and its lines."),
    report_only: bool = typer.Option(False, "--report-only", help="Only aggregate the evaluations already in WORK."),
    over_time: bool = typer.Option(
        False, "--over-time", help="Evaluate every snapshot too (needs --set train.snapshot_every_s=S)."
    ),
    as_json: bool = typer.Option(False, "--json", help="Print the outcome (runs, script, report, counts) as JSON on stdout."),
):
    """Huber (several deltas) against L1, with and without floor segmentation, over seeds and noise levels."""
    from rnbf_cli.eval.sweep import LossSweep
    from rnbf_cli.eval.sweep import compare_losses as run_sweep

    sw = LossSweep(
        datasets=datasets,
        gt=gt,
        work=work,
        report_dir=report_dir,
        deltas=parse_floats(deltas, tuple(range(0, 20)), "--deltas") if deltas.strip() else [],
        seeds=[int(s) for s in (parse_floats(seeds, tuple(range(1, 50)), "--seeds") or [])],
        floor=floor,
        tsdf=tsdf,
        sets=list(sets or []),
        over_time=over_time,
        preset=preset,
    )
    ex = _executor(executor, jobs, cpus_per_task, ray_address, None)
    with progress() as bar:
        out = run_sweep(sw, ex, script_only=script_only, report_only=report_only, on_progress=_cell_bar(bar))
    if as_json:
        emit_json(out)
        return
    if out["script"]:
        stdout.print(f"{out['runs']} runs; the same sweep as a script: {out['script']}")
    if out["report"]:
        stdout.print(f"report: {out['report']}")


def _cell_bar(bar):
    """A progress callback: cells finished of all, with how many run and how many failed."""
    task = None

    def tell(finished: int, running: int, failed: int, total: int) -> None:
        nonlocal task
        text = f"cells ({running} running, {failed} failed)"
        if task is None:
            task = bar.add_task(text, total=total, completed=finished, rate="")
        else:
            bar.update(task, completed=finished, description=text)

    return tell


def register(app: typer.Typer) -> None:
    app.command("sweep")(handle_errors(sweep))
    app.command("compare-losses")(handle_errors(compare_losses))
