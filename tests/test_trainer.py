"""The online trainer: determinism, interrupt and resume, clocks, outputs of a run."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch

from rnbf_cli.config import Config
from rnbf_cli.sdf.clock import EveryFrameClock, SimulatedClock
from rnbf_cli.sdf.run import Interrupted, StopFlag, train_run

from conftest import ROOT

TINY = {
    "model": {"hidden_layers": 2, "hidden_dim": 32, "embed_freqs": 4, "concat_layer": 1},
    "sampling": {"rays_per_frame": 40},
    "keyframes": {"test_rays": 50, "render_samples": 16},
    "train": {"device": "cpu", "checkpoint_every": 5},
}


def tiny(**over) -> Config:
    d = json.loads(json.dumps(TINY))
    for k, v in over.items():
        sec, key = k.split("__")
        d.setdefault(sec, {})[key] = v
    return Config.from_dict(d)


def weights(run) -> list[torch.Tensor]:
    state = torch.load(run / "model.pt", weights_only=False)
    return [v for k, v in state["model"].items()]


def test_simulated_clock_picks_the_newest_frame_at_each_update():
    stamps = np.array([0.0, 0.05, 0.1, 0.16, 0.3, 0.31, 0.55])
    ticks = list(SimulatedClock(stamps, rate=10).ticks())
    assert [t.update for t in ticks] == [0, 1, 2, 3, 4, 5, 6]
    # at t = 0, .1, ..., .6 the newest arrived frames are 0, 2, 3, 4, 5, (still 5), 6
    assert [t.frame for t in ticks] == [0, 2, 3, 4, 5, None, 6]


def test_every_frame_clock_follows_the_iteration_schedule():
    cfg = Config().keyframes
    cfg.iters_first, cfg.iters_keyframe, cfg.iters_other = 3, 2, 1
    clock = EveryFrameClock(np.arange(3) * 0.1, cfg)
    out = []
    for t in clock.ticks():
        if t.frame is not None:
            clock.was_keyframe[t.frame] = t.frame == 1
        out.append(t.frame)
    assert out == [0, None, None, 1, None, 2]


def test_same_seed_gives_identical_weights(fixture_dataset, tmp_path):
    a = train_run(fixture_dataset, tmp_path / "a", tiny(train__max_updates=12))
    b = train_run(fixture_dataset, tmp_path / "b", tiny(train__max_updates=12))
    assert a["updates"] == b["updates"] == 12
    for x, y in zip(weights(tmp_path / "a"), weights(tmp_path / "b")):
        assert torch.equal(x, y)
    la = (tmp_path / "a" / "log.jsonl").read_text().splitlines()
    lb = (tmp_path / "b" / "log.jsonl").read_text().splitlines()
    strip = lambda l: {k: v for k, v in json.loads(l).items() if k != "step_ms"}  # noqa: E731
    assert [strip(l) for l in la] == [strip(l) for l in lb]
    c = train_run(fixture_dataset, tmp_path / "c", tiny(train__max_updates=12, train__seed=1))
    assert any(not torch.equal(x, y) for x, y in zip(weights(tmp_path / "a"), weights(tmp_path / "c")))
    assert c["updates"] == 12


def test_gpu_runs_use_deterministic_algorithms_and_restore_the_process_settings(monkeypatch):
    """A CUDA run turns torch's deterministic algorithms on (the grid's table gradient adds with
    atomics otherwise) and fixes cuBLAS's workspace, keeping a user's own; both are undone after."""
    from rnbf_cli.sdf.online import compute_settings, resolve_device

    assert resolve_device("cpu").type == "cpu"
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.delenv("CUBLAS_WORKSPACE_CONFIG", raising=False)
    assert resolve_device("cuda").type == "cuda" and os.environ["CUBLAS_WORKSPACE_CONFIG"] == ":4096:8"
    monkeypatch.setenv("CUBLAS_WORKSPACE_CONFIG", ":16:8")
    resolve_device("auto")
    assert os.environ["CUBLAS_WORKSPACE_CONFIG"] == ":16:8"
    precision = torch.get_float32_matmul_precision()
    assert not torch.are_deterministic_algorithms_enabled()
    with compute_settings("medium", torch.device("cuda")):
        assert torch.are_deterministic_algorithms_enabled()
        assert torch.is_deterministic_algorithms_warn_only_enabled()
        assert torch.get_float32_matmul_precision() == "medium"
    assert not torch.are_deterministic_algorithms_enabled()
    assert torch.get_float32_matmul_precision() == precision
    with compute_settings("medium", torch.device("cpu")):
        assert not torch.are_deterministic_algorithms_enabled()  # a CPU run keeps its kernels


CLOUD = {
    "sampling__bound_frame_points": 100,
    "sampling__cloud_rays": 30,
    "optim__out_lr_scale": 0.3,
    "train__served_average": 0.8,
}


@pytest.mark.parametrize("clock, extra", [("simulated", {}), ("every-frame", {}), ("simulated", CLOUD)])
def test_interrupted_then_resumed_equals_uninterrupted(fixture_dataset, tmp_path, clock, extra):
    """Also with the frame cloud's replay rays, the output layer's own learning rate and the served
    average: the cloud, both optimiser groups and the average are in the checkpoint."""
    kw = {
        "train__clock": clock,
        "train__max_updates": 25,
        "keyframes__iters_first": 6,
        "keyframes__iters_keyframe": 4,
        "keyframes__iters_other": 2,
    } | extra
    train_run(fixture_dataset, tmp_path / "full", tiny(**kw))
    with pytest.raises(Interrupted, match="--resume"):
        train_run(fixture_dataset, tmp_path / "cut", tiny(**kw), stop=StopFlag(after_update=13))
    meta = json.loads((tmp_path / "cut" / "run.json").read_text())
    assert meta["status"] == "interrupted" and not (tmp_path / "cut" / "model.pt").exists()
    train_run(fixture_dataset, tmp_path / "cut", Config.load(tmp_path / "cut" / "config.yaml"), resume=True)
    for x, y in zip(weights(tmp_path / "full"), weights(tmp_path / "cut")):
        assert torch.equal(x, y)
    full = (tmp_path / "full" / "probe.jsonl").read_text().splitlines()
    cut = (tmp_path / "cut" / "probe.jsonl").read_text().splitlines()
    assert full == cut  # the probe log is replayed, not duplicated


def test_run_folder_outputs(fixture_dataset, tmp_path):
    cfg = tiny(train__max_updates=30, train__snapshot_every_s=1.0, train__probe_offset=[0.0, 0.0, -0.5])
    s = train_run(fixture_dataset, tmp_path / "r", cfg)
    r = tmp_path / "r"
    for name in (
        "run.json",
        "config.yaml",
        "log.jsonl",
        "probe.jsonl",
        "model.pt",
        "checkpoints/latest.pt",
        "snapshots/index.json",
        "floor.json",
    ):
        assert (r / name).exists(), name
    assert Config.load(r / "config.yaml").to_dict()["model"] == cfg.to_dict()["model"]
    log = [json.loads(l) for l in (r / "log.jsonl").read_text().splitlines()]
    assert len(log) == 30 and log[0]["keyframe"] is True
    for key in ("free_space", "near_surface", "gradient", "eikonal", "total", "step_ms", "frame"):
        assert key in log[5]
    probe = [json.loads(l) for l in (r / "probe.jsonl").read_text().splitlines()]
    assert len(probe) == 30
    p = probe[-1]
    assert np.allclose(np.array(p["robot"]) - np.array(p["camera"]), [0, 0, -0.5], atol=1e-6)
    assert len(p["camera_grad"]) == 3
    snaps = json.loads((r / "snapshots" / "index.json").read_text())
    assert [round(x["time"] - 1.0, 3) for x in snaps] == [0.0, 1.0, 2.0]  # 30 updates at 10 Hz from t = 1 s
    meta = json.loads((r / "run.json").read_text())
    assert meta["status"] == "complete" and meta["updates"] == 30 and s["frames_used"] == 30
    floor = json.loads((r / "floor.json").read_text())
    assert abs(floor["normal"][2]) > 0.99 and abs(floor["offset"]) < 0.02  # the fixture floor is z = 0


def _snapshots(run) -> tuple[list[dict], list[list[torch.Tensor]]]:
    index = json.loads((run / "snapshots" / "index.json").read_text())
    models = [list(torch.load(run / "snapshots" / s["file"], weights_only=False)["model"].values()) for s in index]
    return index, models


def test_a_snapshot_waits_for_every_update_at_its_time(fixture_dataset, tmp_path):
    """The first frame's warm-up updates all share its time, so the first snapshot is the field
    after all of them (what the first second's controller has), not after the first one; the same
    after an interruption in the middle of the warm-up."""
    kw = {"train__warmup_iters": 4, "train__max_updates": 20, "train__snapshot_every_s": 1.0}
    train_run(fixture_dataset, tmp_path / "full", tiny(**kw))
    index, models = _snapshots(tmp_path / "full")
    assert [(s["update"], round(s["time"] - 1.0, 6)) for s in index] == [(4, 0.0), (14, 1.0)]
    # the field after the 5 updates at the first frame's time is the final served field of a run cut there
    train_run(fixture_dataset, tmp_path / "warm", tiny(**(kw | {"train__max_updates": 5})))
    served = torch.load(tmp_path / "warm" / "model.pt", weights_only=False)["served"]
    assert all(torch.equal(x, y) for x, y in zip(models[0], served.values()))
    with pytest.raises(Interrupted):
        train_run(fixture_dataset, tmp_path / "cut", tiny(**kw), stop=StopFlag(after_update=2))
    train_run(fixture_dataset, tmp_path / "cut", Config.load(tmp_path / "cut" / "config.yaml"), resume=True)
    cut_index, cut_models = _snapshots(tmp_path / "cut")
    assert cut_index == index
    assert all(torch.equal(x, y) for a, b in zip(models, cut_models) for x, y in zip(a, b))
    # the every-frame clock: the first frame's iterations, then one snapshot a second of frames
    ef = kw | {"train__clock": "every-frame", "keyframes__iters_first": 6, "train__max_updates": 40}
    train_run(fixture_dataset, tmp_path / "ef", tiny(**ef))
    assert _snapshots(tmp_path / "ef")[0][0]["update"] == 5


def test_sigint_writes_a_checkpoint_and_resume_finishes(fixture_dataset, tmp_path):
    """A real Ctrl-C on the CLI: exit 130, a checkpoint, and --resume ends where a full run ends."""
    cfg = tmp_path / "tiny.yaml"
    c = tiny(train__max_updates=40, train__checkpoint_every=1000)
    c.dump(cfg)
    run = tmp_path / "run"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    exe = [sys.executable, "-m", "rnbf_cli.cli.main"]
    proc = subprocess.Popen(
        exe + ["train", str(fixture_dataset), "--out", str(run), "--config", str(cfg)],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    deadline = time.time() + 60
    while time.time() < deadline:
        log = run / "log.jsonl"
        if log.exists() and os.path.getsize(log) > 0 and len(log.read_text().splitlines()) >= 3:
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err.decode()
    assert b"Traceback" not in err and b"--resume" in err
    assert (run / "checkpoints" / "latest.pt").exists()
    r = subprocess.run(exe + ["train", "--resume", str(run), "--json"], cwd=ROOT, env=env, capture_output=True)
    assert r.returncode == 0, r.stderr.decode()
    assert json.loads(r.stdout)["updates"] == 40
    train_run(fixture_dataset, tmp_path / "full", Config.load(cfg))
    for x, y in zip(weights(tmp_path / "full"), weights(run)):
        assert torch.equal(x, y)


def test_the_output_layer_learns_at_its_own_rate(fixture_dataset):
    """`optim.out_lr_scale`: Adam's first step moves each weight by its group's learning rate
    (whatever the gradient's size), so the output layer's weights move by lr * scale and the
    hidden layers' by lr."""
    from rnbf_cli.dataset.store import Dataset
    from rnbf_cli.sdf.online import OnlineSDF

    ds = Dataset(fixture_dataset)
    cfg = tiny(optim__out_lr_scale=0.1)
    online = OnlineSDF(cfg, ds.intrinsics)
    online.add_frame(ds[0])
    before = {n: p.detach().clone() for n, p in online.model.named_parameters()}
    online.step()
    moved = {n: float((p.detach() - before[n]).abs().max()) for n, p in online.model.named_parameters()}
    lr = cfg.optim.lr
    assert moved["out.weight"] == pytest.approx(0.1 * lr, rel=0.05)
    assert moved["layers.0.weight"] == pytest.approx(lr, rel=0.05)


def test_the_served_field_is_the_average_of_the_trained_weights(fixture_dataset, tmp_path):
    """`train.served_average`: after each step the average keeps that share of itself and takes
    the rest from the trained weights; queries, snapshots and model.pt answer with it."""
    from rnbf_cli.dataset.store import Dataset
    from rnbf_cli.fields.neural import load_neural_field
    from rnbf_cli.sdf.online import OnlineSDF, query_model

    ds = Dataset(fixture_dataset)
    online = OnlineSDF(tiny(train__served_average=0.75), ds.intrinsics)
    online.add_frame(ds[0])
    avg = [p.detach().clone() for p in online.model.parameters()]
    for _ in range(4):
        online.step()
        avg = [0.75 * a + 0.25 * p.detach() for a, p in zip(avg, online.model.parameters())]
    for a, b, p in zip(avg, online.average.parameters(), online.model.parameters()):
        assert torch.allclose(a, b, atol=1e-7) and not torch.equal(b, p)
    # buffers are the model's own (the origin is set from the first frame, after the average was made)
    assert float(online.model.origin.abs().sum()) > 0 and torch.equal(online.average.origin, online.model.origin)
    pts = np.random.default_rng(0).normal(size=(50, 3)).astype(np.float32)
    served = query_model(online.average, pts)[0]
    assert np.array_equal(online.query(pts)[0], served)
    assert not np.array_equal(query_model(online.model, pts)[0], served)
    field = load_neural_field(online.state() | {"config": online.cfg.to_dict()}, "final", None)
    np.testing.assert_allclose(field.query(pts)[0], served, atol=1e-6)
    online.save(tmp_path / "sdf.pt", {"config": online.cfg.to_dict()})
    loaded = OnlineSDF.load(tmp_path / "sdf.pt", ds.intrinsics)  # for queries only
    assert np.array_equal(loaded.query(pts)[0], served)


def test_train_force_keeps_the_old_run_until_the_new_one_completes(tmp_path, fixture_dataset):
    """--force onto a run trains the new one aside: the old run stays whole while the new one
    runs, fails or is stopped, and is replaced only once the new one completes."""
    import shutil

    from rnbf_cli.runfolder import staging_path

    from conftest import digest

    old, cfg = tmp_path / "run", tiny(train__max_updates=8, train__seed=1)
    train_run(fixture_dataset, old, tiny(train__max_updates=8))
    before = digest(old)
    with pytest.raises(Interrupted, match="kept until it completes"):
        train_run(fixture_dataset, old, cfg, force=True, stop=StopFlag(after_update=3))
    assert digest(old) == before and (staging_path(old) / "checkpoints" / "latest.pt").exists()
    broken = tmp_path / "broken"
    shutil.copytree(fixture_dataset, broken)
    (broken / "depth" / "000002.png").write_bytes(b"not a png")
    with pytest.raises(Exception, match="000002.png"):
        train_run(broken, old, cfg, force=True)
    assert digest(old) == before
    # the replacement resumes where it stopped and only then takes the run's place
    with pytest.raises(Interrupted):
        train_run(fixture_dataset, old, cfg, force=True, stop=StopFlag(after_update=3))
    train_run(fixture_dataset, old, Config.load(staging_path(old) / "config.yaml"), resume=True)
    assert not staging_path(old).exists()
    train_run(fixture_dataset, tmp_path / "whole", cfg)
    assert all(torch.equal(x, y) for x, y in zip(weights(tmp_path / "whole"), weights(old)))


# Each preset at its own settings, kept short: its warm-up cut to 6 updates.
RESUME_RUNS = {"fast": 60, "paper": 30}  # updates in all; the signal comes after the checkpoint at update 8


@pytest.mark.slow(minutes=2)
@pytest.mark.parametrize("preset, sig", [("fast", "SIGINT"), ("fast", "SIGTERM"), ("fast", "SIGKILL"), ("paper", "SIGKILL")])
def test_resume_after_a_signal_is_bit_exact_for_every_preset(fixture_dataset, tmp_path, preset, sig):
    """Stopped by Ctrl-C, SIGTERM (a checkpoint at the stop) or SIGKILL (the last periodic one),
    `--resume` ends with the weights, served field and logs of the run never stopped. Ctrl-C and
    SIGTERM take one path (cli/common.stop_on_signals), so paper runs the kill that differs."""
    exe = [
        sys.executable,
        "-m",
        "rnbf_cli.cli.main",
        "train",
        str(fixture_dataset),
        "--preset",
        preset,
        "--set",
        "train.warmup_iters=6",
        "--max-updates",
        str(RESUME_RUNS[preset]),
        "--checkpoint-every",
        "4",
    ]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    cut, full = tmp_path / "cut", tmp_path / "full"
    proc = subprocess.Popen(exe + ["--out", str(cut)], cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.time() + 240
    while time.time() < deadline and proc.poll() is None:
        log = cut / "log.jsonl"
        if log.exists() and len(log.read_text().splitlines()) >= 9:  # flushed at the checkpoint of update 8
            break
        time.sleep(0.01)
    proc.send_signal(getattr(signal, sig))
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == (-signal.SIGKILL if sig == "SIGKILL" else 130), err.decode()
    assert json.loads((cut / "run.json").read_text())["status"] != "complete"
    r = subprocess.run(exe[:3] + ["train", "--resume", str(cut)], cwd=ROOT, env=env, capture_output=True)
    assert r.returncode == 0, r.stderr.decode()
    r = subprocess.run(exe + ["--out", str(full)], cwd=ROOT, env=env, capture_output=True)
    assert r.returncode == 0, r.stderr.decode()
    a, b = (torch.load(p / "model.pt", weights_only=False) for p in (full, cut))
    for part in ("model", "served"):
        assert all(torch.equal(a[part][k], b[part][k]) for k in a[part]), part
    for name in ("log.jsonl", "probe.jsonl"):
        strip = [{k: v for k, v in json.loads(l).items() if k != "step_ms"} for l in (full / name).read_text().splitlines()]
        assert strip == [
            {k: v for k, v in json.loads(l).items() if k != "step_ms"} for l in (cut / name).read_text().splitlines()
        ], name
