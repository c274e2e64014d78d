"""Training updates with glibc's default allocator settings against rnbf's (rnbf_cli/allocator.py):
median update time and minor page faults per update, for each preset.

Repository tooling: `python benchmarks/experiments/page_faults.py [--rounds 3] [--steps 15]`. Each round runs
one process per setting and preset, in turn (the setting is made at import, so it needs its own
process), so both settings see the same drift of a shared machine. Prints a markdown table.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

_CHILD = """
import json, resource, statistics, sys, tempfile
from pathlib import Path
sys.path.insert(0, {bench!r})
import bench
from rnbf_cli.config import build_config
ds = bench._fixture_dataset(Path(tempfile.mkdtemp()))
sdf = bench._trainer(ds, build_config(None, [], {{}}, {preset!r}).to_dict(), True, "cpu")
for _ in range(3):
    sdf.step()
faults = lambda: resource.getrusage(resource.RUSAGE_SELF).ru_minflt
f0 = faults()
times = bench.timed(sdf.step, {steps}, warm=0)
print(json.dumps({{"kept": bench.PROCESS["keeps_freed_memory"], "median_s": statistics.median(times),
                  "faults_per_update": (faults() - f0) / {steps}}}))
"""


def run_child(preset: str, keep: bool, steps: int) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
    env["RNBF_KEEP_FREED_MEMORY"] = "1" if keep else "0"
    code = _CHILD.format(bench=str(ROOT / "benchmarks"), preset=preset, steps=steps)
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--steps", type=int, default=15)
    args = ap.parse_args()
    res: dict[tuple[str, bool], list[dict]] = {}
    for r in range(args.rounds):
        for preset in ("fast", "paper"):
            for keep in (False, True):
                res.setdefault((preset, keep), []).append(run_child(preset, keep, args.steps))
                print(f"round {r + 1}: {preset} kept={keep}: {res[(preset, keep)][-1]}", file=sys.stderr)
    print(
        "| preset | glibc defaults: update (median of rounds) | faults / update | kept memory: update | faults / update | ratio |"
    )
    print("|---|---|---|---|---|---|")
    for preset in ("fast", "paper"):
        d = [statistics.median(x["median_s"] for x in res[(preset, k)]) for k in (False, True)]
        f = [statistics.median(x["faults_per_update"] for x in res[(preset, k)]) for k in (False, True)]
        rounds = ", ".join(f"{a['median_s']:.3f}/{b['median_s']:.3f}" for a, b in zip(res[(preset, False)], res[(preset, True)]))
        print(f"| {preset} | {d[0]:.3f} s | {f[0]:,.0f} | {d[1]:.3f} s | {f[1]:,.0f} | {d[0] / d[1]:.2f}x (rounds: {rounds}) |")


if __name__ == "__main__":
    main()
