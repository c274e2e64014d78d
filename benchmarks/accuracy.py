"""`make accuracy`: each preset's accuracy and speed beside the TSDF baseline, as a user runs them,
on sequences where the camera travels.

Repository tooling, not part of the installed package. Everything goes through the `rnbf` CLI:
1. Replica office0 rendered at full resolution (1200 x 680) with D435-like noise along three
   camera paths at 30 fps (SEQUENCES): poses 0-299; poses 0-999 at every 3rd; and `tour`, a
   loop round the room with the camera looking ahead.
2. Each preset trained on each with --floor none at the simulated `--rates` (30: about 300
   updates over the 10-11 s clips, the default column; `make accuracy-full` adds 10 and 100),
   and the TSDF baseline. The trainings run two at a time on one thread each (`--jobs`, longest
   first): on 2 cores that does ~1.2-1.35x the work of one run on both threads.
3. `rnbf eval` on the observed surfaces: visible-region L1, signed error, the share of points
   0.2-1 m out that are overestimated by more than 5 cm, the same per sixth of the sequence (by
   the frame that saw each point: what a field forgets shows there), keyframes and memory.
4. 7-Scenes redkitchen: train on frames 0, 2, 4, ..., score the surface residual on frames
   1, 3, 5, ... (`rnbf eval --holdout`), also by thirds in time, for each preset, for iSDF's
   schedule without this project's additions (PREVIOUS_DEFAULT) and the TSDF.

A run folder that is already complete with the same recipe is kept, so a second run only
re-scores. Writes docs/accuracy/accuracy.json and its section of BENCHMARKS.md (results_page.py).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from results import record, when, write_result

from rnbf_cli.config import parse_set
from rnbf_cli.presets import preset_values

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"
REPLICA = SHARED / "replica-office0"
KITCHEN = SHARED / "7scenes-redkitchen"
PRESETS = ("paper", "fast")
RATES = (10, 30, 100)
RECIPE = "recipe.json"  # beside each run folder: what it was trained from
# iSDF's own schedule and loss without this project's additions (no warm-up, clamp, cloud, band or average), as config keys.
PREVIOUS_DEFAULT = [
    f"--set={kv}"
    for kv in (
        "sampling.clamp_surface=false",
        "train.warmup_iters=0",
        "optim.lr=0.0004",
        "train.matmul_precision=highest",
        "keyframes.test_model=current",
        "sampling.window_latest=2",
        "sampling.window_recent_keyframe=false",
        "sampling.bound_keyframe_points=0",
        "loss.huber_delta=0.05",
        "loss.huber_per_delta=false",
        "sampling.bound_frame_points=0",
        "loss.trunc_distance=0.28327",
        "train.served_average=0",
    )
]


def rnbf(*args: str, capture: bool = False, threads: int | None = None, log: Path | None = None) -> str:
    """Run the CLI; with `threads`, as many OpenMP threads; with `log`, its output into that file."""
    cmd = [sys.executable, "-m", "rnbf_cli.cli.main", *map(str, args)]
    print("$ rnbf " + " ".join(map(str, args)) + (f"  > {log}" if log else ""), flush=True)
    env = None if threads is None else {**os.environ, "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads)}
    if log is not None:
        with log.open("w") as f:
            if subprocess.run(cmd, stdout=f, stderr=f, env=env).returncode:
                raise SystemExit(f"rnbf {args[0]} failed; see {log}")
        return ""
    r = subprocess.run(cmd, check=True, capture_output=capture, text=True, env=env)
    return r.stdout if capture else ""


def _set_keys(args: tuple[str, ...]) -> set[str]:
    """The config keys a run's `--set KEY=VALUE` / `--set=KEY=VALUE` arguments give."""
    vals = [a.removeprefix("--set=") for a in args if a.startswith("--set=")]
    vals += [args[i + 1] for i, a in enumerate(args[:-1]) if a == "--set"]
    return {parse_set(v)[0] for v in vals}


def recipe(args: tuple[str, ...]) -> dict:
    """What a run folder was made from: its arguments and its preset's keys as the code has them
    now, so that a kept run whose preset has changed since is trained again. Keys that the run's
    own --set overrides are left out: a change to them does not change the run."""
    if "--method" in args:
        return {"args": list(args), "preset": None}
    preset = args[args.index("--preset") + 1] if "--preset" in args else None
    given = _set_keys(args)
    return {"args": list(args), "preset": {k: v for k, v in preset_values(preset).items() if k not in given}}


