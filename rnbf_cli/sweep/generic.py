"""`rnbf sweep`: load a spec, run its cells, write the table."""

from __future__ import annotations

from pathlib import Path

from rnbf_cli.output import work_dir
from rnbf_cli.sweep.report import write_report
from rnbf_cli.sweep.runner import WORK_MARKER, Progress, is_earlier_sweep, raise_if_failed, run_sweep, write_results
from rnbf_cli.sweep.script import write_script
from rnbf_cli.sweep.spec import SweepSpec


def run_spec(
    spec_path: Path,
    work: Path,
    executor,
    on_progress: Progress | None = None,
    device: str | None = None,
    script_only: bool = False,
) -> dict:
    spec = SweepSpec.load(spec_path)
    if device:
        spec.train_args += ["--device", device]
    with work_dir(
        work, False, marker=WORK_MARKER, kind="sweep folder", inputs=(spec_path, *spec.datasets, spec.gt), adopt=is_earlier_sweep
    ):
        return _run(spec, work, executor, on_progress, script_only)


def _run(spec: SweepSpec, work: Path, executor, on_progress: Progress | None, script_only: bool) -> dict:
    cells = spec.cells(work)
    threads = getattr(executor, "threads", None) or getattr(executor, "cpus_per_task", 1)
    out = {"cells": len(cells), "script": str(write_script(work, cells, threads)), "results": None}
    if script_only:
        return out
    outcome = run_sweep(cells, executor, on_progress)
    out |= {
        "results": str(write_results(work, outcome, executor)),
        "report": str(write_report(work, outcome, executor.describe())),
        "run": outcome.summary(),
    }
    raise_if_failed(outcome)
    return out
