"""`make bench`: speed figures, each fast path against the plain reference in the same run.

Repository tooling, not part of the installed package: it times rnbf's public API on the
repository's fixtures and ../shared/data, and writes docs/bench/bench.json and its section of
BENCHMARKS.md (results_page.py). Run on an idle machine: medians of several repetitions,
ratios from the same process.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from rnbf_cli.process import configure_process

PROCESS = configure_process()  # the CLI's settings (the OpenMP spin above all), before torch loads

import numpy as np
import torch
from results import machine, record

ROOT = Path(__file__).resolve().parents[1]


def timed(fn, reps: int, warm: int = 1, sync=None) -> list[float]:
    for _ in range(warm):
        fn()
    out = []
    for _ in range(reps):
        if sync:
            sync()
        t = time.perf_counter()
        fn()
        if sync:
            sync()
        out.append(time.perf_counter() - t)
    return out


def _fixture_dataset(tmp: Path) -> Path:
    from rnbf_cli.dataset.sources import open_source
    from rnbf_cli.dataset.store import write_dataset
    from rnbf_cli.readers.base import ReadOptions

    reader = open_source(ROOT / "fixtures" / "tum", None, ReadOptions())
    write_dataset(iter(reader), tmp / "ds", source="fixtures/tum", source_format="tum", drops=reader.drops)
    return tmp / "ds"


def _trainer(ds, cfg_over: dict, fast: bool, device: str):
    from rnbf_cli.config import Config
    from rnbf_cli.dataset.store import Dataset
    from rnbf_cli.sdf.online import OnlineSDF

    d = Dataset(ds)
    cfg = Config.from_dict(cfg_over)
    cfg.train.fast = fast
    cfg.train.device = device
    cfg.floor.method = "none"
    sdf = OnlineSDF(cfg, d.intrinsics)
    for i in (0, 8, 16, 24, 32):  # five frames: 2 newest + 3 keyframes in the window, as iSDF
        f = d[i]
        sdf.add_frame(f)
        if sdf.latest[-1] not in sdf.keyframes.frames:  # all five in the window: a full batch
            sdf.keyframes.add(sdf.latest[-1])
    return sdf


def bench_training(ds, name: str, cfg_over: dict, device: str, reps: int) -> dict:
    """Training update time: fast, reference with flushed denormals, reference at default settings.

    Fast and flushed-reference updates alternate, so that both see the same machine state (these
    machines are shared, and their speed drifts over minutes); the default-settings reference,
    10-20x slower, runs on its own afterwards."""
    sync = torch.cuda.synchronize if device == "cuda" else None
    fast, ref = _trainer(ds, cfg_over, True, device), _trainer(ds, cfg_over, False, device)
    if device == "cpu":
        torch.set_flush_denormal(True)
    for _ in range(2):
        fast.step(), ref.step()
    t_fast, t_ref = [], []
    for _ in range(reps):
        t_fast += timed(fast.step, 1, warm=0, sync=sync)
        t_ref += timed(ref.step, 1, warm=0, sync=sync)
    label = "reference_flushed" if device == "cpu" else "reference_default"
    rows = {
        "fast": {"median_s": statistics.median(t_fast), "max_s": max(t_fast), "runs_s": [round(t, 4) for t in t_fast]},
        label: {"median_s": statistics.median(t_ref), "runs_s": [round(t, 4) for t in t_ref]},
    }
    if device == "cpu":
        slow = _trainer(ds, cfg_over, False, device)
        torch.set_flush_denormal(False)  # the trainer flushes on creation; the default setting is off
        ts = timed(slow.step, max(3, reps // 2), warm=1)
        rows["reference_default"] = {"median_s": statistics.median(ts), "runs_s": [round(t, 4) for t in ts]}
        torch.set_flush_denormal(True)
    pts = fast.cfg.sampling.rays_per_frame * 5 * (fast.cfg.sampling.n_strat + fast.cfg.sampling.n_surf)
    f = rows["fast"]["median_s"]
    out = {
        "name": name,
        "points_per_update": pts,
        **rows,
        "fast_updates_per_s": 1 / f,
        "fast_points_per_s": pts / f,
        "ratio_vs_reference_default": rows["reference_default"]["median_s"] / f,
    }
    if "reference_flushed" in rows:
        out["ratio_vs_reference_flushed"] = rows["reference_flushed"]["median_s"] / f
    return out


def bench_step_shares(ds, cfg_over: dict, device: str) -> dict:
    """Where a fast update's time goes: window + sampling, bounds, model + loss + backward, optimiser
    (OnlineSDF.step's own stage timings)."""
    sdf = _trainer(ds, cfg_over, True, device)
    timings: dict[str, list[float]] = {}
    for _ in range(6):
        sdf.step(timings=timings)
    med = {k: statistics.median(v[1:]) for k, v in timings.items()}
    tot = sum(med.values())
    return {k: {"median_s": v, "share": v / tot} for k, v in med.items()}


_BUSY = "import time\nend = time.time() + 600\nwhile time.time() < end:\n    pass\n"


def bench_busy_neighbour(ds, cfg_over: dict, reps: int) -> dict:
    """A paper-size update beside one competing busy process (a pure-Python spin loop, bounded
    in time) against the same update idle, in the same process: the must is mean <= 3x idle."""
    sdf = _trainer(ds, cfg_over, True, "cpu")
    for _ in range(2):
        sdf.step()
    idle = timed(sdf.step, reps, warm=0)
    hog = subprocess.Popen([sys.executable, "-c", _BUSY])
    try:
        time.sleep(0.5)
        busy = timed(sdf.step, reps, warm=1)
    finally:
        hog.kill()
        hog.wait()
    return {
        "name": "training update beside one busy process (paper size, 2 cores)",
        "idle_mean_s": statistics.mean(idle),
        "busy_mean_s": statistics.mean(busy),
        "idle_median_s": statistics.median(idle),
        "busy_median_s": statistics.median(busy),
        "ratio_mean": statistics.mean(busy) / statistics.mean(idle),
        "gomp_spincount": os.environ.get("GOMP_SPINCOUNT"),
    }


def bench_query(cfg_over: dict, name: str) -> list[dict]:
    from rnbf_cli.config import Config
    from rnbf_cli.sdf.model import SDFModel, denormals_flushed
    from rnbf_cli.sdf.query import SmallBatchQuery

    model = SDFModel(Config.from_dict(cfg_over).model, seed=0)
    q = SmallBatchQuery(model)
    out = []
    with denormals_flushed():  # as a loaded field's queries run (fields/neural.py)
        out += [_query_row(model, q, n, name) for n in (1, 1000)]
    return out


def _query_row(model, q, n: int, name: str) -> dict:
    from rnbf_cli.sdf.online import query_model

    p = np.random.default_rng(0).normal(size=(n, 3)).astype(np.float32)
    x = torch.from_numpy(p)
    ref = timed(lambda x=x: model.sdf_and_grad_reference(x, create_graph=False), 60, warm=5)
    small = timed(lambda p=p: q(p), 300, warm=10)
    fused = timed(lambda p=p: query_model(model, p), 60, warm=5)
    best = min(statistics.median(small), statistics.median(fused))
    return {
        "name": f"query {n} point{'s' if n > 1 else ''} + gradient ({name})",
        "reference_ms": statistics.median(ref) * 1e3,
        "numpy_small_batch_ms": statistics.median(small) * 1e3,
        "torch_fused_ms": statistics.median(fused) * 1e3,
        "fast_ms": best * 1e3,
        "ratio": statistics.median(ref) / best,
    }


def bench_cbf(cfg_over: dict) -> list[dict]:
    """The CBF-QP: closed form against Clarabel on the same random problems; then one whole
    filter step (SDF + gradient at the robot's point, constraint, QP) at the paper's size."""
    from rnbf_cli.config import Config
    from rnbf_cli.control import qp
    from rnbf_cli.control.cbf import CBFConfig, SafetyFilter
    from rnbf_cli.control.plane import PlanarFrame
    from rnbf_cli.fields.neural import NeuralField
    from rnbf_cli.sdf.model import SDFModel

    cfg = CBFConfig()
    rng = np.random.default_rng(0)
    probs = [(rng.normal(size=2), rng.normal(size=2), float(rng.normal())) for _ in range(200)]
    it = iter(range(10**9))
    pick = lambda: probs[next(it) % len(probs)]  # noqa: E731
    ref = timed(lambda: qp.solve_reference(*pick(), cfg.lo, cfg.hi), 200, warm=5)
    fast = timed(lambda: qp.solve(*pick(), cfg.lo, cfg.hi), 2000, warm=20)
    torch.manual_seed(0)
    field = NeuralField(SDFModel(Config.from_dict(cfg_over).model))
    filt = SafetyFilter(field, PlanarFrame.from_up([0, 0, 1], [0, 0, 0]), cfg)
    state, u_nom = np.array([0.2, -0.1, 0.3]), np.array([0.5, 0.2])
    whole = timed(lambda: filt(state, u_nom), 300, warm=10)
    return [
        {
            "name": "CBF-QP solve (2 inputs, barrier + box constraints)",
            "reference": "Clarabel (interior point)",
            "reference_ms": statistics.median(ref) * 1e3,
            "fast_ms": statistics.median(fast) * 1e3,
            "ratio": statistics.median(ref) / statistics.median(fast),
        },
        {
            "name": "safety filter step: SDF + gradient at the robot (paper size) + closed-form QP",
            "fast_ms": statistics.median(whole) * 1e3,
            "rate_hz": 1 / statistics.median(whole),
        },
    ]


def bench_barriers(sizes: dict[str, dict], reps: int = 400, passes: int = 5) -> list[dict]:
    """Every --barrier's controller tick (barrier and closed-form QP) as `rnbf simulate` runs it:
    hospital-1-column's robot 2 m into its corridor, on a field of each size (untrained: the
    cost does not depend on the weights). The seen barrier's memory is fed the 21 D435 frames
    of its first 2 m, `passes` times over (the host's speed drifts within minutes); its tick adds
    one frame's integration per camera frame, spread over the controller ticks between frames,
    and its bytes are the memory's."""
    from rnbf_cli.config import Config
    from rnbf_cli.control.barrier import BARRIERS
    from rnbf_cli.control.cbf import SafetyFilter
    from rnbf_cli.fields.neural import NeuralField
    from rnbf_cli.render.noise import load_noise
    from rnbf_cli.sdf.model import SDFModel
    from rnbf_cli.sim.scenario import load_scenario
    from rnbf_cli.sim.scenes import load_scene
    from rnbf_cli.sim.trial import TrialOptions, cbf_config, start_memory, trial_barrier
    from rnbf_cli.sim.world import World

    sc = load_scenario(ROOT / "scenarios" / "hospital-1-column.yaml")
    world = World(load_scene(sc.scene, sc.up, sc.floor_height), sc)
    noise, rng = load_noise("d435"), np.random.default_rng(0)
    x0, y0, th0 = sc.start
    poses = [world.camera_pose(np.array([x0 + 0.1 * k, y0, np.radians(th0)])) for k in range(21)]
    per_frame = []
    for _ in range(passes):  # each from a fresh memory, as a trial starts; the median of every pass's frames
        mem = start_memory(sc, world, noise, 0.1)
        for k, pose in enumerate(poses):
            depth = noise.apply(world.renderer.render(pose, sc.camera.intrinsics).depth, rng)  # as a trial renders
            t = time.perf_counter()
            mem.integrate(depth, pose, sc.camera.intrinsics.K)
            if k > 0:  # the first frame places the grid
                per_frame.append(time.perf_counter() - t)
    integrate_s = statistics.median(per_frame)
    ticks_per_frame = TrialOptions().rate / sc.camera.rate  # simulate's controller ticks per frame
    mem_mb = mem.nbytes / 1e6
    rows = []
    state, u_nom = np.array([x0 + 2.0, y0 + 0.05, 0.1]), np.array([0.5, 0.2])
    for size, over in sizes.items():
        torch.manual_seed(0)
        field = NeuralField(SDFModel(Config.from_dict(over).model))
        for name in (b for b in BARRIERS if b != "auto"):  # auto is body or seen
            opts = TrialOptions(barrier=name)
            filt = SafetyFilter(field, world.frame, cbf_config(opts, sc), trial_barrier(opts, sc, world, mem))
            tick = statistics.median(timed(lambda f=filt: f(state, u_nom), reps, warm=10))
            row = {"name": f"controller tick, --barrier {name} ({size} field)", "barrier": name, "field": size}
            row["tick_ms"] = tick * 1e3
            if name == "seen":
                row |= {
                    "integrate_ms": integrate_s * 1e3,
                    "tick_with_memory_ms": (tick + integrate_s / ticks_per_frame) * 1e3,
                    "memory_mb": mem_mb,
                    "frame_px": f"{sc.camera.width}x{sc.camera.height_px}",
                }
            rows.append(row)
    return rows


def bench_ingest(tmp: Path) -> list[dict]:
    from rnbf_cli.dataset.sources import open_source
    from rnbf_cli.dataset.store import write_dataset
    from rnbf_cli.readers.base import ReadOptions

    out = []
    for label, src in (
        ("ROS2 mcap bag (fixture, 160x120)", ROOT / "fixtures" / "scene_mcap"),
        ("7-Scenes folder (640x480, 200 frames)", ROOT.parent / "shared" / "data" / "7scenes-redkitchen"),
    ):
        if not src.exists():
            continue
        ts = []
        for k in range(3):
            reader = open_source(src, None, ReadOptions())
            t = time.perf_counter()
            m = write_dataset(iter(reader), tmp / f"ing{len(out)}_{k}", source=str(src), source_format="x", drops=reader.drops)
            ts.append(time.perf_counter() - t)
        out.append(
            {"name": f"ingest {label}", "frames": m["frame_count"], "frames_per_s": m["frame_count"] / statistics.median(ts)}
        )
    return out


def bench_end_to_end(tmp: Path) -> dict | None:
    src = ROOT.parent / "shared" / "data" / "7scenes-redkitchen"
    if not src.exists():
        return None
    exe = [sys.executable, "-m", "rnbf_cli.cli.main"]
    subprocess.run(exe + ["ingest", str(src), str(tmp / "k7")], check=True, capture_output=True)
    t = time.perf_counter()
    r = subprocess.run(exe + ["train", str(tmp / "k7"), "--out", str(tmp / "k7run"), "--json"], check=True, capture_output=True)
    wall = time.perf_counter() - t
    s = json.loads(r.stdout)
    return {
        "name": "rnbf train 7scenes-redkitchen (default config, simulated 10 Hz)",
        "wall_s": wall,
        "sequence_s": s["sequence_s"],
        "real_time_factor": wall / s["sequence_s"],
        "updates": s["updates"],
        "train_updates_per_s": s["updates_per_s"],
    }


def preset(name: str) -> dict:
    """A preset (rnbf_cli/presets.py) as the nested dict Config.from_dict takes."""
    from rnbf_cli.presets import preset_values

    out: dict = {}
    for dotted, value in preset_values(name).items():
        sec, key = dotted.split(".")
        out.setdefault(sec, {})[key] = value
    return out


PAPER = preset("paper")  # the paper's network as `rnbf train` runs it by default
FAST = preset("fast")  # the feature grid (`--preset fast`)
CPU_PRESET = {"model": {"hidden_layers": 3, "hidden_dim": 64, "concat_layer": 1}, "sampling": {"rays_per_frame": 100}}
QUERY_SIZES = ((PAPER, "paper size"), (FAST, "fast preset"), (CPU_PRESET, "CPU preset"))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default=str(ROOT / "docs" / "bench" / "bench.json"))
    ap.add_argument("--reps", type=int, default=11)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--no-e2e", action="store_true", help="skip the 7-Scenes end-to-end run (minutes)")
    ap.add_argument("--no-markdown", action="store_true", help="leave BENCHMARKS.md as it is")
    args = ap.parse_args(argv)
    cmd = "make bench" if not argv else "python benchmarks/bench.py " + " ".join(argv)
    res = {
        "machine": machine(),
        "command": cmd,
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "device": args.device,
    }
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        ds = _fixture_dataset(tmp)
        print("training update, paper size ...", flush=True)
        res["train_paper"] = bench_training(
            ds, "training update, paper preset (4x256, 297-d PE, bf16 products), 1000 rays x 27", PAPER, args.device, args.reps
        )
        res["train_paper_shares"] = bench_step_shares(ds, PAPER, args.device)
        if args.device == "cpu":
            print("training update beside a busy process ...", flush=True)
            res["busy_neighbour"] = bench_busy_neighbour(ds, PAPER, args.reps)
        print("training update, fast preset ...", flush=True)
        res["train_fast_preset"] = bench_training(
            ds, "training update, fast preset (8-level hashed grid, 2x64), 1000 rays x 27", FAST, args.device, args.reps
        )
        res["train_fast_shares"] = bench_step_shares(ds, FAST, args.device)
        print("training update, CPU preset ...", flush=True)
        res["train_cpu_preset"] = bench_training(
            ds, "training update, CPU preset (3x64), 500 rays x 27", CPU_PRESET, args.device, args.reps
        )
        if args.device == "cpu":
            print("queries ...", flush=True)
            res["query"] = [row for over, name in QUERY_SIZES for row in bench_query(over, name)]
            print("CBF-QP ...", flush=True)
            res["cbf"] = bench_cbf(PAPER)
            print("barriers ...", flush=True)
            res["barriers"] = bench_barriers({"paper": PAPER, "fast preset": FAST})
            print("ingest ...", flush=True)
            res["ingest"] = bench_ingest(tmp)
            if not args.no_e2e:
                print("end to end on 7-Scenes (minutes) ...", flush=True)
                res["end_to_end"] = bench_end_to_end(tmp)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2) + "\n")
    if not args.no_markdown:
        record("bench", cmd)


if __name__ == "__main__":
    main(sys.argv[1:] or None)
