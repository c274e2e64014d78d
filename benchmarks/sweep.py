"""The sweep runner's parallelism on this machine: the same 4-cell sweep at `--jobs 1` and at
`--jobs 2` (local executor), each from an empty work folder. Writes docs/bench/sweep.json.

    python benchmarks/sweep.py [--sweeps tiny fixture] [--repeat N] [--out FILE]

Both sweeps are L1 and Huber x 2 seeds on the fixture (TUM, 40 frames), each cell `rnbf train`
then `rnbf eval --no-mesh`:
- tiny: the cells of tests/test_sweep.py (2 x 32 network, 40 rays, simulated 5 Hz: ~20 updates);
- fixture: the fixture's test config (3 x 64, 150 rays, every frame: ~800 updates).
At `--jobs 1` a cell's commands get every core; at `--jobs 2` each gets half. The ratio is what
running cells side by side buys over threading one cell: about s / 2 on 2 cores, where s is
how much faster one cell runs on 2 threads than on 1. With --repeat N each setting runs N
times, alternating, and the medians are reported (this machine's timings vary by 10-20 %).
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

import yaml
from results import record, when, write_result

ROOT = Path(__file__).resolve().parents[1]
GRID = {"seeds": [0, 1], "grid": {"loss.near_surface": ["l1", "huber"]}}
SWEEPS = {
    "tiny": {
        **GRID,
        "eval": ["--no-mesh", "--every", "10"],
        "set": {
            "model.hidden_layers": 2,
            "model.hidden_dim": 32,
            "model.concat_layer": 1,
            "sampling.rays_per_frame": 40,
            "keyframes.test_rays": 40,
            "train.rate": 5,
            "floor.method": "none",
        },
    },
    "fixture": {
        **GRID,
        "eval": ["--no-mesh"],
        "set": {
            "model.hidden_layers": 3,
            "model.hidden_dim": 64,
            "model.concat_layer": 1,
            "sampling.rays_per_frame": 150,
            "optim.lr": 0.0013,
            "floor.method": "none",
            "train.clock": "every-frame",
            "train.checkpoint_every": 1000,
        },
    },
}


def rnbf(*args) -> None:
    subprocess.run([sys.executable, "-m", "rnbf_cli.cli.main", *map(str, args)], check=True, stdout=subprocess.DEVNULL)


def timed_sweep(spec: Path, work: Path, jobs: int) -> float:
    start = time.perf_counter()
    rnbf("sweep", spec, "--work", work, "--jobs", jobs)
    return time.perf_counter() - start


def one_sweep(tmp: Path, name: str, repeat: int) -> dict:
    spec = tmp / f"{name}.yaml"
    spec.write_text(
        yaml.safe_dump({"datasets": [str(tmp / "ds")], "gt": str(ROOT / "fixtures" / "scene_mesh.ply"), **SWEEPS[name]})
    )
    times: dict[int, list[float]] = {1: [], 2: []}
    for k in range(repeat):
        for jobs in (1, 2):
            times[jobs].append(timed_sweep(spec, tmp / f"{name}_jobs{jobs}_{k}", jobs))
    cells = [json.loads((tmp / f"{name}_jobs{j}_0" / "results.json").read_text())["cells"] for j in (1, 2)]
    l1 = [[round(100 * c["result"]["runs"][0]["visible"]["observed"]["l1"], 3) for c in cs] for cs in cells]
    t1, t2 = statistics.median(times[1]), statistics.median(times[2])
    return {
        "cells": 4,
        "repeats": repeat,
        "jobs1_s": round(t1, 1),
        "jobs2_s": round(t2, 1),
        "ratio": round(t2 / t1, 3),
        "jobs1_all_s": [round(t, 1) for t in times[1]],
        "jobs2_all_s": [round(t, 1) for t in times[2]],
        "visible_l1_cm": {"jobs1": l1[0], "jobs2": l1[1]},
        "same_results": l1[0] == l1[1],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sweeps", nargs="+", choices=sorted(SWEEPS), default=["tiny", "fixture"])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "bench" / "sweep.json")
    a = ap.parse_args()
    out = json.loads(a.out.read_text()) if a.out.exists() else {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        rnbf("ingest", ROOT / "fixtures" / "tum", tmp / "ds")
        for name in a.sweeps:
            out[name] = {
                **one_sweep(tmp, name, a.repeat),
                "command": f"python benchmarks/sweep.py --sweeps {name} --repeat {a.repeat}",
                "when": when(),
            }
    write_result(a.out, out)
    record("sweep", "make bench-sweep")


if __name__ == "__main__":
    main()
