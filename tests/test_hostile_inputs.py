"""Hostile but realistic use: --force onto inputs, runs that die, gaps in /tf, names that sort
wrongly, invalid geometry, tampered files, and flags out of range. Each ends in its exit code and
one line, never a traceback, and loses nothing."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from rnbf_cli.errors import EXIT_EXISTS, EXIT_INPUT, EXIT_USAGE

from bagtools import write_bag
from conftest import FIXTURES, ROOT, TINY, digest, error_line


@pytest.fixture
def small_run(cli, fixture_dataset, tmp_path) -> Path:
    run = tmp_path / "run"
    cli("train", fixture_dataset, "--out", run, "--max-updates", 6, "--snapshot-every", 0.1, *TINY)
    return run


# -- --force never destroys an input, nor a folder rnbf did not write ---------------------------


def test_ingest_onto_its_own_source_is_refused(cli, tmp_path, fixture_dataset):
    src = tmp_path / "tum"
    shutil.copytree(FIXTURES / "tum", src)
    before = digest(src)
    for force in ([], ["--force"]):
        line = error_line(cli("ingest", src, src, *force, expect=EXIT_USAGE))
        assert "input" in line and str(src) in line
    assert digest(src) == before
    ds = tmp_path / "ds"
    shutil.copytree(fixture_dataset, ds)
    before = digest(ds)
    error_line(cli("ingest", ds, ds, "--force", expect=EXIT_USAGE))
    error_line(cli("ingest", ds, ds.parent, "--force", expect=EXIT_USAGE))  # the output would contain it
    assert digest(ds) == before


def test_train_onto_its_dataset_is_refused(cli, tmp_path, fixture_dataset):
    ds = tmp_path / "ds"
    shutil.copytree(fixture_dataset, ds)
    before = digest(ds)
    line = error_line(cli("train", ds, "--out", ds, "--force", *TINY, expect=EXIT_USAGE))
    assert "input" in line
    assert digest(ds) == before


def test_cbf_check_onto_its_run_is_refused(cli, small_run):
    before = digest(small_run)
    line = error_line(
        cli(
            "cbf-check",
            small_run,
            "--out",
            small_run,
            "--force",
            "--field",
            "final",
            "--gt",
            FIXTURES / "scene_mesh.ply",
            expect=EXIT_USAGE,
        )
    )
    assert "input" in line
    assert digest(small_run) == before


def test_training_a_folder_that_is_not_a_dataset_is_one_line_and_no_progress_bar(cli, tmp_path):
    (tmp_path / "photos").mkdir()
    r = cli("train", tmp_path / "photos", "--out", tmp_path / "r", *TINY, expect=EXIT_INPUT)
    assert "not an rnbf dataset" in error_line(r) and "photos" in error_line(r)
    assert "0/?" not in r.output and not (tmp_path / "r").exists()


def test_force_replaces_only_a_folder_of_the_same_kind(cli, tmp_path, fixture_dataset, small_run):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "thesis.tex").write_text("years of work")
    line = error_line(cli("train", fixture_dataset, "--out", mine, "--force", *TINY, expect=EXIT_EXISTS))
    assert "not an rnbf run folder" in line and (mine / "thesis.tex").read_text() == "years of work"
    line = error_line(cli("ingest", FIXTURES / "tum", mine, "--force", expect=EXIT_EXISTS))
    assert "not an rnbf dataset" in line and (mine / "thesis.tex").exists()
    before = digest(small_run)  # a run is not a dataset: ingest --force leaves it alone
    error_line(cli("ingest", FIXTURES / "tum", small_run, "--force", expect=EXIT_EXISTS))
    assert digest(small_run) == before
    error_line(cli("cbf-check", small_run, "--out", mine, "--force", "--field", "final", expect=EXIT_EXISTS))
    assert (mine / "thesis.tex").exists()


# -- work is never lost mid-run -------------------------------------------------------------------


def test_sigkill_right_after_the_first_update_leaves_a_checkpoint_to_resume(tmp_path, fixture_dataset):
    run = tmp_path / "run"
    exe = [sys.executable, "-m", "rnbf_cli.cli.main"]
    proc = subprocess.Popen(
        exe + ["train", str(fixture_dataset), "--out", str(run), *TINY],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.time() + 120
    while time.time() < deadline and not (run / "checkpoints" / "latest.pt").exists():
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=60)
    assert (run / "checkpoints" / "latest.pt").exists()
    assert json.loads((run / "run.json").read_text())["status"] == "running"  # killed mid-run
    r = subprocess.run(exe + ["train", "--resume", str(run), "--json"], cwd=ROOT, capture_output=True, timeout=300)
    assert r.returncode == 0, r.stderr.decode()
    from rnbf_cli.presets import preset_values

    warmup = preset_values(None).get("train.warmup_iters", 0)  # the default preset's first-frame updates
    assert json.loads(r.stdout)["updates"] == warmup + 40  # and the 4 s fixture at 10 Hz, all of it


def test_an_input_error_mid_run_marks_the_run_failed_and_keeps_a_checkpoint(cli, tmp_path, fixture_dataset):
    ds = tmp_path / "ds"
    shutil.copytree(fixture_dataset, ds)
    (ds / "depth" / "000020.png").write_bytes(b"not a png")
    run = tmp_path / "run"
    line = error_line(
        cli(
            "train",
            ds,
            "--out",
            run,
            "--clock",
            "every-frame",
            *TINY,
            "--set",
            "keyframes.iters_first=2",
            "--set",
            "keyframes.iters_keyframe=2",
            "--set",
            "keyframes.iters_other=1",
            expect=EXIT_INPUT,
        )
    )
    assert "000020.png" in line
    meta = json.loads((run / "run.json").read_text())
    assert meta["status"] == "failed" and "000020.png" in meta["reason"] and meta["updates"] > 0
    assert (run / "checkpoints" / "latest.pt").exists()
    line = error_line(cli("export-mesh", run, expect=EXIT_INPUT))
    assert "failed" in line and "--resume" in line


def test_a_diverging_run_stops_with_a_clear_line_and_valid_json(cli, tmp_path, fixture_dataset):
    run = tmp_path / "run"
    line = error_line(
        cli("train", fixture_dataset, "--out", run, *TINY, "--set", "optim.lr=1.0e+30", "--max-updates", 30, expect=EXIT_INPUT)
    )
    assert "diverged" in line
    meta = json.loads((run / "run.json").read_text())  # strict JSON: no bare NaN
    assert meta["status"] == "failed"
    for row in (run / "log.jsonl").read_text().splitlines():
        assert np.isfinite(json.loads(row)["total"])


# -- no wrong result without a word ---------------------------------------------------------------


def test_a_gap_in_tf_drops_the_frames_inside_it(cli, tmp_path, rendered_frames):
    bag = write_bag(tmp_path / "gap", rendered_frames, pose=None, tf=True, tf_skip=(1.9, 3.1))
    m = json.loads(cli("ingest", bag, tmp_path / "ds", "--json").stdout)
    inside = [f for f in rendered_frames if 1.9 < f.stamp < 3.1]
    assert m["dropped"] == {"pose gap over max-pose-gap": len(inside)}
    assert m["frame_count"] == len(rendered_frames) - len(inside)
    from rnbf_cli.dataset.store import Dataset

    ds = Dataset(tmp_path / "ds")
    kept = [f for f in rendered_frames if not 1.9 < f.stamp < 3.1]
    np.testing.assert_allclose(ds.poses, np.array([f.pose for f in kept]), atol=1e-6)
    m = json.loads(cli("ingest", bag, tmp_path / "ds2", "--max-pose-gap", 2.0, "--json").stdout)
    assert m["frame_count"] == len(rendered_frames)  # a user may allow the gap, knowingly


def generic_folder(root: Path, frames, names: list[str]) -> Path:
    (root / "depth").mkdir(parents=True)
    for name, f in zip(names, frames):
        np.save(root / "depth" / f"{name}.npy", f.depth)
    np.savetxt(root / "poses.txt", np.array([f.pose.reshape(-1) for f in frames]))
    return root


def test_generic_folder_sorts_numerically_and_refuses_mixed_names(cli, tmp_path, rendered_frames):
    from rnbf_cli.dataset.store import Dataset
    from rnbf_cli.fixtures.scene import SceneSpec

    intr = SceneSpec().intrinsics
    flags = ["--intrinsics", f"{intr.fx} {intr.fy} {intr.cx} {intr.cy}"]
    frames = [rendered_frames[i] for i in (0, 8, 16, 24, 32)]
    root = generic_folder(tmp_path / "g", frames, ["0", "5", "10", "15", "100"])  # poses.txt in that order
    cli("ingest", root, tmp_path / "ds", *flags)
    ds = Dataset(tmp_path / "ds")
    for k, f in enumerate(frames):
        np.testing.assert_allclose(ds.poses[k], f.pose, atol=1e-9)
        assert np.abs(ds[k].depth - f.depth).max() < 1e-3  # each depth with its own pose
    bad = generic_folder(tmp_path / "m", frames[:3], ["frame_1", "2", "img_3"])
    assert "mixed file names" in error_line(cli("ingest", bad, tmp_path / "o1", *flags, expect=EXIT_INPUT))
    dup = generic_folder(tmp_path / "d", frames[:3], ["1", "01", "2"])
    assert "appears twice" in error_line(cli("ingest", dup, tmp_path / "o2", *flags, expect=EXIT_INPUT))
    (root / "timestamps.txt").write_text("0.0\nzero point one\n")
    assert "timestamps.txt" in error_line(cli("ingest", root, tmp_path / "o3", *flags, expect=EXIT_INPUT))


def test_invalid_geometry_is_dropped_or_refused(cli, tmp_path, rendered_frames):
    from rnbf_cli.fixtures.scene import SceneSpec

    intr = SceneSpec().intrinsics
    flags = ["--intrinsics", f"{intr.fx} {intr.fy} {intr.cx} {intr.cy}"]
    root = generic_folder(tmp_path / "g", rendered_frames[:5], ["0", "1", "2", "3", "4"])
    poses = np.loadtxt(root / "poses.txt")
    poses[1, 3] = np.nan  # a NaN translation
    poses[2, :3] *= 1.5  # not a rotation
    poses[3, 12:] = [0, 0, 1, 1]  # bottom row not 0 0 0 1
    np.savetxt(root / "poses.txt", poses)
    m = json.loads(cli("ingest", root, tmp_path / "ds", *flags, "--json").stdout)
    assert m["frame_count"] == 2 and m["dropped"] == {"non-finite pose": 1, "invalid pose": 2}
    line = error_line(cli("ingest", root, tmp_path / "o", "--intrinsics", "-100 100 80 60", expect=EXIT_USAGE))
    assert "--intrinsics" in line and "fx" in line
    bag = write_bag(
        tmp_path / "q", rendered_frames[:4], pose=None, tf=True, tf_quaternion=lambda k: (0.0, 0.0, 0.0, 0.0) if k == 2 else None
    )
    for cmd in (("ingest", bag, tmp_path / "o2"), ("info", bag)):
        assert "quaternion" in error_line(cli(*cmd, expect=EXIT_INPUT))
    tum = tmp_path / "tum"
    shutil.copytree(FIXTURES / "tum", tum)
    rows = (tum / "groundtruth.txt").read_text().splitlines()
    rows[3] = " ".join(rows[3].split()[:4] + ["0", "0", "0", "0"])
    (tum / "groundtruth.txt").write_text("\n".join(rows) + "\n")
    assert "groundtruth.txt" in error_line(cli("ingest", tum, tmp_path / "o3", expect=EXIT_INPUT))


def test_world_frame_with_a_pose_topic_is_refused(cli, tmp_path, rendered_frames):
    bag = write_bag(tmp_path / "b", rendered_frames[:3])
    line = error_line(cli("ingest", bag, tmp_path / "o", "--world-frame", "map", expect=EXIT_USAGE))
    assert "--world-frame" in line and "/cam/pose" in line


def test_an_8uc1_depth_topic_is_an_unsupported_encoding(cli, tmp_path, rendered_frames):
    bag = write_bag(tmp_path / "b", rendered_frames[:3], depth=False, color_encoding="mono8")
    line = error_line(cli("ingest", bag, tmp_path / "o", "--depth-topic", "/cam/color", expect=EXIT_INPUT))
    assert "unsupported depth encoding 'mono8'" in line


# -- tampered files --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "tamper",
    ["no_intrinsics", "no_depth_scale", "version_word", "fx_text", "list", "garbage_poses", "unclosed_pose_header", "bad_fx"],
)
def test_tampered_dataset(cli, tmp_path, fixture_dataset, tamper):
    ds = tmp_path / "ds"
    shutil.copytree(fixture_dataset, ds)
    m = json.loads((ds / "manifest.json").read_text())
    if tamper == "no_intrinsics":
        del m["intrinsics"]
    elif tamper == "no_depth_scale":
        del m["depth_scale"]
    elif tamper == "version_word":
        m["format_version"] = "one"
    elif tamper == "fx_text":
        m["intrinsics"]["fx"] = "abc"
    elif tamper == "bad_fx":
        m["intrinsics"]["fx"] = -5
    elif tamper == "list":
        m = [m]
    elif tamper == "garbage_poses":
        (ds / "poses.npy").write_bytes(b"\x93NUMPY garbage" * 10)
    elif tamper == "unclosed_pose_header":  # numpy's header parser raises tokenize's TokenError (found by the fuzz test)
        raw = (ds / "poses.npy").read_bytes()
        (ds / "poses.npy").write_bytes(raw.replace(b")", b" ", 1))
    (ds / "manifest.json").write_text(json.dumps(m))
    for cmd in (("info", ds), ("train", ds, "--out", tmp_path / "r", *TINY)):
        line = error_line(cli(*cmd, expect=EXIT_INPUT))
        assert str(ds) in line


def test_a_broken_colour_image_stops_only_the_colour_floor(cli, tmp_path, fixture_dataset):
    """Training reads a frame's colour only where something uses it: the colour floor (or a live
    recording). With the first frame's colour image garbage, the geometric floor trains, the colour floor
    stops with one line naming the file."""
    ds = tmp_path / "ds"
    shutil.copytree(fixture_dataset, ds)
    bad = ds / (json.loads((ds / "manifest.json").read_text())["color"] % 0)
    bad.write_bytes(b"not an image")
    cli(
        "train",
        ds,
        "--out",
        tmp_path / "geo",
        "--floor",
        "geometric",
        "--max-updates",
        6,
        "--clock",
        "every-frame",
        *TINY,
        expect=0,
    )
    line = error_line(
        cli(
            "train",
            ds,
            "--out",
            tmp_path / "col",
            "--floor",
            "color",
            "--max-updates",
            6,
            "--clock",
            "every-frame",
            *TINY,
            expect=EXIT_INPUT,
        )
    )
    assert str(bad) in line and "colour frame 0" in line


@pytest.mark.parametrize(
    "tamper", ["truncated_model", "empty_model", "garbage_snapshot", "broken_run_json", "broken_floor", "run_json_list"]
)
def test_tampered_run(cli, tmp_path, small_run, tamper):
    run = small_run
    model = run / "model.pt"
    if tamper == "truncated_model":
        model.write_bytes(model.read_bytes()[:500])
    elif tamper == "empty_model":
        model.write_bytes(b"")
    elif tamper == "garbage_snapshot":
        for p in (run / "snapshots").glob("*.pt"):
            p.write_bytes(os.urandom(2000))
    elif tamper == "broken_run_json":
        (run / "run.json").write_text('{"status": "comp')
    elif tamper == "broken_floor":
        (run / "floor.json").write_text("[1, 2")
    elif tamper == "run_json_list":
        (run / "run.json").write_text("[1, 2]")
    commands = [
        ("export-mesh", run, "--out", tmp_path / "m.ply", "--resolution", 0.1),
        ("export-slice", run, "--at", 0.5, "--out", tmp_path / "s", "--resolution", 0.1),
        ("eval", run, "--gt", FIXTURES / "scene_mesh.ply", "--out", tmp_path / "e", "--no-mesh"),
        ("cbf-check", run, "--gt", FIXTURES / "scene_mesh.ply", "--out", tmp_path / "c"),
    ]
    if tamper == "garbage_snapshot":
        commands = [
            ("export-mesh", run, "--snapshot", 0, "--out", tmp_path / "m.ply"),
            ("export-slice", run, "--at", 0.5, "--time", 0.5, "--out", tmp_path / "s"),
            ("cbf-check", run, "--out", tmp_path / "c"),
        ]
    if tamper == "broken_floor":
        commands = [
            ("export-slice", run, "--above-floor", 0.3, "--out", tmp_path / "s"),
            ("cbf-check", run, "--out", tmp_path / "c"),
        ]
    for cmd in commands:
        error_line(cli(*cmd, expect=EXIT_INPUT))


# -- flags out of range, and the file system saying no ----------------------------------------------


def test_flags_out_of_range(cli, tmp_path, fixture_dataset, small_run):
    cases = [
        ("ingest", FIXTURES / "tum", tmp_path / "o", "--fps", 0),
        ("ingest", FIXTURES / "tum", tmp_path / "o", "--depth-scale", 0),
        ("ingest", FIXTURES / "tum", tmp_path / "o", "--extrinsic", "0 0 0 0 0 0 0"),
        ("eval", small_run, "--every", 0, "--out", tmp_path / "e"),
        ("eval", small_run, "--per-frame", 0, "--out", tmp_path / "e"),
        ("cbf-check", small_run, "--margin", "nan", "--out", tmp_path / "c"),
        ("export-mesh", small_run, "--grid", 0, "--out", tmp_path / "m.ply"),
        ("export-mesh", small_run, "--crop-observed", -1, "--out", tmp_path / "m.ply"),
        ("export-mesh", small_run, "--format", "ply", "--out", tmp_path / "x.obj"),
        (
            "render",
            FIXTURES / "scene_mesh.ply",
            tmp_path / "r",
            "--poses",
            FIXTURES / "tum" / "groundtruth.txt",
            "--first",
            0,
            "--intrinsics",
            "100 100 80 60 160 120",
        ),
        (
            "render",
            FIXTURES / "scene_mesh.ply",
            tmp_path / "r",
            "--poses",
            FIXTURES / "tum" / "groundtruth.txt",
            "--intrinsics",
            "100 100 50000 50000 100000 100000",
        ),
    ]
    for case in cases:
        error_line(cli(*case, expect=EXIT_USAGE))
    assert not (tmp_path / "x.obj").exists() and not (tmp_path / "r").exists()
    line = error_line(
        cli(
            "export-slice",
            small_run,
            "--at",
            0.5,
            "--every",
            0.5,
            "--animation",
            "b.avi",
            "--out",
            tmp_path / "s",
            expect=EXIT_USAGE,
        )
    )
    assert ".gif or .mp4" in line and not (tmp_path / "s").exists()  # refused before any slice is written


def test_render_with_zero_quaternion_poses(cli, tmp_path):
    rows = (FIXTURES / "tum" / "groundtruth.txt").read_text().splitlines()
    rows[2] = " ".join(rows[2].split()[:4] + ["0", "0", "0", "0"])
    (tmp_path / "gt.txt").write_text("\n".join(rows) + "\n")
    line = error_line(
        cli(
            "render",
            FIXTURES / "scene_mesh.ply",
            tmp_path / "r",
            "--poses",
            tmp_path / "gt.txt",
            "--intrinsics",
            "100 100 80 60 160 120",
            expect=EXIT_INPUT,
        )
    )
    assert "gt.txt" in line


def test_an_unwritable_output_is_one_line_for_every_writing_command(cli, tmp_path, fixture_dataset, small_run):
    """The output's parent is a file (what a read-only folder does to a root user's writes too)."""
    blocker = tmp_path / "file"
    blocker.write_text("x")
    out = blocker / "out"
    cases = [
        ("ingest", FIXTURES / "tum", out),
        ("train", fixture_dataset, "--out", out, *TINY),
        (
            "render",
            FIXTURES / "scene_mesh.ply",
            out,
            "--poses",
            FIXTURES / "tum" / "groundtruth.txt",
            "--intrinsics",
            "100 100 80 60 160 120",
            "--first",
            2,
        ),
        ("export-mesh", small_run, "--out", out / "m.ply", "--resolution", 0.1),
        ("export-slice", small_run, "--at", 0.5, "--out", out, "--resolution", 0.1),
        ("eval", small_run, "--gt", FIXTURES / "scene_mesh.ply", "--out", out, "--no-mesh"),
        ("cbf-check", small_run, "--gt", FIXTURES / "scene_mesh.ply", "--out", out),
    ]
    for case in cases:
        line = error_line(cli(*case, expect=EXIT_INPUT))
        assert str(blocker) in line, line


def test_non_utf8_output_path_works(tmp_path):
    out = os.fsdecode(bytes(tmp_path) + b"/out\xff")
    r = subprocess.run(
        [sys.executable, "-m", "rnbf_cli.cli.main", "ingest", str(FIXTURES / "tum"), out],
        cwd=ROOT,
        capture_output=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr.decode(errors="replace")
    assert len(os.listdir(os.fsencode(out) + b"/depth")) == 40


def test_sigterm_exits_130_and_leaves_nothing_half_written(tmp_path):
    out = tmp_path / "ds"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "rnbf_cli.cli.main",
            "ingest",
            str(ROOT.parent / "shared" / "data" / "7scenes-redkitchen"),
            str(out),
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    deadline = time.time() + 60
    while time.time() < deadline and not list(tmp_path.glob(".ds.*")):
        time.sleep(0.02)
    time.sleep(0.3)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err.decode()
    assert b"Traceback" not in err and not out.exists() and not list(tmp_path.glob(".ds.*"))


def test_outputs_follow_the_umask(cli, tmp_path):
    old = os.umask(0o022)
    try:
        cli("ingest", FIXTURES / "tum", tmp_path / "ds")
    finally:
        os.umask(old)
    assert (tmp_path / "ds").stat().st_mode & 0o777 == 0o755
    assert (tmp_path / "ds" / "manifest.json").stat().st_mode & 0o777 == 0o644


def test_info_shows_long_topic_names_whole_and_help_keeps_brackets(cli, tmp_path, rendered_frames):
    topic = "/robot_0/sensors/front_rgbd_camera/aligned_depth_to_color/image_raw"
    bag = write_bag(tmp_path / "b", rendered_frames[:2], depth_topic=topic)
    lines = cli("info", bag).output.splitlines()
    assert any(line.rstrip().endswith(" " + topic) for line in lines), lines
    assert "[w h]" in cli("ingest", "--help").output


# -- bounds on resources ---------------------------------------------------------------------------


def test_keyframe_memory_stays_within_its_budget(tmp_path, fixture_dataset):
    from rnbf_cli.config import Config
    from rnbf_cli.sdf.run import train_run

    budget_mb = 1.0  # about two of the fixture's 160 x 120 frames
    cfg = Config.from_dict(
        {
            "model": {"hidden_layers": 2, "hidden_dim": 16, "concat_layer": 1},
            "sampling": {"rays_per_frame": 20},
            "keyframes": {"max_memory_mb": budget_mb, "force_every_s": 0.2, "test_rays": 20},
            "train": {"clock": "simulated", "rate": 10},
        }
    )
    s = train_run(fixture_dataset, tmp_path / "r", cfg)
    assert s["keyframes_evicted"] > 5 and s["keyframe_mb"] <= budget_mb
    log = [json.loads(row) for row in (tmp_path / "r" / "log.jsonl").read_text().splitlines()]
    assert sum(len(row.get("evicted", [])) for row in log) == s["keyframes_evicted"]


def test_rnbf_sets_a_short_openmp_spin_unless_the_user_chose_one():
    code = "import os; from rnbf_cli.process import configure_process; configure_process(); print(os.environ['GOMP_SPINCOUNT'])"
    env = {k: v for k, v in os.environ.items() if k != "GOMP_SPINCOUNT"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, cwd=ROOT)
    assert out.stdout.strip() == "1000"
    out = subprocess.run(
        [sys.executable, "-c", code], env=env | {"GOMP_SPINCOUNT": "5"}, capture_output=True, text=True, cwd=ROOT
    )
    assert out.stdout.strip() == "5"


@pytest.mark.parametrize("sig", ["SIGTERM", "SIGINT"])
def test_an_interrupt_inside_an_import_lands_after_it(sig, tmp_path):
    """A signal in the middle of an import (torch's, as commands start) once left torch half-built
    and the process aborted; rnbf's handler lets the import finish and interrupts after it."""
    (tmp_path / "slow_module.py").write_text(
        "import os, signal, time\n"
        f"os.kill(os.getpid(), signal.{sig})\n"
        "for _ in range(30):\n    time.sleep(0.01)  # the handler runs here, inside the import\n"
        "COMPLETE = True\n"
    )
    script = (
        "import signal, sys, time\n"
        "from rnbf_cli.cli.main import _interrupt\n"
        "signal.signal(signal.SIGTERM, _interrupt); signal.signal(signal.SIGINT, _interrupt)\n"
        f"sys.path.insert(0, {str(tmp_path)!r})\n"
        "try:\n    import slow_module\n    time.sleep(5)\n    print('not interrupted')\n"
        "except KeyboardInterrupt:\n"
        "    print('interrupted; module complete:', getattr(sys.modules.get('slow_module'), 'COMPLETE', None))\n"
    )
    # the interrupt lands at any moment after the import (the handler resends the signal every 50
    # ms), so only the handler prints: a module interrupted inside its body would not be in
    # sys.modules, and one that ran to its end has COMPLETE
    r = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.splitlines() == ["interrupted; module complete: True"], r.stdout


def test_sigterm_stops_export_mesh_with_130(trained_fixture_run, tmp_path):
    out = tmp_path / "fine.ply"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "rnbf_cli.cli.main",
            "export-mesh",
            str(trained_fixture_run),
            "--resolution",
            "0.01",
            "--out",
            str(out),
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    time.sleep(4.0)  # into the grid query (about 40 million points at 1 cm)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err.decode()
    assert b"Traceback" not in err and not out.exists() and not list(tmp_path.glob(".fine*"))


def _interrupted_tiny_run(run: Path, dataset: Path) -> Path:
    """A small run stopped after 4 of its 8 updates, with a checkpoint to resume."""
    from rnbf_cli.config import Config
    from rnbf_cli.errors import Interrupted
    from rnbf_cli.sdf.run import StopFlag, train_run

    cfg = Config.from_dict(
        {
            "model": {"hidden_layers": 2, "hidden_dim": 16, "concat_layer": 1},
            "sampling": {"rays_per_frame": 20},
            "keyframes": {"test_rays": 20},
            "train": {"max_updates": 8},
        }
    )
    with pytest.raises(Interrupted):
        train_run(dataset, run, cfg, stop=StopFlag(after_update=4))
    return run


def test_a_run_written_before_the_up_axis_was_stored_still_resumes(tmp_path, fixture_dataset):
    """Older runs kept the resolved axis in config.yaml only; resuming one must not need run.json's `up`."""
    from rnbf_cli.config import Config
    from rnbf_cli.sdf.run import train_run

    run = _interrupted_tiny_run(tmp_path / "old", fixture_dataset)
    meta = json.loads((run / "run.json").read_text())
    up = meta.pop("up")
    (run / "run.json").write_text(json.dumps(meta))
    old = Config.load(run / "config.yaml")
    old.floor.up = " ".join(f"{v:.6f}" for v in up)  # what the older trainer wrote back
    old.dump(run / "config.yaml")
    s = train_run(fixture_dataset, run, Config.load(run / "config.yaml"), resume=True)
    assert s["updates"] == 8
    assert json.loads((run / "run.json").read_text())["up"] == up


def test_a_checkpoint_of_an_older_trainer_layout_is_one_line_asking_for_a_fresh_run(cli, tmp_path, fixture_dataset):
    """Checkpoints before the output layer had its own optimiser group held one group: resuming
    one is refused in one line that names the run and says how to go on."""
    import torch

    run = _interrupted_tiny_run(tmp_path / "old", fixture_dataset)
    ck = run / "checkpoints" / "latest.pt"
    state = torch.load(ck, weights_only=False)
    groups = state["optim"]["param_groups"]
    groups[0]["params"] = groups[0]["params"] + groups[1]["params"]  # the older single group
    del groups[1]
    torch.save(state, ck)
    line = error_line(cli("train", "--resume", run, expect=EXIT_INPUT))
    assert str(run) in line and "--force" in line
