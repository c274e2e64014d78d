"""A sweep as plain shell scripts, for machines where neither the runner nor Ray is wanted
(xargs -P, a scheduler's array job): one script per cell, the same commands the runner runs.

Every argument is written quoted (shlex), one command per line, and the scripts are run as
files (`bash FILE`), never as strings handed to a shell: a dataset path with a space, a quote
or a `;` stays one argument.
"""

from __future__ import annotations

import shlex
from pathlib import Path

from rnbf_cli.io import atomic_write_text
from rnbf_cli.sweep.cell import CELL_LOG, Cell, rnbf_command

SCRIPTS = "scripts"  # WORK/scripts/NAME.sh, one per cell
CELL_SCRIPTS = "cell_scripts.txt"  # their paths, a line each (an array job runs line K)
SCRIPT = "sweep.sh"


def cell_script(cell: Cell, threads: int) -> str:
    """The cell's commands as a bash script: its folder, then each step, its output in the cell's log."""
    log = shlex.quote(str(cell.folder / CELL_LOG))
    lines = [
        "#!/usr/bin/env bash",
        f"# sweep cell {cell.name}",
        "set -euo pipefail",
        f"export OMP_NUM_THREADS={int(threads)} MKL_NUM_THREADS={int(threads)}",
        f"mkdir -p {shlex.quote(str(cell.folder))}",
    ]
    lines += [f"{shlex.join(rnbf_command(step))} >> {log} 2>&1" for step in cell.steps]
    return "\n".join(lines) + "\n"


def write_script(work: Path, cells: list[Cell], threads: int, report: list[str] | None = None) -> Path:
    """WORK/scripts/NAME.sh (a script per cell), WORK/cell_scripts.txt (their paths) and
    WORK/sweep.sh, which runs them JOBS at a time and then, when given, the `report` command."""
    work = Path(work).resolve()
    paths = []
    for c in cells:
        path = work / SCRIPTS / f"{c.name}.sh"
        atomic_write_text(path, cell_script(c, threads))
        path.chmod(0o755)
        paths.append(path)
    atomic_write_text(work / CELL_SCRIPTS, "".join(f"{p}\n" for p in paths))
    script = work / SCRIPT
    body = [
        "#!/usr/bin/env bash",
        "# The sweep's cells, JOBS at a time: each cell's script run as a file by bash.",
        "set -euo pipefail",
        'cd "$(dirname "$0")"',
        "JOBS=${JOBS:-2}",
        f'tr "\\n" "\\0" < {CELL_SCRIPTS} | xargs -0 -n 1 -P "$JOBS" bash',
    ]
    if report:
        body.append(shlex.join(rnbf_command(report)))
    atomic_write_text(script, "\n".join(body) + "\n")
    script.chmod(0o755)
    return script
