"""`make accuracy`: each preset's accuracy and speed beside the TSDF baseline, as a user runs them.

Repository tooling, not part of the installed package. Everything goes through the `rnbf` CLI:
1. Replica office0, poses 0-299 of its trajectory, rendered at full resolution (1200 x 680)
   with D435-like noise.
2. The paper preset trained at --rate 10, 30 and 100 (100, 300 and 1000 updates over the 10 s
   clip) with --floor none, and at --rate 30 with the default floor segmentation; the fast
   preset the same. The TSDF baseline (all frames) with --floor none. The trainings (these
   and step 4's) run two at a time on one thread each (`--jobs`, longest first): on 2 cores that
   does ~1.2-1.35x the work of one run on both threads. The whole command took 52 min on a
   2-core AMD EPYC without AMX: render and ingest 2 min, the trainings 41.5 (80 min of the two
   workers' time, 62 of it the paper preset's), scoring 8.5. One at a time, the set took 32.7
   min on the 2-core Xeon without fast's 1000-update run. (The fast preset's floor row, 1.5 min
   of one worker, was added after the 52-minute run.)
3. `rnbf eval` on the observed surfaces (visible-region L1, signed error, the share of points
   0.2-1 m out that are overestimated by more than 5 cm, gradient cosine distance, F-score).
4. 7-Scenes redkitchen: train on frames 0, 2, 4, ..., score the surface residual on frames
   1, 3, 5, ... (`rnbf eval --holdout`), for each preset, for today's default of the previous
   release (PREVIOUS_DEFAULT) and the TSDF.

A run folder that is already complete is kept, so a second `make accuracy` only re-scores.
Writes docs/accuracy/accuracy.json and its section of BENCHMARKS.md (results_page.py).
`--fast-rates` and `--floor-presets` choose the set (the table says which rows exist).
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


# The order the pool takes the runs in: the longest first, so that two workers finish together
# (the paper preset's 1000-update run alone is a third of the work).
COST = {
    "paper_r100_none": 0,
    "paper_r30_none": 1,
    "paper_r30_default": 2,
    "kitchen_paper": 3,
    "paper_r10_none": 4,
    "kitchen_previous_default": 5,
    "fast_r100_none": 6,
    "fast_r30_default": 7,
    "fast_r30_none": 8,
}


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
    ordered = sorted(jobs, key=lambda j: COST.get(j[1].name, len(COST)))
    with ThreadPoolExecutor(workers) as pool:
        for f in [pool.submit(train, dataset, run, *args, threads=threads) for dataset, run, *args in ordered]:
            f.result()


def office_runs(work: Path, presets=PRESETS, rates=RATES, floors=True) -> dict[str, tuple]:
    """What to train on office0, by table row: (dataset, run folder, *train args)."""
    data = work / "office0_d435"
    if not (data / "manifest.json").exists():
        rnbf(
            "render",
            REPLICA / "mesh.ply",
            data,
            "--poses",
            REPLICA / "traj.txt",
            "--first",
            "300",
            "--noise",
            "d435",
            "--seed",
            "0",
            "--force",
        )
    runs = {}
    for preset in presets:
        for rate in rates.get(preset, RATES):
            runs[f"{preset} r{rate} floor-none"] = (
                data,
                work / f"{preset}_r{rate}_none",
                "--preset",
                preset,
                "--rate",
                str(rate),
                "--floor",
                "none",
            )
        if preset in floors:
            runs[f"{preset} r30 floor-default"] = (data, work / f"{preset}_r30_default", "--preset", preset, "--rate", "30")
    runs["tsdf floor-none"] = (data, work / "tsdf_none", "--method", "tsdf", "--floor", "none")
    return runs


def score_office(work: Path, jobs: dict[str, tuple]) -> list[dict]:
    out = work / "office_eval"
    runs = {name: job[1] for name, job in jobs.items()}
    report = json.loads(
        rnbf("eval", *runs.values(), "--gt", REPLICA / "mesh.ply", "--out", out, "--force", "--json", capture=True)
    )
    rows = []
    for (name, run), r in zip(runs.items(), report["runs"]):
        obs = r["visible"]["observed"]
        meta = json.loads((run / "run.json").read_text())
        rows.append(
            {
                "name": name,
                "updates": r["updates"],
                "l1": obs["l1"],
                "signed": obs["signed"],
                "overestimated_5cm": obs["overestimated_5cm"],
                "grad_cosine_distance": r["visible"]["grad_cosine_distance"],
                "f_score": r.get("mesh", {}).get("f_score"),
                "s_per_update": meta["wall_s"] / max(meta.get("updates") or meta.get("frames_used", 1), 1),
                "wall_s": meta["wall_s"],
                "memory_mb": (r["memory_bytes"] or 0) / 2**20,
                "cloud_mb": meta.get("bound_cloud_mb"),
            }
        )
    return rows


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
    ap.add_argument("--fast-rates", default="10 30 100", help="the fast preset's rates")
    ap.add_argument("--floor-presets", default="paper fast", help="presets also run with the default floor ('paper fast')")
    ap.add_argument("--jobs", type=int, default=2, help="trainings at a time, cores / jobs threads each (1: in turn)")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    args.work.mkdir(parents=True, exist_ok=True)
    rates = {"paper": RATES, "fast": tuple(int(r) for r in args.fast_rates.split())}
    office = office_runs(args.work, PRESETS, rates, args.floor_presets.split())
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
