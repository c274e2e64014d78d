"""Ingest of every fixture format and of the shared real data gives the same, correct frames."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from rnbf_cli.dataset.store import Dataset

from conftest import FIXTURES, shared_data

SOURCES = {
    "tum": (FIXTURES / "tum", 1 / 5000),
    "ros1": (FIXTURES / "scene.bag", 1 / 1000),
    "mcap": (FIXTURES / "scene_mcap", 1 / 1000),
    "sqlite3": (FIXTURES / "scene_sqlite3", 1 / 5000),
}


def recorded_rgb(i: int) -> np.ndarray:
    """Frame i's colour as the fixture generator recorded it (read without rnbf's readers)."""
    path = sorted((FIXTURES / "tum" / "rgb").glob("*.png"))[i]
    return cv2.cvtColor(cv2.imread(str(path), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


@pytest.mark.parametrize("name", list(SOURCES))
def test_each_fixture_format_matches_the_rendered_source(name, tmp_path, cli, rendered_frames, fixture_info):
    src, quantum = SOURCES[name]
    out = tmp_path / name
    result = cli("ingest", src, out, "--json")
    manifest = json.loads(result.stdout)
    ds = Dataset(out)
    assert len(ds) == manifest["frame_count"] == fixture_info["frames"] == len(rendered_frames)
    np.testing.assert_allclose(ds.poses, np.array(fixture_info["poses"]), atol=1e-5)
    np.testing.assert_allclose(ds.timestamps, fixture_info["stamps"], atol=1e-6)
    for i in (0, len(ds) // 2, len(ds) - 1):
        f = ds[i]
        # source quantisation plus the stored 1/5000 m (or source-scale) step
        assert np.abs(f.depth - rendered_frames[i].depth).max() <= quantum / 2 + 1 / ds.depth_scale / 2 + 1e-6
        # colour bit for bit as recorded: all four formats were written from the same frames, whose
        # lossless copy is the TUM folder's PNGs. (A fresh render is not the reference for colour:
        # Embree's intersection code path depends on the CPU, and on an AVX-512 EPYC it moved
        # 0.5 % of the pixels by one level against the machine that wrote the fixtures.)
        assert np.array_equal(f.rgb, recorded_rgb(i))
    assert ds.intrinsics.width == 160 and ds.intrinsics.fx == pytest.approx(fixture_info["intrinsics"]["fx"])


def test_all_four_formats_agree_with_each_other(tmp_path, cli):
    sets = {}
    for name, (src, _) in SOURCES.items():
        cli("ingest", src, tmp_path / name)
        sets[name] = Dataset(tmp_path / name)
    ref = sets["sqlite3"]  # float depth: the finest
    for ds in sets.values():
        assert len(ds) == len(ref)
        np.testing.assert_allclose(ds.poses, ref.poses, atol=1e-5)
        assert np.abs(ds[7].depth - ref[7].depth).max() < 1e-3


def test_pose_source_recorded_per_bag(tmp_path, cli):
    expected = {"ros1": "tf:world->camera_color_optical_frame", "mcap": "topic:/odom", "sqlite3": "topic:/camera/pose"}
    for name, src in (
        ("ros1", FIXTURES / "scene.bag"),
        ("mcap", FIXTURES / "scene_mcap"),
        ("sqlite3", FIXTURES / "scene_sqlite3"),
    ):
        m = json.loads(cli("ingest", src, tmp_path / name, "--json").stdout)
        assert m["pose_source"] == expected[name]


def test_every_start_end_max_frames(tmp_path, cli):
    m = json.loads(cli("ingest", FIXTURES / "scene.bag", tmp_path / "a", "--every", 3, "--json").stdout)
    assert m["frame_count"] == 14  # ceil(40 / 3)
    m = json.loads(cli("ingest", FIXTURES / "tum", tmp_path / "b", "--start", 1.0, "--end", 2.0, "--json").stdout)
    assert m["frame_count"] == 11  # t = 1.0 .. 2.0 s after the first frame at 10 Hz
    ds = Dataset(tmp_path / "b")
    assert ds.timestamps[0] == pytest.approx(2.0)
    m = json.loads(cli("ingest", FIXTURES / "scene_mcap", tmp_path / "c", "--max-frames", 5, "--json").stdout)
    assert m["frame_count"] == 5


def test_random_access_honours_the_index():
    from rnbf_cli.dataset.sources import open_source
    from rnbf_cli.readers.base import ReadOptions

    reader = open_source(FIXTURES / "scene_mcap", None, ReadOptions())
    streamed = list(reader)
    for i in (17, 3, 39):
        f = reader[i]
        assert f.index == i and f.timestamp == streamed[i].timestamp
        assert np.array_equal(f.depth, streamed[i].depth)


def test_seven_scenes_redkitchen(tmp_path, cli):
    src = shared_data("7scenes-redkitchen")
    m = json.loads(cli("ingest", src, tmp_path / "k", "--json").stdout)
    assert m["frame_count"] == 200
    assert m["intrinsics"]["fx"] == 585 and m["intrinsics"]["width"] == 640
    ds = Dataset(tmp_path / "k")
    for i, n in ((0, 0), (57, 285), (199, 995)):
        pose = np.loadtxt(src / "frames" / f"frame-{n:06d}.pose.txt")
        np.testing.assert_allclose(ds.poses[i], pose, atol=1e-12)
        assert ds.timestamps[i] == pytest.approx(n / 30)
        raw = cv2.imread(str(src / "frames" / f"frame-{n:06d}.depth.png"), cv2.IMREAD_UNCHANGED)
        expect = np.where(raw == 65535, 0, raw) / 1000.0
        assert np.abs(ds[i].depth - expect).max() < 1e-6


def test_replica_office0(tmp_path, cli):
    src = shared_data("replica-office0")
    m = json.loads(cli("ingest", src, tmp_path / "r", "--json").stdout)
    assert m["frame_count"] == 4
    assert m["depth_scale"] == 6553.5
    assert m["intrinsics"] == {"width": 1200, "height": 680, "fx": 600.0, "fy": 600.0, "cx": 599.5, "cy": 339.5}
    ds = Dataset(tmp_path / "r")
    traj = np.loadtxt(src / "traj.txt").reshape(-1, 4, 4)
    np.testing.assert_allclose(ds.poses, traj[:4], atol=1e-12)
    raw = cv2.imread(str(src / "results" / "depth000002.png"), cv2.IMREAD_UNCHANGED)
    assert np.array_equal(np.round(ds[2].depth * 6553.5).astype(np.uint16), raw)


def test_renderer_pins_the_pose_convention_on_replica():
    """Our raycaster at traj.txt pose 0 reproduces Replica's own rendered depth."""
    from rnbf_cli.readers.folders import load_matrix_poses
    from rnbf_cli.readers.replica import load_cam_params
    from rnbf_cli.render.raycast import MeshRenderer

    src = shared_data("replica-office0")
    intr, scale = load_cam_params(src / "cam_params.json")
    pose = load_matrix_poses(src / "traj.txt")[0]
    ours = MeshRenderer(src / "mesh.ply").render(pose, intr).depth
    ref = cv2.imread(str(src / "results" / "depth000000.png"), cv2.IMREAD_UNCHANGED) / scale
    both = (ours > 0) & (ref > 0)
    assert both.mean() > 0.9
    assert np.median(np.abs(ours[both] - ref[both])) < 0.005


