"""Run a plan of cells on an executor: skip the complete ones, run the rest, keep going past
failures, and gather every cell's record into one results table.

`compare-losses`, `rnbf sweep` (and any batch job built on cells) go through `run_sweep`, so
resume, progress and failure reporting behave the same everywhere.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from rnbf_cli.errors import CellsFailed, ConfigError
from rnbf_cli.io import atomic_write_json
from rnbf_cli.sweep.cell import DONE, Cell

RESULTS_JSON = "results.json"
WORK_MARKER = ".rnbf-sweep"  # a work folder a sweep made: rerunning into it resumes; no other folder is taken


def is_earlier_sweep(work: Path) -> bool:
    """A work folder of an rnbf before the marker: its cells hold the runner's own records."""
    from rnbf_cli.sweep.cell import CELL_JSON

    return any(Path(work).glob(f"cells/*/{CELL_JSON}"))


Progress = Callable[[int, int, int, int], None]  # (finished, running, failed, total)


@dataclass
class SweepOutcome:
    total: int
    skipped: int  # complete before this run
    ran: int = 0
    failed: list[dict] = field(default_factory=list)
    seconds: float = 0.0
    records: list[dict] = field(default_factory=list)  # every cell's record, in plan order

    def summary(self) -> dict:
        return {
            "cells": self.total,
            "skipped": self.skipped,
            "ran": self.ran,
            "failed": len(self.failed),
            "seconds": round(self.seconds, 2),
        }


def check_plan(cells: list[Cell]) -> None:
    names = [c.name for c in cells]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ConfigError(f"the sweep plans two cells named {dup[0]}: make the grid values distinct")


def run_sweep(cells: list[Cell], executor, on_progress: Progress | None = None) -> SweepOutcome:
    """Run every cell not yet complete. A failed cell is recorded (with its log) and the others
    go on; an interrupt stops the running commands and leaves their cells unmarked."""
    check_plan(cells)
    todo = [c for c in cells if not c.is_done()]
    out = SweepOutcome(total=len(cells), skipped=len(cells) - len(todo))
    finished = out.skipped
    tell = on_progress or (lambda *a: None)
    running = 0

    def set_running(n: int) -> None:
        nonlocal running
        running = n
        tell(finished, running, len(out.failed), out.total)

    start = time.perf_counter()
    tell(finished, 0, 0, out.total)
    for rec in executor.run(todo, set_running):
        finished += 1
        out.ran += 1
        if rec.get("status") != DONE:
            out.failed.append(rec)
        tell(finished, max(0, running - 1), len(out.failed), out.total)
    out.seconds = time.perf_counter() - start
    out.records = [c.status() or {"name": c.name, "status": "missing", "params": c.params} for c in cells]
    return out


def write_results(work: Path, outcome: SweepOutcome, executor) -> Path:
    """WORK/results.json: the executor, the run's counts and every cell's record (params, result)."""
    path = Path(work) / RESULTS_JSON
    atomic_write_json(path, {"executor": executor.describe(), "run": outcome.summary(), "cells": outcome.records})
    return path


def raise_if_failed(outcome: SweepOutcome) -> None:
    if not outcome.failed:
        return
    first = outcome.failed[0]
    where = f"exit {first.get('exit_code')}: {first.get('error', first.get('status'))}; log {first.get('log', '-')}"
    raise CellsFailed(
        f"{len(outcome.failed)} of {outcome.total} sweep cells failed, the others completed; first: {first['name']} ({where})"
    )