def recipe_path(run: Path) -> Path:
    """Beside the run folder, not in it: written before training starts (`--force` clears the
    folder), so an interrupted run is known to be of the same recipe and is resumed."""
    return run.with_name(run.name + "." + RECIPE)


def same_recipe(run: Path, args: tuple[str, ...]) -> bool:
    try:
        return json.loads(recipe_path(run).read_text()) == recipe(args)
    except (OSError, ValueError):
        return False


def complete(run: Path) -> bool:
    try:
        return json.loads((run / "run.json").read_text()).get("status") == "complete"
    except (OSError, ValueError):
        return False


def train(dataset: Path, run: Path, *args: str, threads: int | None = None) -> Path:
    """Train unless complete with the same recipe; an interrupted run of the same recipe (Ctrl-C,
    a killed make) is resumed. With `threads`, the run gets that many OpenMP threads and its output
    goes to RUN.log beside the folder (several runs share the terminal)."""
    same = same_recipe(run, args)
    if same and complete(run):
        return run
    if same and (run / "checkpoints" / "latest.pt").exists() and "--method" not in args:
        cmd = ("train", "--resume", run)
    else:
        recipe_path(run).write_text(json.dumps(recipe(args)))
        cmd = ("train", dataset, "--out", run, "--seed", "0", "--force", *args)
    rnbf(*cmd, threads=threads, log=None if threads is None else run.with_name(run.name + ".log"))
    return run


def cost(run: Path) -> float:
    """A run's rough share of the work, for the pool's order: the longest first, so that two
    workers finish together (a paper-preset run takes about five times a fast one's update)."""
    name = run.name
    rate = next((int(p[1:]) for p in name.split("_") if p.startswith("r") and p[1:].isdigit()), 30)
    per_update = 5.0 if "paper" in name or "previous" in name else 0.3 if "tsdf" in name else 1.0
    return per_update * rate


