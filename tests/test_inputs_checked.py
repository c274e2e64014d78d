"""Every reader and flag checks what it is given: depth encoding and size against the manifest,
timestamps strictly increasing, plausible cameras, known noise models, finite numbers. A bad input
is one line naming the file, topic or frame, with its exit code; a lossy one is said."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from rnbf_cli.errors import EXIT_INPUT, EXIT_USAGE

from bagtools import write_bag
from conftest import FIXTURES, ROOT, TINY, error_line, shared_data


def kitchen_subset(tmp_path: Path, frames: int = 6) -> Path:
    """The first frames of 7-Scenes redkitchen, copied to a folder a test may change."""
    src = shared_data("7scenes-redkitchen")
    out = tmp_path / "kitchen"
    (out / "frames").mkdir(parents=True)
    shutil.copy(src / "camera-intrinsics.txt", out)
    for n in range(0, 5 * frames, 5):
        for p in (src / "frames").glob(f"frame-{n:06d}.*"):
            shutil.copy(p, out / "frames")
    return out


# -- datasets: what a frame file holds is checked against the manifest ------------------------------


@pytest.mark.parametrize("tamper", ["8bit", "rgb_depth", "size"])
def test_a_dataset_depth_frame_of_another_kind_is_one_line(cli, tmp_path, fixture_dataset, tamper):
    ds = tmp_path / "ds"
    shutil.copytree(fixture_dataset, ds)
    p = ds / "depth" / "000003.png"
    d = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    bad = {"8bit": (d // 256).astype(np.uint8), "rgb_depth": np.dstack([d, d, d]), "size": d[::2, ::2]}[tamper]
    cv2.imwrite(str(p), bad)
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
            "--max-updates",
            40,
            "--set",
            "keyframes.iters_first=1",
            "--set",
            "keyframes.iters_other=1",
            "--set",
            "keyframes.iters_keyframe=1",
            "--preset",
            "bare",
            expect=EXIT_INPUT,
        )
    )
    assert "000003.png" in line
    assert json.loads((run / "run.json").read_text())["status"] == "failed"  # not left "running"


def test_one_missing_colour_image_is_said_and_named(cli, tmp_path):
    src = kitchen_subset(tmp_path)
    (src / "frames" / "frame-000010.color.jpg").unlink()
    r = cli("ingest", src, tmp_path / "k", "--json")
    m = json.loads(r.stdout)
    assert m["color"] is None and "frame-000010" in m["color_missing_at"]
    assert any("frame-000010" in w and "no colour" in w for w in m["warnings"])
    assert not list((tmp_path / "k" / "rgb").iterdir())  # no half set of colour images left behind


def test_a_formats_invalid_depth_value_is_counted(cli, tmp_path):
    """7-Scenes marks a missing reading 65535 (the public release does; this copy stores 0): those
    pixels are zeroed and counted in the manifest."""
    src = kitchen_subset(tmp_path)
    p = src / "frames" / "frame-000010.depth.png"
    d = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    d[100:150, 200:300] = 65535
    cv2.imwrite(str(p), d)
    m = json.loads(cli("ingest", src, tmp_path / "k", "--json").stdout)
    raw = [cv2.imread(str(p), cv2.IMREAD_UNCHANGED) for p in sorted((src / "frames").glob("*.depth.png"))]
    expected = sum(int((d == 65535).sum()) for d in raw)
    assert expected == 5000 and m["invalid_depth_pixels"] == expected


# -- timestamps: strictly increasing, or one line --------------------------------------------------


def test_a_repeated_timestamp_is_refused_wherever_it_is(cli, tmp_path, rendered_frames):
    tum = tmp_path / "tum"
    shutil.copytree(FIXTURES / "tum", tum)
    lines = (tum / "groundtruth.txt").read_text().splitlines()
    body = [i for i, l in enumerate(lines) if l.strip() and not l.startswith("#")]
    lines.insert(body[3], lines[body[3]])  # a repeated line
    (tum / "groundtruth.txt").write_text("\n".join(lines) + "\n")
    line = error_line(cli("ingest", tum, tmp_path / "a", expect=EXIT_INPUT))
    assert "groundtruth.txt" in line and "repeated" in line
    stamps = [f.stamp for f in rendered_frames[:5]]
    stamps[3] = stamps[2]  # two depth messages with one stamp
    bag = write_bag(tmp_path / "b", rendered_frames[:5], stamps=stamps)
    line = error_line(cli("ingest", bag, tmp_path / "c", expect=EXIT_INPUT))
    assert "/cam/depth" in line and "repeated" in line


def test_two_different_poses_at_one_stamp_are_refused(tmp_path):
    from rnbf_cli.errors import InputError
    from rnbf_cli.geometry.poses import PoseTrack

    a, b = np.eye(4), np.eye(4)
    b[0, 3] = 0.006  # 6 mm apart at the same time
    with pytest.raises(InputError, match="two different poses at stamp 1.000000"):
        PoseTrack(np.array([0.0, 1.0, 1.0]), np.stack([a, a, b]), "/tf map -> cam")
    track = PoseTrack(np.array([0.0, 1.0, 1.0]), np.stack([a, b, b]), "/tf map -> cam")  # republished: fine
    assert len(track) == 2


def test_an_empty_time_window_says_so(cli, tmp_path):
    line = error_line(cli("ingest", FIXTURES / "scene.bag", tmp_path / "a", "--end", "-1", expect=EXIT_USAGE))
    assert "--end -1" in line
    line = error_line(cli("ingest", FIXTURES / "scene.bag", tmp_path / "a", "--start", "100", expect=EXIT_INPUT))
    assert "window --start 100" in line and "colour" not in line


# -- cameras, noise models and scenario files ------------------------------------------------------


@pytest.mark.parametrize(
    "intr, words", [("1e12 1e12 40 30 80 60", "implausible camera along x"), ("60 60 5000 30 80 60", "cx 5000")]
)
def test_an_implausible_camera_is_refused(cli, tmp_path, intr, words):
    line = error_line(cli("ingest", FIXTURES / "tum", tmp_path / "a", "--intrinsics", intr, expect=EXIT_USAGE))
    assert words in line


@pytest.mark.parametrize(
    "text, words", [("axial: cubic\n", "axial 'cubic'"), ("axial: quadratic\nc: -1\n", "c -1"), ("dropout: 2\n", "dropout 2")]
)
def test_a_noise_model_with_an_unknown_or_bad_value_is_refused(cli, tmp_path, text, words):
    noise = tmp_path / "noise.yaml"
    noise.write_text(text)
    line = error_line(
        cli(
            "render",
            FIXTURES / "scene_mesh.ply",
            tmp_path / "out",
            "--poses",
            FIXTURES / "tum" / "groundtruth.txt",
            "--intrinsics",
            "60 60 39.5 29.5 80 60",
            "--noise",
            noise,
            expect=EXIT_USAGE,
        )
    )
    assert str(noise) in line and words in line
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    "change, words",
    [
        ({"camera": {"height": -0.5}}, "camera.height"),
        ({"camera": {"width": 96.5}}, "camera.width: expected a whole number"),
        ({"events": True}, "events: expected a list"),
    ],
)
def test_a_scenario_with_an_impossible_value_is_one_line(cli, tmp_path, change, words):
    sc = yaml.safe_load((ROOT / "scenarios" / "box.yaml").read_text())
    for k, v in change.items():
        sc[k] = (sc.get(k) or {}) | v if isinstance(v, dict) else v
    path = tmp_path / "sc.yaml"
    path.write_text(yaml.safe_dump(sc))
    line = error_line(cli("simulate", path, "--out", tmp_path / "sim", "--method", "nominal", expect=EXIT_USAGE))
    assert str(path) in line and words in line


@pytest.mark.parametrize("command", ["simulate", "sweep"])
def test_a_binary_scenario_or_spec_is_one_line(cli, tmp_path, command):
    path = tmp_path / "spec.yaml"
    path.write_bytes(bytes(range(256)) * 4)
    args = ("--out", tmp_path / "o") if command == "simulate" else ("--work", tmp_path / "o")
    line = error_line(cli(command, path, *args, expect=EXIT_USAGE))
    assert str(path) in line and "not a text file" in line


# -- flags: finite numbers, seeds >= 0, YAML's 1e-3 is a number -------------------------------------


@pytest.mark.parametrize(
    "args, flag",
    [
        (("export-mesh", "RUN", "--resolution", "nan"), "--resolution"),
        (("export-mesh", "RUN", "--bounds", "0 0 0 nan 1 1"), "--bounds"),
        (("export-slice", "RUN", "--at", "nan"), "--at"),
        (("export-slice", "RUN", "--above-floor", "inf"), "--above-floor"),
        (("cbf-check", "RUN", "--fail-below", "nan"), "--fail-below"),
        (("cbf-check", "RUN", "--seed", "-1"), "--seed"),
        (("cbf-check", "RUN", "--rate", "1e7"), "--rate"),
    ],
)
def test_a_number_no_command_can_use_is_one_line(cli, trained_fixture_run, args, flag):
    args = [trained_fixture_run if a == "RUN" else a for a in args]
    line = error_line(cli(*args, expect=EXIT_USAGE))
    assert flag in line


def test_negative_seeds_and_zero_cpus_are_refused_before_any_work(cli, tmp_path):
    line = error_line(
        cli(
            "render",
            FIXTURES / "scene_mesh.ply",
            tmp_path / "o",
            "--poses",
            FIXTURES / "tum" / "groundtruth.txt",
            "--seed",
            "-3",
            expect=EXIT_USAGE,
        )
    )
    assert "--seed" in line
    sc = ROOT / "scenarios" / "box.yaml"
    assert "--seed" in error_line(cli("simulate", sc, "--out", tmp_path / "s", "--seed", "-1", expect=EXIT_USAGE))
    line = error_line(cli("simulate", sc, "--out", tmp_path / "s", "--cpus-per-task", "0", expect=EXIT_USAGE))
    assert "--cpus-per-task" in line


def test_a_number_in_e_notation_is_a_number_everywhere():
    from rnbf_cli.config import build_config

    cfg = build_config(None, ["optim.lr=1e-3", "loss.huber_delta=5E-2"], {}, "bare")
    assert cfg.optim.lr == 0.001 and cfg.loss.huber_delta == 0.05


def test_train_help_names_every_default(cli):
    from rnbf_cli.presets import DEFAULT_PRESET, preset_values

    text = " ".join(cli("train", "--help").output.split())
    for flag, value in (("--huber-delta", preset_values(None)["loss.huber_delta"]), ("--rate", 10.0)):
        assert f"default {value}" in text, flag
    assert f"(preset {DEFAULT_PRESET})" in text


@pytest.mark.parametrize("command", ["export-mesh", "export-slice", "cbf-check", "eval"])
def test_run_metadata_without_a_dataset_path_is_one_line(cli, tmp_path, trained_fixture_run, command):
    run = tmp_path / "run"
    shutil.copytree(trained_fixture_run, run)
    meta = json.loads((run / "run.json").read_text()) | {"dataset": 5}
    (run / "run.json").write_text(json.dumps(meta))
    extra = {"export-slice": ["--at", "0.5"], "eval": ["--gt", FIXTURES / "scene_mesh.ply", "--out", tmp_path / "e"]}
    line = error_line(cli(command, run, *extra.get(command, []), expect=EXIT_INPUT))
    assert "run.json" in line and "dataset" in line


def test_a_full_disk_during_training_is_one_line_and_marks_the_run(tmp_path, fixture_dataset):
    """A file-size limit (as a full disk) met by a checkpoint: exit 3, one line naming the file,
    and run.json says failed, not running."""
    import subprocess
    import sys

    script = (
        "import resource, sys; resource.setrlimit(resource.RLIMIT_FSIZE, (300_000, 300_000)); "
        "from rnbf_cli.cli.main import main; sys.argv = ['rnbf'] + sys.argv[1:]; main()"
    )
    run = tmp_path / "run"
    r = subprocess.run(
        [
            sys.executable,
            "-c",
            script,
            "train",
            str(fixture_dataset),
            "--out",
            str(run),
            "--preset",
            "bare",
            "--max-updates",
            "3",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == EXIT_INPUT, r.stderr[-2000:]
    lines = [l for l in r.stderr.splitlines() if l.startswith("error:")]
    assert len(lines) == 1 and "could not be written" in lines[0] and "Traceback" not in r.stderr
    meta = json.loads((run / "run.json").read_text())
    assert meta["status"] == "failed" and "could not be written" in meta["reason"]


@pytest.mark.parametrize("command", ["simulate", "sweep"])
def test_a_path_that_is_not_utf8_works(tmp_path, fixture_dataset, command):
    """Linux paths are bytes: a file named \\xff.yaml is read, and its outputs name it."""
    import os
    import subprocess
    import sys

    base = os.fsencode(str(tmp_path))
    name = base + b"/sc\xff"
    os.mkdir(name)
    if command == "simulate":
        sc = yaml.safe_load((ROOT / "scenarios" / "box.yaml").read_text()) | {"timeout_s": 1.0, "name": "box"}
        spec = name + b"/box.yaml"
        args = [b"simulate", spec, b"--out", name + b"/sim", b"--method", b"nominal"]
    else:
        sc = {"datasets": [str(fixture_dataset)], "seeds": [0], "train": [*TINY, "--max-updates", "1"]}
        spec = name + b"/spec.yaml"
        args = [b"sweep", spec, b"--work", name + b"/w", b"--script-only"]
    with open(spec, "w") as fh:
        fh.write(yaml.safe_dump(sc))
    r = subprocess.run(
        [os.fsencode(sys.executable), b"-m", b"rnbf_cli.cli.main", *args], cwd=ROOT, capture_output=True, timeout=600
    )
    assert r.returncode == 0, r.stderr.decode(errors="replace")[-2000:]
    out = name + (b"/sim/sim.json" if command == "simulate" else b"/w/sweep.sh")
    assert os.path.exists(out)


def test_an_empty_trajectory_is_one_line(cli, tmp_path):
    tum = tmp_path / "tum"
    shutil.copytree(FIXTURES / "tum", tum)
    (tum / "groundtruth.txt").write_text("# timestamp tx ty tz qx qy qz qw\n")
    line = error_line(cli("ingest", tum, tmp_path / "a", expect=EXIT_INPUT))
    assert "groundtruth.txt" in line and "no poses" in line


def test_training_stays_within_its_keyframe_budget_plus_the_stated_overhead(tmp_path, fixture_dataset):
    """README: the peak resident memory of `rnbf train` is its keyframe budget plus at most
    1.2 GB, here with a 20 MB budget and the default preset. The peak is the process's own
    (VmHWM): ru_maxrss would carry over the pytest worker's peak through fork and exec."""
    import subprocess
    import sys

    script = (
        "import atexit, sys\n"
        "def peak():\n"
        "    with open('/proc/self/status') as f:\n"
        "        kb = next(int(l.split()[1]) for l in f if l.startswith('VmHWM:'))\n"
        "    print('peak_kb', kb, file=sys.stderr)\n"
        "atexit.register(peak)\n"
        "from rnbf_cli.cli.main import main\n"
        "sys.argv = ['rnbf'] + sys.argv[1:]\n"
        "main()\n"
    )
    r = subprocess.run(
        [
            sys.executable,
            "-c",
            script,
            "train",
            str(fixture_dataset),
            "--out",
            str(tmp_path / "run"),
            "--set",
            "keyframes.max_memory_mb=20",
            "--max-updates",
            "30",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    peak_kb = int(next(line for line in r.stderr.splitlines() if line.startswith("peak_kb")).split()[1])
    assert peak_kb * 1024 < (20 + 1.2 * 1024) * 2**20, f"peak {peak_kb / 2**20:.2f} GB"
