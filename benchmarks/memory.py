"""Peak memory of a long run: a recording looped until training makes UPDATES updates, with the
keyframe store bounded by `keyframes.max_memory_mb`. Writes docs/bench/memory.json.

    python benchmarks/memory.py [--loops 10] [--updates 3000] [--budget-mb 1024 256] [--out FILE]

7-Scenes redkitchen (640 x 480, 200 frames) is written `--loops` times in a row, each loop's
stamps after the last, so the camera revisits the same places: iSDF's keyframe test keeps adding
frames, and an unbounded store grows with the recording. Each run is its own process, with the
CPU preset network (memory is the frames', not the MLP's)
and the default simulated 10 Hz clock: 10 loops of the 33 s recording give 3,000 updates.
The peak is VmHWM (/proc/self/status), not ru_maxrss: Linux carries ru_maxrss over fork and exec,
so a child reports its parent's peak whenever that was higher.
"""

from __future__ import annotations

from rnbf_cli.process import configure_process

PROCESS = configure_process()  # the CLI's settings (the OpenMP spin above all), before torch loads

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SEVEN = ROOT.parent / "shared" / "data" / "7scenes-redkitchen"
PRESET = {
    "model": {"hidden_layers": 3, "hidden_dim": 64, "concat_layer": 1},
    "sampling": {"rays_per_frame": 100},
    "train": {"clock": "simulated", "rate": 10.0, "checkpoint_every": 1000},
}


def looped_dataset(out: Path, loops: int) -> Path:
    from rnbf_cli.dataset.sources import open_source
    from rnbf_cli.dataset.store import write_dataset
    from rnbf_cli.readers.base import DropLog, Frame, ReadOptions

    src = open_source(SEVEN, None, ReadOptions())
    span = src.entries[-1].stamp - src.entries[0].stamp + 1 / 30

    def frames():
        for k in range(loops):
            for f in src:
                yield Frame(f.index, f.timestamp + k * span, f.depth, f.pose, f.intrinsics, f.rgb, f.name)

    write_dataset(frames(), out, source=f"{SEVEN} x{loops}", source_format="7scenes", drops=DropLog())
    return out


def one_run(ds: Path, out: Path, updates: int, budget_mb: float) -> dict:
    """In this process: train, then report the peak resident memory."""
    from rnbf_cli.config import Config
    from rnbf_cli.sdf.run import train_run

    cfg = Config.from_dict(PRESET | {"keyframes": {"max_memory_mb": budget_mb}})
    cfg.train.max_updates = updates
    t = time.perf_counter()
    s = train_run(ds, out, cfg)
    return {
        "budget_mb": budget_mb,
        "updates": s["updates"],
        "keyframes": s["keyframes"],
        "keyframes_evicted": s["keyframes_evicted"],
        "keyframe_mb": s["keyframe_mb"],
        "peak_rss_mb": peak_resident_mb(),
        "wall_s": time.perf_counter() - t,
    }


def peak_resident_mb() -> float:
    """This process's peak resident memory since its exec (Linux's VmHWM, in kB)."""
    with open("/proc/self/status") as f:
        return next(int(l.split()[1]) for l in f if l.startswith("VmHWM:")) / 1024


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--loops", type=int, default=10)
    ap.add_argument("--updates", type=int, default=3000)
    ap.add_argument("--budget-mb", type=float, nargs="+", default=[1024.0, 256.0])
    ap.add_argument("--out", default=str(ROOT / "docs" / "bench" / "memory.json"))
    ap.add_argument("--child", nargs=3, metavar=("DATASET", "RUN", "BUDGET"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(one_run(Path(args.child[0]), Path(args.child[1]), args.updates, float(args.child[2]))))
        return
    command = "python benchmarks/memory.py " + " ".join(sys.argv[1:]) if sys.argv[1:] else "make bench-memory"
    res = {"command": command, "loops": args.loops, "runs": []}
    with tempfile.TemporaryDirectory() as tmp:
        ds = looped_dataset(Path(tmp) / "looped", args.loops)
        for b in args.budget_mb:
            r = subprocess.run(
                [
                    sys.executable,
                    __file__,
                    "--updates",
                    str(args.updates),
                    "--child",
                    str(ds),
                    str(Path(tmp) / f"run{b:g}"),
                    str(b),
                ],
                capture_output=True,
                text=True,
                check=True,
            )
            res["runs"].append(json.loads(r.stdout.strip().splitlines()[-1]))
            print(res["runs"][-1], flush=True)
    Path(args.out).write_text(json.dumps(res, indent=2) + "\n")
    if Path(args.out).resolve() == (ROOT / "docs" / "bench" / "memory.json").resolve():
        from results import record

        record("memory", command)


if __name__ == "__main__":
    main()