def train_all(jobs: list[tuple], workers: int) -> None:
    """Run (dataset, run, *args) trainings: in turn with every thread (workers 1), or on `workers`
    processes of cores / workers threads each, longest first. On a 2-core machine two one-thread
    runs do ~1.2-1.35x the updates of one two-thread run, so the whole set finishes sooner; each
    run's seconds per update are then those of a run beside another."""
    if workers <= 1:
        for dataset, run, *args in jobs:
            train(dataset, run, *args)
        return
    threads = max(1, (os.cpu_count() or 2) // workers)
    ordered = sorted(jobs, key=lambda j: -cost(j[1]))
    with ThreadPoolExecutor(workers) as pool:
        for f in [pool.submit(train, dataset, run, *args, threads=threads) for dataset, run, *args in ordered]:
            f.result()


# The office0 sequences, each rendered at 30 fps: (poses file, first N poses, every k-th, frame
# rate given to the poses). Today's benchmark, where the camera stays within a 0.9 m box; the first
# 1000 poses at every 3rd, which pan further; and `tour`, a 4.6 m loop round the room with the
# camera looking ahead as a robot's does, where each surface is in view for part of the loop only.
SEQUENCES = {
    "office0": ("traj.txt", 300, 1, 30.0),
    "office0-long": ("traj.txt", 1000, 3, 90.0),
    "tour": ("tour.traj.txt", 300, 1, 30.0),
}


def render_sequence(work: Path, name: str) -> Path:
    poses, first, every, fps = SEQUENCES[name]
    data = work / f"{name}_d435"
    if not (data / "manifest.json").exists():
        rnbf("render", REPLICA / "mesh.ply", data, "--poses", REPLICA / poses, "--first", str(first), "--every",
             str(every), "--fps", str(fps), "--noise", "d435", "--seed", "0", "--force")  # fmt: skip
    return data


def office_runs(work: Path, sequences, presets=PRESETS, rates=(30,), floors=()) -> dict[str, tuple]:
    """What to train on the office0 sequences, by table row: (dataset, run folder, *train args)."""
    runs = {}
    for seq in sequences:
        data = render_sequence(work, seq)
        for preset in presets:
            for rate in rates:
                runs[f"{seq} {preset} r{rate} floor-none"] = (data, work / f"{seq}_{preset}_r{rate}_none", "--preset",
                                                             preset, "--rate", str(rate), "--floor", "none")  # fmt: skip
            if preset in floors and seq == "office0":
                runs[f"{seq} {preset} r30 floor-default"] = (data, work / f"{seq}_{preset}_r30_default", "--preset",
                                                            preset, "--rate", "30")  # fmt: skip
        runs[f"{seq} tsdf floor-none"] = (data, work / f"{seq}_tsdf_none", "--method", "tsdf", "--floor", "none")
    return runs


def score_office(work: Path, jobs: dict[str, tuple]) -> list[dict]:
    """Each sequence's runs scored together against the mesh; a row per run."""
    rows = []
    for data in dict.fromkeys(job[0] for job in jobs.values()):
        runs = {name: job[1] for name, job in jobs.items() if job[0] == data}
        out = work / f"{data.name}_eval"
        report = json.loads(rnbf("eval", *runs.values(), "--gt", REPLICA / "mesh.ply", "--out", out, "--force", "--json",
                                 capture=True))  # fmt: skip
        rows += [office_row(name, run, r) for (name, run), r in zip(runs.items(), report["runs"])]
    return rows


def office_row(name: str, run: Path, r: dict) -> dict:
    obs = r["visible"]["observed"]
    meta = json.loads((run / "run.json").read_text())
    sixths = r["visible"]["observed_by_sixth"]
    return {
        "name": name,
        "sequence": name.split()[0],
        "updates": r["updates"],
        "l1": obs["l1"],
        "signed": obs["signed"],
        "overestimated_5cm": obs["overestimated_5cm"],
        "l1_by_sixth": [p["l1"] for p in sixths],
        "overestimated_5cm_by_sixth": [p["overestimated_5cm"] for p in sixths],
        "grad_cosine_distance": r["visible"]["grad_cosine_distance"],
        "f_score": r.get("mesh", {}).get("f_score"),
        "keyframes": meta.get("keyframes"),
        "keyframe_mb": meta.get("keyframe_mb"),
        "s_per_update": meta["wall_s"] / max(meta.get("updates") or meta.get("frames_used", 1), 1),
        "wall_s": meta["wall_s"],
        "memory_mb": (r["memory_bytes"] or 0) / 2**20,
        "cloud_mb": meta.get("bound_cloud_mb"),
    }


def kitchen_jobs(work: Path) -> list[tuple]:
    """What to train on 7-Scenes: (dataset, run folder, *train args), in the table's order."""
    full, even = work / "kitchen_all", work / "kitchen_even"
    if not (full / "manifest.json").exists():
        rnbf("ingest", KITCHEN, full, "--force")
    if not (even / "manifest.json").exists():
        rnbf("ingest", KITCHEN, even, "--every", "2", "--force")
    jobs = [(even, work / f"kitchen_{p}", "--preset", p) for p in PRESETS]
    jobs.append((even, work / "kitchen_previous_default", *PREVIOUS_DEFAULT))
    jobs.append((even, work / "kitchen_tsdf", "--method", "tsdf"))
    return jobs


def score_kitchen(work: Path, jobs: list[tuple]) -> list[dict]:
    report = json.loads(
        rnbf(
            "eval",
            *(j[1] for j in jobs),
            "--holdout",
            work / "kitchen_all",
            "--out",
            work / "kitchen_eval",
            "--force",
            "--json",
            capture=True,
        )
    )
    return report["runs"]


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=ROOT / "eval-work" / "accuracy")
    ap.add_argument("--sequences", default=" ".join(SEQUENCES), help="the office0 sequences to score")
    ap.add_argument("--rates", default="30", help="the simulated rates: 30 is the 300-update column; '10 30 100' the full matrix")
    ap.add_argument("--floor-presets", default="", help="presets also run with the default floor on office0 ('paper fast')")
    ap.add_argument("--jobs", type=int, default=2, help="trainings at a time, cores / jobs threads each (1: in turn)")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    args.work.mkdir(parents=True, exist_ok=True)
    rates = tuple(int(r) for r in args.rates.split())
    office = office_runs(args.work, args.sequences.split(), PRESETS, rates, args.floor_presets.split())
    kitchen = kitchen_jobs(args.work)
    train_all(list(office.values()) + kitchen, args.jobs)
    office, kitchen = score_office(args.work, office), score_kitchen(args.work, kitchen)
    wall = time.perf_counter() - t0
    write_result(
        ROOT / "docs" / "accuracy" / "accuracy.json", {"when": when(), "wall_s": wall, "office0": office, "kitchen": kitchen}
    )
    record("accuracy", "python benchmarks/accuracy.py " + " ".join(argv) if argv else "make accuracy")


if __name__ == "__main__":
    main(sys.argv[1:] or None)