def test_generic_folder(tmp_path, cli, rendered_frames):
    root = tmp_path / "generic"
    (root / "depth").mkdir(parents=True)
    (root / "rgb").mkdir()
    for k, f in enumerate(rendered_frames[:6]):
        np.save(root / "depth" / f"{k:04d}.npy", f.depth)
        cv2.imwrite(str(root / "rgb" / f"{k:04d}.jpg"), f.rgb[..., ::-1])
    np.savetxt(root / "poses.txt", np.array([f.pose.reshape(-1) for f in rendered_frames[:6]]))
    from rnbf_cli.fixtures.scene import SceneSpec

    intr = SceneSpec().intrinsics
    m = json.loads(
        cli(
            "ingest", root, tmp_path / "out", "--intrinsics", f"{intr.fx} {intr.fy} {intr.cx} {intr.cy}", "--fps", 10, "--json"
        ).stdout
    )
    assert m["source_format"] == "folder" and m["frame_count"] == 6
    ds = Dataset(tmp_path / "out")
    assert ds.timestamps[1] == pytest.approx(0.1)
    assert np.abs(ds[3].depth - rendered_frames[3].depth).max() <= 1e-4 + 1e-6


def test_info_lists_topics_and_tf_tree(cli):
    r = cli("info", FIXTURES / "scene.bag", "--json")
    info = json.loads(r.stdout)
    topics = {t["topic"]: t for t in info["topics"]}
    assert topics["/camera/depth/image_rect_raw"]["count"] == 40
    assert topics["/tf"]["type"] == "tf2_msgs/msg/TFMessage"
    assert "base_link -> camera_color_optical_frame (static)" in info["tf_tree"]
    assert info["duration_s"] == pytest.approx(3.905, abs=0.06)
    r = cli("info", shared_data("7scenes-redkitchen"), "--json")
    assert json.loads(r.stdout)["frames"] == 200


def test_help_is_fast():
    import subprocess
    import sys
    import time

    exe = [sys.executable, "-m", "rnbf_cli.cli.main", "--help"]
    subprocess.run(exe, capture_output=True, check=True)  # warm the file cache
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        subprocess.run(exe, capture_output=True, check=True)
        times.append(time.perf_counter() - t0)
    assert min(times) < 1.0, times
    out = subprocess.run(
        [sys.executable, "-X", "importtime", "-m", "rnbf_cli.cli.main", "--help"], capture_output=True, text=True
    ).stderr
    for heavy in ("torch", "open3d", "cv2", "rosbags", "numpy"):
        assert f" {heavy}\n" not in out and f"| {heavy}\n" not in out, f"{heavy} imported by --help"
