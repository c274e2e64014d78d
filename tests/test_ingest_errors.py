"""Every user mistake in ingest ends in one clear line naming the culprit and a non-zero exit code."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from rnbf_cli.errors import EXIT_EXISTS, EXIT_INPUT, EXIT_USAGE

from bagtools import write_bag
from conftest import FIXTURES, error_line


def test_missing_path(cli, tmp_path):
    r = cli("ingest", tmp_path / "nope.bag", tmp_path / "out", expect=EXIT_INPUT)
    assert "nope.bag" in error_line(r) and "no such file" in error_line(r)
    assert not (tmp_path / "out").exists()


def test_truncated_ros1_bag(cli, tmp_path):
    data = (FIXTURES / "scene.bag").read_bytes()
    bad = tmp_path / "cut.bag"
    bad.write_bytes(data[: len(data) // 3])
    r = cli("ingest", bad, tmp_path / "out", expect=EXIT_INPUT)
    assert "cut.bag" in error_line(r) and "cannot read bag" in error_line(r)
    assert not (tmp_path / "out").exists() and not list(tmp_path.glob(".out*"))


def test_corrupt_mcap_bag(cli, tmp_path):
    bag = tmp_path / "bag"
    shutil.copytree(FIXTURES / "scene_mcap", bag)
    mcap = next(bag.glob("*.mcap"))
    raw = bytearray(mcap.read_bytes())
    raw[100:4000] = bytes(3900)  # zero out the start: headers and first records
    mcap.write_bytes(bytes(raw))
    r = cli("ingest", bag, tmp_path / "out", expect=EXIT_INPUT)
    assert str(bag) in error_line(r)


def test_empty_bag(cli, tmp_path, rendered_frames):
    from rosbags.rosbag2 import Writer

    from rnbf_cli.readers.bag_io import ros2_typestore

    with Writer(tmp_path / "empty", version=9) as w:
        w.add_connection("/cam/depth", "sensor_msgs/msg/Image", typestore=ros2_typestore())
    r = cli("ingest", tmp_path / "empty", tmp_path / "out", expect=EXIT_INPUT)
    assert "bag is empty" in error_line(r) and "empty" in error_line(r)


def test_no_depth_topic(cli, tmp_path, rendered_frames):
    bag = write_bag(tmp_path / "b", rendered_frames[:3], depth=False)
    r = cli("ingest", bag, tmp_path / "out", expect=EXIT_INPUT)
    assert "no depth topic" in error_line(r)


def test_several_depth_topics_list_ready_to_paste_options(cli, tmp_path, rendered_frames):
    from rosbags.rosbag2 import Writer

    from rnbf_cli.fixtures.writers import BagOut, Msgs
    from rnbf_cli.readers.bag_io import ros2_typestore

    m = Msgs(ros2_typestore(), ros1=False)
    with Writer(tmp_path / "b", version=9) as w:
        out = BagOut(w, m)
        f = rendered_frames[0]
        for topic in ("/a/depth", "/b/depth"):
            out.write(topic, "sensor_msgs/msg/Image", f.stamp, m.image(f.stamp, "cam", f.depth, "32FC1"))
    line = error_line(cli("ingest", tmp_path / "b", tmp_path / "out", expect=EXIT_INPUT))
    assert "--depth-topic /a/depth --depth-topic /b/depth" in line
    line = error_line(cli("ingest", tmp_path / "b", tmp_path / "out", "--depth-topic", "/c", expect=EXIT_INPUT))
    assert "'/c' not found" in line and "--depth-topic /a/depth" in line


def test_depth_without_poses(cli, tmp_path, rendered_frames):
    bag = write_bag(tmp_path / "b", rendered_frames[:3], pose=None)
    line = error_line(cli("ingest", bag, tmp_path / "out", expect=EXIT_INPUT))
    assert "no pose source" in line and "/cam/depth" in line


def test_unknown_tf_frame_lists_the_tree(cli, tmp_path, rendered_frames):
    bag = write_bag(tmp_path / "b", rendered_frames[:4], pose=None, tf=True)
    ok = json.loads(cli("ingest", bag, tmp_path / "ok", "--json").stdout)
    assert ok["pose_source"] == "tf:map->camera_color_optical_frame"
    line = error_line(cli("ingest", bag, tmp_path / "out", "--camera-frame", "lidar", expect=EXIT_INPUT))
    assert "unknown TF frame 'lidar'" in line and "map -> camera_color_optical_frame" in line
    line = error_line(cli("ingest", bag, tmp_path / "out", "--world-frame", "earth", expect=EXIT_INPUT))
    assert "unknown TF frame 'earth'" in line


def test_no_camera_info_and_no_intrinsics(cli, tmp_path, rendered_frames):
    bag = write_bag(tmp_path / "b", rendered_frames[:3], info=False)
    line = error_line(cli("ingest", bag, tmp_path / "out", expect=EXIT_INPUT))
    assert "no CameraInfo" in line and "--intrinsics" in line
    from rnbf_cli.fixtures.scene import SceneSpec

    i = SceneSpec().intrinsics
    cli("ingest", bag, tmp_path / "out", "--intrinsics", f"{i.fx} {i.fy} {i.cx} {i.cy} {i.width} {i.height}")


def test_unsupported_colour_encoding(cli, tmp_path, rendered_frames):
    bag = write_bag(tmp_path / "b", rendered_frames[:3], color_encoding="bayer_rggb8")
    line = error_line(cli("ingest", bag, tmp_path / "out", expect=EXIT_INPUT))
    assert "unsupported colour encoding 'bayer_rggb8'" in line and "/cam/color" in line
    assert not (tmp_path / "out").exists()


def test_nan_and_negative_depth_are_zeroed_and_counted(cli, tmp_path, rendered_frames):
    def spoil(k, d):
        d = d.copy()
        d[:10, :10] = np.nan
        d[-5:, -5:] = -1.0
        return d

    bag = write_bag(tmp_path / "b", rendered_frames[:4], depth_override=spoil)
    m = json.loads(cli("ingest", bag, tmp_path / "out", "--json").stdout)
    assert m["invalid_depth_pixels"] == 4 * (100 + 25)
    from rnbf_cli.dataset.store import Dataset

    d = Dataset(tmp_path / "out")[0].depth
    assert (d[:10, :10] == 0).all() and (d[-5:, -5:] == 0).all() and (d[20:, 20:-20] > 0).all()


def test_frames_with_no_valid_depth(cli, tmp_path, rendered_frames):
    bag = write_bag(tmp_path / "b", rendered_frames[:4], depth_override=lambda k, d: np.zeros_like(d) if k == 1 else d)
    m = json.loads(cli("ingest", bag, tmp_path / "out", "--json").stdout)
    assert m["frame_count"] == 3 and m["dropped"] == {"no valid depth": 1}
    bag = write_bag(tmp_path / "z", rendered_frames[:2], depth_override=lambda k, d: np.full_like(d, np.nan))
    line = error_line(cli("ingest", bag, tmp_path / "out2", expect=EXIT_INPUT))
    assert "no frame with valid depth" in line
    assert not (tmp_path / "out2").exists()


def test_mixed_image_sizes(cli, tmp_path, rendered_frames):
    bag = write_bag(tmp_path / "b", rendered_frames[:4], depth_shape_of=2)
    line = error_line(cli("ingest", bag, tmp_path / "out", expect=EXIT_INPUT))
    assert "mixed image sizes" in line and "frame 2" in line
    tum = tmp_path / "tum"
    shutil.copytree(FIXTURES / "tum", tum)
    import cv2

    p = sorted((tum / "depth").glob("*.png"))[5]
    cv2.imwrite(str(p), cv2.imread(str(p), cv2.IMREAD_UNCHANGED)[::2, ::2])
    line = error_line(cli("ingest", tum, tmp_path / "out", expect=EXIT_INPUT))
    assert p.name in line and "mixed image sizes" in line


def test_non_monotonic_timestamps(cli, tmp_path, rendered_frames):
    stamps = [f.stamp for f in rendered_frames[:5]]
    stamps[3], stamps[2] = stamps[2], stamps[3]
    bag = write_bag(tmp_path / "b", rendered_frames[:5], stamps=stamps)
    line = error_line(cli("ingest", bag, tmp_path / "out", expect=EXIT_INPUT))
    assert "out of order" in line and "/cam/depth" in line
    tum = tmp_path / "tum"
    shutil.copytree(FIXTURES / "tum", tum)
    lines = (tum / "depth.txt").read_text().splitlines()
    lines[4], lines[5] = lines[5], lines[4]
    (tum / "depth.txt").write_text("\n".join(lines) + "\n")
    line = error_line(cli("ingest", tum, tmp_path / "out", expect=EXIT_INPUT))
    assert "depth.txt" in line and "out of order" in line


def test_existing_output_needs_force(cli, tmp_path):
    out = tmp_path / "out"
    cli("ingest", FIXTURES / "tum", out, "--max-frames", 2)
    before = (out / "manifest.json").read_text()
    line = error_line(cli("ingest", FIXTURES / "tum", out, expect=EXIT_EXISTS))
    assert str(out) in line and "--force" in line
    assert (out / "manifest.json").read_text() == before
    m = json.loads(cli("ingest", FIXTURES / "tum", out, "--force", "--max-frames", 3, "--json").stdout)
    assert m["frame_count"] == 3 and not list(tmp_path.glob(".out*"))


def test_bad_flags(cli, tmp_path):
    line = error_line(cli("ingest", FIXTURES / "tum", tmp_path / "o", "--intrinsics", "1 2", expect=EXIT_USAGE))
    assert "--intrinsics" in line
    line = error_line(cli("ingest", FIXTURES / "tum", tmp_path / "o", "--format", "vhs", expect=EXIT_USAGE))
    assert "vhs" in line
    line = error_line(cli("ingest", FIXTURES / "tum", tmp_path / "o", "--every", 0, expect=EXIT_USAGE))
    assert "--every" in line


@pytest.mark.parametrize("missing", ["groundtruth.txt"])
def test_tum_without_poses(cli, tmp_path, missing):
    tum = tmp_path / "tum"
    shutil.copytree(FIXTURES / "tum", tum)
    (tum / missing).unlink()
    line = error_line(cli("ingest", tum, tmp_path / "out", expect=EXIT_INPUT))
    assert missing in line


def test_interrupted_ingest_leaves_nothing(tmp_path, monkeypatch):
    """A failure mid-write (here: a KeyboardInterrupt after 3 frames) leaves no OUT behind."""
    from rnbf_cli.dataset.sources import open_source
    from rnbf_cli.dataset.store import write_dataset
    from rnbf_cli.readers.base import ReadOptions

    reader = open_source(FIXTURES / "tum", None, ReadOptions())

    def boom(k):
        if k == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        write_dataset(iter(reader), tmp_path / "out", source="x", source_format="tum", drops=reader.drops, on_frame=boom)
    assert list(tmp_path.iterdir()) == []
