"""One cell of a sweep: the `rnbf` commands that make one result, run in their own processes.

A cell is plain data (picklable, so Ray can ship it) and runs the same way under every
executor: its commands as subprocesses with a set thread count, their output in the cell's log,
and `cell.json` written last and atomically. A folder without `cell.json` is a cell that died
mid-way; it starts over from scratch. `cell.json` with status "done" and the same commands is
complete, and a rerun skips it, also after the work folder was moved (see `Cell.fingerprint`).
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from rnbf_cli.io import atomic_write_json
from rnbf_cli.output import replace_own_folder

CELL_JSON = "cell.json"
CELL_LOG = "log.txt"
DONE, FAILED = "done", "failed"
# exit statuses of a command that was stopped rather than failed: the cell is left unmarked
STOPPED = {130, -signal.SIGINT, -signal.SIGTERM, -signal.SIGKILL, 128 + signal.SIGTERM}


@dataclass(frozen=True)
class Cell:
    """`steps` are argument lists for `rnbf` (no program name); `result` is the JSON file, relative
    to the cell folder, that the cell's row is read from once every step succeeded."""

    name: str
    folder: Path
    steps: tuple[tuple[str, ...], ...]
    result: str
    params: dict = field(default_factory=dict)

    @property
    def fingerprint(self) -> str:
        """The commands' hash, with the cell's own folder written as `{cell}`: the commands name
        their outputs by absolute path, so without it a moved or renamed work folder would make
        every complete cell look changed and run again."""
        return _digest(self._steps_in("{cell}"))

    def _steps_in(self, root: str) -> list[list[str]]:
        """The steps with the cell's folder, wherever it starts an argument, replaced by `root`."""
        own = str(self.folder)
        return [[root + a[len(own) :] if a == own or a.startswith(own + os.sep) else a for a in s] for s in self.steps]

    def status(self) -> dict | None:
        """The recorded outcome, or None when the cell never finished (or its commands changed).
        A record of the earlier fingerprint (the commands with absolute paths) counts too, with
        the folder as it is or as its log names it. The log is named where the cell is now."""
        try:
            rec = json.loads((self.folder / CELL_JSON).read_text())
        except (OSError, ValueError):
            return None
        roots = {str(self.folder)} | ({str(Path(rec["log"]).parent)} if isinstance(rec.get("log"), str) else set())
        if rec.get("fingerprint") not in {self.fingerprint} | {_digest(self._steps_in(r)) for r in roots}:
            return None
        return rec | {"log": str(self.folder / CELL_LOG)}

    def is_done(self) -> bool:
        rec = self.status()
        return rec is not None and rec.get("status") == DONE


def _digest(steps: list[list[str]]) -> str:
    return hashlib.sha256(json.dumps(steps).encode()).hexdigest()[:16]


def rnbf_command(args) -> list[str]:
    """The interpreter running now, so a cell uses the same installed rnbf as the runner."""
    return [sys.executable, "-m", "rnbf_cli.cli.main", *map(str, args)]


def thread_env(threads: int) -> dict:
    n = str(max(1, int(threads)))
    return {**os.environ, "OMP_NUM_THREADS": n, "MKL_NUM_THREADS": n}


class Supervisor:
    """The child processes running now, so an interrupted runner can stop them all."""

    def __init__(self):
        self.children: set[subprocess.Popen] = set()

    def stop_all(self) -> None:
        for p in list(self.children):
            if p.poll() is None:
                p.terminate()
        for p in list(self.children):
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()


def run_cell(cell: Cell, threads: int, supervisor: Supervisor | None = None) -> dict:
    """Run the cell's steps from scratch and record the outcome. Never raises for a failed step:
    the outcome says which step failed, with its exit code and its last line of output."""
    # died mid-way, failed, or planned differently: start over, in a folder only a cell ever wrote
    replace_own_folder(cell.folder, (CELL_LOG, CELL_JSON), "sweep cell")
    log_path = cell.folder / CELL_LOG
    start = time.perf_counter()
    with open(log_path, "w", errors="surrogateescape") as log:  # a path that is not UTF-8 is logged as its bytes
        for i, step in enumerate(cell.steps):
            log.write(f"$ rnbf {' '.join(step)}\n")
            log.flush()
            rc = _run_step(rnbf_command(step), log, threads, supervisor)
            if rc in STOPPED:
                return {"name": cell.name, "status": "stopped", "exit_code": rc}
            if rc != 0:
                return _record(cell, FAILED, start, exit_code=rc, step=i, error=_last_line(log_path))
    try:
        result = json.loads((cell.folder / cell.result).read_text())
    except (OSError, ValueError) as e:
        return _record(cell, FAILED, start, exit_code=1, step=len(cell.steps) - 1, error=f"no result: {e}")
    return _record(cell, DONE, start, result=result)


def _run_step(argv, log, threads: int, supervisor: Supervisor | None) -> int:
    proc = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=thread_env(threads))
    if supervisor is not None:
        supervisor.children.add(proc)
    try:
        return proc.wait()
    except BaseException:  # interrupted or cancelled (Ray): the command stops with the cell
        proc.terminate()
        proc.wait()
        raise
    finally:
        if supervisor is not None:
            supervisor.children.discard(proc)


def _last_line(log_path: Path) -> str:
    lines = [l.strip() for l in log_path.read_text(errors="replace").splitlines() if l.strip()]
    errors = [l for l in lines if l.startswith("error:")]
    return (errors or lines or ["(no output)"])[-1][:300]


def _record(cell: Cell, status: str, start: float, **extra) -> dict:
    rec = {
        "name": cell.name,
        "status": status,
        "fingerprint": cell.fingerprint,
        "params": cell.params,
        "seconds": round(time.perf_counter() - start, 3),
        "log": str(cell.folder / CELL_LOG),
        **extra,
    }
    atomic_write_json(cell.folder / CELL_JSON, rec)
    return rec
