"""What the frame cloud costs a run as the map grows: per frame, adding its draw; per update,
the nearest-point search of the `pc` bound (its index kept up to date included). Against the
reference search in the same invocation: one k-d tree over all the current points, rebuilt
whenever they change (`ChangingPoints.SMALL` set past any size), which is what every search did
before `ChangingPoints`.

Repository tooling. Trains one dataset with one preset in each mode, one process each, in turn
(`--rounds` times), and prints a markdown table by tenth of the run: the cloud's voxels, the
add (ms a frame; the same code in both modes), the search (ms an update) and the whole update. For example, office0's
whole trajectory at full resolution:

    rnbf render $REPLICA/mesh.ply OFFICE --poses $REPLICA/traj.txt --noise d435 --seed 0
    python benchmarks/experiments/cloud_upkeep.py OFFICE --preset fast --set train.rate=30 --set floor.method=none
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

_CHILD = """
import json, sys, time
from pathlib import Path
import rnbf_cli.sdf.online as online, rnbf_cli.sdf.run as runmod, rnbf_cli.sdf.surface_cloud as sc
from rnbf_cli.config import build_config
from rnbf_cli.geometry.nearest import ChangingPoints
if {one_tree}:
    ChangingPoints.SMALL = float("inf")
rows = []  # per frame: voxels, add s, search s, searches, update s
add, nearest, step = sc.FrameCloud.add, sc.FrameCloud.nearest, online.OnlineSDF.step
def timed_add(cloud, frame):
    t = time.perf_counter(); add(cloud, frame); rows.append([cloud.points, time.perf_counter() - t, 0.0, 0, 0.0])
def timed_nearest(cloud, pts):
    t = time.perf_counter(); out = nearest(cloud, pts)
    if rows:
        rows[-1][2] += time.perf_counter() - t; rows[-1][3] += 1
    return out
def timed_step(sdf, timings=None):
    t = time.perf_counter(); out = step(sdf, timings)
    if rows:
        rows[-1][4] += time.perf_counter() - t
    return out
sc.FrameCloud.add, sc.FrameCloud.nearest, online.OnlineSDF.step = timed_add, timed_nearest, timed_step
cfg = build_config(None, ["train.seed=0", *{sets!r}], {{}}, {preset!r})
summary = runmod.train_run(Path({data!r}), Path({out!r}), cfg, force=True)
print(json.dumps({{"rows": rows, "wall_s": summary["wall_s"], "updates": summary["updates"]}}))
"""


def run_mode(data: Path, preset: str, sets: list[str], one_tree: bool) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        code = _CHILD.format(one_tree=one_tree, sets=sets, preset=preset, data=str(data), out=str(Path(tmp) / "run"))
        done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def tenths(result: dict) -> list[tuple[int, float, float, float]]:
    """(voxels at the end, add ms a frame, search ms an update, update ms) per tenth of the frames."""
    a = np.asarray(result["rows"], float)
    size = max(len(a) // 10, 1)
    out = []
    for lo in range(0, len(a), size):
        b = a[lo : lo + size]
        n = max(b[:, 3].sum(), 1)
        out.append((int(b[-1, 0]), 1e3 * b[:, 1].mean(), 1e3 * b[:, 2].sum() / n, 1e3 * b[:, 4].sum() / n))
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dataset", type=Path)
    ap.add_argument("--preset", default="fast")
    ap.add_argument("--set", dest="sets", action="append", default=[])
    ap.add_argument("--rounds", type=int, default=1)
    args = ap.parse_args(argv)
    results = {"incremental": [], "one tree": []}
    for _ in range(args.rounds):
        for mode in results:
            results[mode].append(run_mode(args.dataset, args.preset, args.sets, mode == "one tree"))
    print(f"{args.dataset.name}, --preset {args.preset} {' '.join('--set ' + s for s in args.sets)}")
    for mode, runs in results.items():
        walls = ", ".join(f"{r['wall_s']:.1f}" for r in runs)
        print(f"{mode}: wall {walls} s for {runs[0]['updates']} updates")
    print(
        "\n| frames | voxels | add (ms a frame) | search, one tree (ms an update) | search | "
        "update, one tree (ms) | update |\n|---|---|---|---|---|---|---|"
    )
    inc, ref = tenths(results["incremental"][-1]), tenths(results["one tree"][-1])
    size = max(len(results["incremental"][-1]["rows"]) // 10, 1)
    for k, (a, b) in enumerate(zip(inc, ref)):
        print(f"| {k * size}+ | {a[0]} | {a[1]:.1f} | {b[2]:.1f} | {a[2]:.1f} | {b[3]:.1f} | {a[3]:.1f} |")


if __name__ == "__main__":
    main()
