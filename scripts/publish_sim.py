"""Copy a simulation's report (report.md, sim.json, its figures and animations) into a docs
folder, as `make sim` publishes docs/sim; the trials' datasets and run folders stay behind.

    python scripts/publish_sim.py SIM_WORK docs/sim
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

from rnbf_cli.io import atomic_path


def publish(src: Path, dst: Path) -> list[Path]:
    files = [src / "report.md", src / "sim.json", *sorted(src.glob("paths_*.png")), *sorted(src.glob("movie_*.gif"))]
    missing = [f for f in files[:2] if not f.exists()]
    if missing:
        raise SystemExit(f"error: {missing[0]}: missing; run rnbf simulate into {src} first")
    dst.mkdir(parents=True, exist_ok=True)
    for f in files:
        with atomic_path(dst / f.name) as tmp:
            shutil.copyfile(f, tmp)
    return files


if __name__ == "__main__":
    if len(sys.argv) != 3:
        raise SystemExit(__doc__)
    for f in publish(Path(sys.argv[1]), Path(sys.argv[2])):
        print(f"{sys.argv[2]}/{f.name}")
