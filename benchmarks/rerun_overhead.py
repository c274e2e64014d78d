"""What `rnbf train --rerun` costs: the fixture's demo training (scripts/demo.sh's config) with
and without a live Rerun recording, alternating, N times each. Writes docs/bench/rerun.json.

    python benchmarks/rerun_overhead.py [--repeat 3] [--out FILE]

Reported: the command's wall time and the training loop's own (run.json wall_s), medians and
minima (this machine's neighbours make single runs vary by tens of percent), and the time the
training loop spent inside the recorder's calls (its own clock), a figure the neighbours barely
move.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from results import record, when, write_result

ROOT = Path(__file__).resolve().parents[1]
DEMO = [
    "--clock",
    "every-frame",
    "--snapshot-every",
    "1",
    "--set",
    "model.hidden_layers=3",
    "--set",
    "model.hidden_dim=64",
    "--set",
    "model.concat_layer=1",
    "--set",
    "sampling.rays_per_frame=100",
    "--set",
    "optim.lr=0.0013",
]


def rnbf(*args) -> tuple[float, str]:
    start = time.perf_counter()
    out = subprocess.run(
        [sys.executable, "-m", "rnbf_cli.cli.main", *map(str, args)],
        check=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    ).stdout
    return time.perf_counter() - start, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "bench" / "rerun.json")
    a = ap.parse_args()
    runs: dict[str, dict[str, list[float]]] = {k: {"command_s": [], "train_s": []} for k in ("plain", "rerun")}
    in_recorder: list[float] = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        rnbf("ingest", ROOT / "fixtures" / "scene_mcap", tmp / "ds")
        for k in range(a.repeat):
            for mode in ("plain", "rerun"):
                run = tmp / f"{mode}{k}"
                extra = ["--rerun", tmp / f"{mode}{k}.rrd"] if mode == "rerun" else []
                wall, out = rnbf("train", tmp / "ds", "--out", run, *DEMO, *extra, "--json")
                runs[mode]["command_s"].append(wall)
                runs[mode]["train_s"].append(json.loads((run / "run.json").read_text())["wall_s"])
                if mode == "rerun":
                    in_recorder.append(json.loads(out[out.index("{") :])["rerun"]["seconds_in_recorder"])
        size = (tmp / "rerun0.rrd").stat().st_size
    med = {m: {k: statistics.median(v) for k, v in d.items()} for m, d in runs.items()}
    best = {m: {k: min(v) for k, v in d.items()} for m, d in runs.items()}
    share = [r / t for r, t in zip(in_recorder, runs["rerun"]["train_s"])]
    out = {
        "repeats": a.repeat,
        "runs": runs,
        "median": med,
        "min": best,
        "recording_mb": round(size / 1e6, 2),
        "overhead_command": round(med["rerun"]["command_s"] / med["plain"]["command_s"] - 1, 4),
        "overhead_train": round(med["rerun"]["train_s"] / med["plain"]["train_s"] - 1, 4),
        "overhead_train_min": round(best["rerun"]["train_s"] / best["plain"]["train_s"] - 1, 4),
        "seconds_in_recorder": in_recorder,
        "in_recorder_share_median": round(statistics.median(share), 4),
        "command": f"python benchmarks/rerun_overhead.py --repeat {a.repeat}",
        "when": when(),
    }
    write_result(a.out, out)
    record("rerun", "make bench-rerun")


if __name__ == "__main__":
    main()
