"""A sweep as a plain shell script: one line per cell, the same commands the runner runs, for
machines where neither the runner nor Ray is wanted (xargs -P, a scheduler's array job)."""

from __future__ import annotations

import shlex
from pathlib import Path

from rnbf_cli.sweep.cell import CELL_LOG, Cell, rnbf_command

CELL_COMMANDS = "cell_cmds.txt"
SCRIPT = "sweep.sh"


def shell_line(cell: Cell, threads: int) -> str:
    env = f"OMP_NUM_THREADS={threads} MKL_NUM_THREADS={threads}"
    log = shlex.quote(str(cell.folder / CELL_LOG))
    steps = [f"{env} {shlex.join(rnbf_command(step))} >> {log} 2>&1" for step in cell.steps]
    return f"mkdir -p {shlex.quote(str(cell.folder))} && " + " && ".join(steps)


def write_script(work: Path, cells: list[Cell], threads: int, report_cmd: str) -> Path:
    """WORK/cell_cmds.txt (a line per cell) and WORK/sweep.sh, which runs them JOBS at a time
    and ends with `report_cmd`."""
    from rnbf_cli.io import atomic_write_text
    work = Path(work)
    atomic_write_text(work / CELL_COMMANDS, "\n".join(shell_line(c, threads) for c in cells) + "\n")
    script = work / SCRIPT
    atomic_write_text(script, "#!/usr/bin/env bash\n# The sweep's cells as shell lines, JOBS at a time.\n"
                      "set -euo pipefail\ncd \"$(dirname \"$0\")\"\nJOBS=${JOBS:-2}\n"
                      f"xargs -P \"$JOBS\" -I{{}} sh -c '{{}}' < {CELL_COMMANDS}\n" + report_cmd + "\n")
    script.chmod(0o755)
    return script
