"""`rnbf compare-losses`: the Huber-against-L1 ablation as one command."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from rnbf_cli.cli.common import handle_errors, progress, stdout


def register(app: typer.Typer) -> None:
    @app.command("compare-losses")
    @handle_errors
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
        over_time: bool = typer.Option(False, "--over-time", help="Evaluate every snapshot too (needs --set train.snapshot_every_s=S)."),
    ):
        """Huber (several deltas) against L1, with and without floor segmentation, over seeds and noise levels."""
        from rnbf_cli.cli.common import parse_floats
        from rnbf_cli.errors import ConfigError
        from rnbf_cli.eval.sweep import (aggregate, collect_run_reports, commands, plan, report, run_all,
                                         threads_per_job, write_script)
        floors = {"on": ["geometric"], "off": ["none"], "both": ["geometric", "none"]}.get(floor)
        if floors is None:
            raise ConfigError(f"--floor must be on, off or both (got '{floor}')")
        dl = parse_floats(deltas, tuple(range(0, 20)), "--deltas") if deltas.strip() else []
        sl = [int(s) for s in (parse_floats(seeds, tuple(range(1, 50)), "--seeds") or [])]
        for d in dl:
            if d <= 0:
                raise ConfigError(f"--deltas must be > 0 (got {d})")
        for ds in datasets:
            if not (ds / "manifest.json").exists():
                raise ConfigError(f"{ds}: not an rnbf dataset")
        extra = []
        for s in sets or []:
            extra += ["--set", s]
        js = plan(datasets, dl, floors, sl, tsdf)
        train, ev = commands(js, work.resolve(), gt.resolve(), extra, threads_per_job(jobs), over_time)
        rep = (report_dir or work / "report").resolve()
        if report_only:
            stdout.print(f"report: {report(aggregate(work, js), rep, collect_run_reports(work, js, rep))}")
            return
        import shlex
        import sys
        again = [sys.executable, "-m", "rnbf_cli.cli.main"] + sys.argv[1:] + ["--report-only"]
        script = write_script(work, train, ev, " ".join(shlex.quote(a) for a in again if a != "--script-only"))
        stdout.print(f"{len(js)} runs; the same sweep as a script: {script}")
        if script_only:
            return
        with progress() as bar:
            t = bar.add_task("train", total=len(train), rate="")
            run_all(train, jobs, lambda: bar.advance(t))
            e = bar.add_task("eval", total=len(ev), rate="")
            run_all(ev, jobs, lambda: bar.advance(e))
        path = report(aggregate(work, js), rep, collect_run_reports(work, js, rep))
        stdout.print(f"report: {path}")
