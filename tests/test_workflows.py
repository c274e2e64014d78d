"""The workflows users script: the four commands chained with no other flag, progress a batch log
can show, live recordings a viewer can follow, meshes of what was seen, and reports that say what
they rest on."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import numpy as np
import pytest

from rnbf_cli.fixtures.scene import SceneSpec
from rnbf_cli.fixtures.writers import CAMERA_FRAME, BagOut, Msgs

from conftest import FIXTURES, ROOT, TINY, need

RNBF = [sys.executable, "-m", "rnbf_cli.cli.main"]


@pytest.mark.slow(minutes=4)
def test_ingest_train_cbf_check_export_mesh_chain_with_no_other_flag(tmp_path):
    """`rnbf ingest BAG ds && rnbf train ds --out run && rnbf cbf-check run && rnbf export-mesh run`
    on the shipped ROS1 bag, each with its defaults (the default preset, no snapshots asked)."""
    ds, run = tmp_path / "ds", tmp_path / "run"
    for args in (
        ["ingest", str(FIXTURES / "scene.bag"), str(ds)],
        ["train", str(ds), "--out", str(run)],
        ["cbf-check", str(run)],
        ["export-mesh", str(run)],
    ):
        r = subprocess.run(RNBF + args, cwd=ROOT, capture_output=True, text=True, timeout=900)
        assert r.returncode == 0, (args[0], r.stderr[-3000:])
    check = json.loads((run / "cbf-check" / "cbf_check.json").read_text())
    assert check["passed"] and check["field"] == "final" and "no snapshots" in check["warnings"][0]
    assert (run / "mesh_final.ply").stat().st_size > 0


def test_a_batch_log_gets_a_progress_line_on_a_timer(monkeypatch, capsys):
    """Not a terminal: rich would draw the bar once, at the end; rnbf prints the count, rate and
    ETA every LOG_EVERY_S seconds instead, also while nothing advances."""
    from rnbf_cli.cli import common

    monkeypatch.setattr(common, "LOG_EVERY_S", 0.1)
    assert not common.console.is_terminal
    with common.progress() as bar:
        task = bar.add_task("work", total=10, rate="")
        for _ in range(5):
            time.sleep(0.12)
            bar.advance(task)
        time.sleep(0.35)  # nothing advances: the lines keep coming
    lines = [l for l in capsys.readouterr().err.splitlines() if l.startswith("work: ")]
    assert len(lines) >= 6 and lines[-1].startswith("work: 5/10") and "eta" in lines[-1]


def test_a_slow_item_still_gets_a_rate_and_an_eta():
    """A sweep's cells take minutes each: after the first one the line has a rate and a remaining
    time (the mean so far), not '-/s' and '-:--:--'."""
    from rnbf_cli.cli import common

    with common.progress() as bar:
        task = bar.add_task("cells", total=4, rate="")
        time.sleep(0.3)
        bar.advance(task)  # one item done: too few samples for rich's own estimate
        line = common.log_line(bar.tasks[0])
    assert line.startswith("cells: 1/4, ") and "-/s" not in line and "eta -:--:--" not in line, line
    rate = float(line.split(", ")[1].removesuffix("/s"))
    assert 1.0 < rate < 4.0  # one item in about 0.3 s


def test_train_in_a_batch_log_shows_its_progress(fixture_dataset, tmp_path):
    r = subprocess.run(
        RNBF + ["train", str(fixture_dataset), "--out", str(tmp_path / "run"), *TINY, "--max-updates", "20"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    lines = [l for l in r.stderr.splitlines() if l.startswith("train: ")]
    assert lines and lines[-1].startswith("train: 20/20") and "upd/s" in lines[-1]


def test_a_live_recording_is_at_its_name_while_the_run_trains(fixture_dataset, tmp_path):
    need("rerun")
    rrd, run = tmp_path / "live.rrd", tmp_path / "run"
    proc = subprocess.Popen(
        RNBF + ["train", str(fixture_dataset), "--out", str(run), *TINY, "--clock", "every-frame", "--rerun", str(rrd)],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    seen = None
    deadline = time.time() + 300
    while proc.poll() is None and time.time() < deadline:
        if (run / "checkpoints" / "latest.pt").exists():  # the first update is done, hundreds are to come
            seen = rrd.exists() and json.loads((run / "run.json").read_text())["status"] == "running"
            break
        time.sleep(0.02)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err.decode()
    assert seen, "the viewer had no file to follow while the run trained"
    with open(rrd, "rb") as fh:
        assert fh.read(3) == b"RRF"


def test_export_mesh_keeps_to_the_space_the_frames_saw(cli, trained_fixture_run, tmp_path):
    import trimesh

    from rnbf_cli.export import CROP_OBSERVED
    from rnbf_cli.fields.run import Run
    from rnbf_cli.geometry.nearest import NearestPoints

    default, whole = tmp_path / "m.ply", tmp_path / "whole.ply"
    cli("export-mesh", trained_fixture_run, "--resolution", 0.05, "--out", default)
    cli("export-mesh", trained_fixture_run, "--resolution", 0.05, "--out", whole, "--crop-observed", 0)
    a, b = trimesh.load(default, process=False), trimesh.load(whole, process=False)
    assert 0 < len(a.faces) < len(b.faces)
    seen = NearestPoints(Run(trained_fixture_run).observed_points().astype(np.float32))
    d, _ = seen.query(np.asarray(a.vertices, np.float32))
    assert d.max() <= CROP_OBSERVED + 0.05  # a kept face has a vertex within the distance; its others within a voxel


def test_a_tsdf_run_exports_its_own_fused_surface(cli, fixture_dataset, tmp_path):
    import trimesh

    run = tmp_path / "tsdf"
    cli("train", fixture_dataset, "--out", run, "--method", "tsdf")
    cli("export-mesh", run, "--out", tmp_path / "m.ply", "--crop-observed", 0)
    fused = trimesh.load(run / "tsdf_mesh.ply", process=False)
    out = trimesh.load(tmp_path / "m.ply", process=False)
    assert np.array_equal(np.asarray(out.faces), np.asarray(fused.faces))
    assert np.allclose(out.vertices, fused.vertices)


def test_a_one_seed_win_is_not_called_clear(tmp_path):
    from rnbf_cli.eval.sweep import report

    def row(loss, l1):
        s = {"mean": l1, "std": 0.0}
        return {
            "noise": "d435",
            "floor": "none",
            "loss": loss,
            "seeds": 1,
            "visible_l1": s,
            "visible_l1_whole": s,
            "signed": s,
            "grad_cos": s,
            "f_score": s,
            "barrier_l1": s,
            "barrier_l1_observed": s,
            "wall_s": s,
            "memory_mb": s,
        }

    text = report([row("l1", 0.03), row("huber 0.05", 0.02)], tmp_path / "r").read_text()
    assert "clearly ahead" not in text.replace("not clearly ahead", "")
    assert "on 1 seed (no spread to judge by), so not clearly ahead" in text


def two_camera_bag(path, frames):
    """A ROS2 bag with two cameras, /cam1 and /cam2, each with depth, colour and camera info."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    from rnbf_cli.readers.bag_io import ros2_typestore

    intr, m = SceneSpec().intrinsics, Msgs(ros2_typestore(), ros1=False)
    with Writer(path, version=9, storage_plugin=StoragePlugin.SQLITE3) as w:
        out = BagOut(w, m)
        for f in frames:
            for cam in ("/cam1", "/cam2"):
                out.write(f"{cam}/info", "sensor_msgs/msg/CameraInfo", f.stamp, m.camera_info(f.stamp, CAMERA_FRAME, intr))
                out.write(
                    f"{cam}/depth/image",
                    "sensor_msgs/msg/Image",
                    f.stamp,
                    m.image(f.stamp, CAMERA_FRAME, f.depth.astype(np.float32), "32FC1"),
                )
                out.write(f"{cam}/color/image", "sensor_msgs/msg/Image", f.stamp, m.image(f.stamp, CAMERA_FRAME, f.rgb, "rgb8"))
            out.write("/pose", "geometry_msgs/msg/PoseStamped", f.stamp, m.pose_stamped(f.stamp, "map", f.pose))
    return path


