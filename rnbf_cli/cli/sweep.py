"""`rnbf compare-losses`: the Huber-against-L1 ablation as one command."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from rnbf_cli.cli.common import handle_errors, parse_floats, progress, stdout


def compare_losses(
    datasets: List[Path] = typer.Argument(..., help="One dataset per noise level (e.g. from `rnbf render --noise`)."),
    gt: Path = typer.Option(..., "--gt", help="The ground-truth mesh."),
    work: Path = typer.Option(Path("sweep-work"), "--work", help="Runs, evaluations and sweep.sh go here."),
    report_dir: Optional[Path] = typer.Option(None, "--report", help="Report folder (default WORK/report)."),
    deltas: str = typer.Option("0.01 0.05 0.1", help="Huber deltas to compare with L1."),
    seeds: str = typer.Option("0 1 2", help="Seeds."),
    floor: str = typer.Option("both", help="Floor segmentation: on (geometric), off (none) or both."),
    tsdf: bool = typer.Option(False, "--tsdf", help="Add the TSDF fusion baseline per dataset and floor setting."),
    jobs: int = typer.Option(1, "--jobs", help="Runs in parallel (torch threads are split between them)."),
    sets: Optional[List[str]] = typer.Option(None, "--set", help="Config overrides for every neural run."),
    script_only: bool = typer.Option(False, "--script-only", help="Only write WORK/sweep.sh and the command lists."),
    report_only: bool = typer.Option(False, "--report-only", help="Only aggregate the evaluations already in WORK."),
    over_time: bool = typer.Option(False, "--over-time", help="Evaluate every snapshot too (needs --set "
                                   "train.snapshot_every_s=S)."),
):
    """Huber (several deltas) against L1, with and without floor segmentation, over seeds and noise levels."""
    import shlex
    import sys

    from rnbf_cli.eval.sweep import LossSweep
    from rnbf_cli.eval.sweep import compare_losses as run_sweep
    sw = LossSweep(datasets=datasets, gt=gt, work=work, report_dir=report_dir,
                   deltas=parse_floats(deltas, tuple(range(0, 20)), "--deltas") if deltas.strip() else [],
                   seeds=[int(s) for s in (parse_floats(seeds, tuple(range(1, 50)), "--seeds") or [])],
                   floor=floor, tsdf=tsdf, jobs=jobs, sets=list(sets or []), over_time=over_time)
    again = [sys.executable, "-m", "rnbf_cli.cli.main"] + sys.argv[1:] + ["--report-only"]
    report_cmd = " ".join(shlex.quote(a) for a in again if a != "--script-only")
    with progress() as bar:
        out = run_sweep(sw, report_cmd, script_only=script_only, report_only=report_only,
                        on_stage=lambda name, n: _counter(bar, name, n))
    if out["script"]:
        stdout.print(f"{out['runs']} runs; the same sweep as a script: {out['script']}")
    if out["report"]:
        stdout.print(f"report: {out['report']}")


def _counter(bar, name: str, total: int):
    task = bar.add_task(name, total=total, rate="")
    return lambda: bar.advance(task)


def register(app: typer.Typer) -> None:
    app.command("compare-losses")(handle_errors(compare_losses))