def test_two_cameras_pair_colour_and_info_with_the_chosen_depth(cli, tmp_path, rendered_frames):
    bag = two_camera_bag(tmp_path / "two", rendered_frames[:4])
    m = json.loads(cli("ingest", bag, tmp_path / "ds", "--depth-topic", "/cam2/depth/image", "--json").stdout)
    assert m["topics"] == {"depth": "/cam2/depth/image", "color": "/cam2/color/image", "camera_info": "/cam2/info"}
    assert m["color"] is not None and m["frame_count"] == 4


def test_compare_losses_speaks_json(cli, fixture_dataset, tmp_path):
    out = json.loads(
        cli(
            "compare-losses",
            fixture_dataset,
            "--gt",
            FIXTURES / "scene_mesh.ply",
            "--work",
            tmp_path / "w",
            "--seeds",
            "0",
            "--deltas",
            "0.05",
            "--floor",
            "off",
            "--script-only",
            "--json",
        ).stdout
    )
    assert out["runs"] == 2 and out["script"] == str(tmp_path / "w" / "sweep.sh") and out["report"] is None


def test_the_top_down_figures_share_one_frame(cli, trained_fixture_run, tmp_path):
    """export-slice (here along the up axis, as above a level floor), cbf-check's trajectory.png
    and eval's error map draw the plane in one frame: the same in-plane axes, and a world point at
    the same plotted coordinates."""
    from rnbf_cli.export.slice import SliceSpec
    from rnbf_cli.geometry.up import plane_axes

    out = json.loads(
        cli("export-slice", trained_fixture_run, "--at", 0.3, "--resolution", 0.1, "--out", tmp_path / "s", "--json").stdout
    )
    sidecar = json.loads(open(out["outputs"][0]["npy"].replace(".npy", ".json")).read())
    check = json.loads(cli("cbf-check", trained_fixture_run, "--field", "final", "--out", tmp_path / "c", "--json").stdout)
    u, v, e1, e2 = (np.array(x) for x in (sidecar["u"], sidecar["v"], check["plane"]["e1"], check["plane"]["e2"]))
    assert np.allclose(u, e1) and np.allclose(v, e2)
    n = np.cross(u, v)
    assert np.allclose(plane_axes(n), (u, v))  # the error map's plane (on its up axis) takes them from here too
    spec = SliceSpec.on_plane(n, 0.0, 1.0, np.zeros(3) - 2, np.zeros(3) + 2, 0.1)
    p = np.array([[0.7, -0.4, 1.0]])
    assert np.allclose(spec.project(p), [[p[0] @ e1, p[0] @ e2]])  # where cbf-check draws it
