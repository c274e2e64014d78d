"""`rnbf view` and `rnbf train --rerun`: recordings read back with Rerun's own loader, their
entities and counts checked against what the run wrote."""

from __future__ import annotations

import json
import shutil
import sys
from collections import Counter
from pathlib import Path

import pytest

from rnbf_cli.errors import EXIT_INPUT, EXIT_USAGE, Interrupted

from conftest import FIXTURES, error_line, need

# one xdist worker runs this whole module (make test's --dist loadgroup): checked_run, a module fixture, is built once
pytestmark = pytest.mark.xdist_group("test_view")

TINY = [
    "--set",
    "model.hidden_layers=2",
    "--set",
    "model.hidden_dim=32",
    "--set",
    "model.concat_layer=1",
    "--set",
    "sampling.rays_per_frame=40",
    "--set",
    "keyframes.test_rays=40",
]


def logged(rrd: Path) -> tuple[Counter, set]:
    """(non-null values per (entity, component column), timelines) of a recording, via rerun.chunk."""
    from rerun.chunk import RrdReader

    counts, timelines = Counter(), set()
    for chunk in RrdReader(rrd).stream():
        batch = chunk.to_record_batch()
        timelines |= set(chunk.timeline_names)
        for name in batch.schema.names:
            if ":" in name:  # component columns are Archetype:field
                col = batch.column(name)
                counts[(chunk.entity_path, name)] += len(col) - col.null_count
    return counts, timelines


def lines(path: Path) -> list[dict]:
    return [json.loads(l) for l in path.read_text().splitlines()]


@pytest.fixture(scope="module")
def checked_run(trained_fixture_run, tmp_path_factory, cli):
    """The trained fixture run, copied, with a cbf-check in its default place (RUN/cbf-check)."""
    need("rerun")
    run = tmp_path_factory.mktemp("view") / "run"
    shutil.copytree(trained_fixture_run, run)
    cli("cbf-check", run, "--gt", FIXTURES / "scene_mesh.ply", "--v-range", "-0.5 4", "--w-range", "-10 10")
    return run


def test_view_records_frames_snapshots_updates_and_the_check(cli, checked_run, tmp_path):
    out = json.loads(cli("view", checked_run, "--out", tmp_path / "run.rrd", "--json").stdout)
    meta = json.loads((checked_run / "run.json").read_text())
    log, probe = lines(checked_run / "log.jsonl"), lines(checked_run / "probe.jsonl")
    snaps = json.loads((checked_run / "snapshots" / "index.json").read_text())
    ticks = json.loads((checked_run / "cbf-check" / "cbf_check.json").read_text())["ticks"]
    counts, timelines = logged(tmp_path / "run.rrd")
    assert {"replay", "update"} <= timelines
    frames = 40  # every fixture frame arrived
    assert counts[("/world/camera", "Transform3D:translation")] == frames == out["frames"]["poses"]
    assert counts[("/world/camera/image", "Pinhole:image_from_camera")] == frames
    assert counts[("/world/camera/image/rgb", "Image:buffer")] == frames
    assert counts[("/world/camera/image/depth", "DepthImage:buffer")] == frames
    assert counts[("/world/camera/image/floor", "SegmentationImage:buffer")] == frames
    assert counts[("/world/keyframes", "Points3D:positions")] > 0 and out["frames"]["keyframes"] == meta["keyframes"]
    for term in ("total", "free_space", "near_surface", "gradient", "eikonal"):
        assert counts[(f"/losses/{term}", "Scalars:scalars")] == len(log) == meta["updates"]
    assert counts[("/timing/step_ms", "Scalars:scalars")] == len(log)
    assert counts[("/probe/robot_sdf", "Scalars:scalars")] == len(probe) == out["updates"]
    assert counts[("/field/slice", "Image:buffer")] == len(snaps) == out["snapshots"] == meta["snapshots"]
    assert 1 <= counts[("/world/mesh/snapshot", "Mesh3D:vertex_positions")] <= len(snaps)
    assert counts[("/world/mesh/final", "Mesh3D:vertex_positions")] == 1
    assert counts[("/check/h", "Scalars:scalars")] == ticks == out["check_ticks"]
    assert counts[("/check/v_filtered", "Scalars:scalars")] == ticks
    assert counts[("/world/robot", "Arrows3D:origins")] == ticks
    assert counts[("/world/robot/path", "LineStrips3D:strips")] == 1
    # a second call reads the snapshot meshes from the cache, and refuses to overwrite without --force
    assert len(list((checked_run / "view-cache").glob("*.npz"))) == len(snaps)
    assert "--force" in error_line(cli("view", checked_run, "--out", tmp_path / "run.rrd", expect=4))


def test_view_of_an_interrupted_run_shows_what_is_there(cli, fixture_dataset, tmp_path):
    need("rerun")
    from rnbf_cli.config import Config
    from rnbf_cli.sdf.run import StopFlag, train_run

    from conftest import TEST_CONFIG

    cfg = Config.from_dict(TEST_CONFIG)
    with pytest.raises(Interrupted):
        train_run(fixture_dataset, tmp_path / "run", cfg, stop=StopFlag(after_update=60))
    out = json.loads(cli("view", tmp_path / "run", "--json").stdout)
    assert out["status"] == "interrupted" and out["meshes"] == []  # no final model yet
    counts, _ = logged(tmp_path / "run" / "run.rrd")
    assert counts[("/losses/total", "Scalars:scalars")] == len(lines(tmp_path / "run" / "log.jsonl")) == 60
    assert 0 < counts[("/world/camera", "Transform3D:translation")] < 40


def test_view_of_a_folder_that_is_not_a_run(cli, tmp_path):
    line = error_line(cli("view", FIXTURES / "tum", "--out", tmp_path / "x.rrd", expect=EXIT_INPUT))
    assert "not a run folder" in line and str(FIXTURES / "tum") in line


def test_without_rerun_view_and_train_say_how_to_install_it(cli, fixture_dataset, trained_fixture_run, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "rerun", None)
    line = error_line(cli("view", trained_fixture_run, "--out", tmp_path / "x.rrd", expect=EXIT_USAGE))
    assert "pip install 'rnbf[view]'" in line
    line = error_line(
        cli(
            "train",
            fixture_dataset,
            "--out",
            tmp_path / "r",
            "--rerun",
            tmp_path / "t.rrd",
            "--max-updates",
            3,
            *TINY,
            expect=EXIT_USAGE,
        )
    )
    assert "pip install 'rnbf[view]'" in line and not (tmp_path / "t.rrd").exists()


def test_train_rerun_logs_live(cli, fixture_dataset, tmp_path):
    need("rerun")
    summary = json.loads(
        cli("train", fixture_dataset, "--out", tmp_path / "run", "--rerun", tmp_path / "live.rrd", "--json", *TINY).stdout
    )
    counts, timelines = logged(tmp_path / "live.rrd")
    assert {"replay", "update"} <= timelines
    assert counts[("/losses/total", "Scalars:scalars")] == summary["updates"] == summary["rerun"]["updates"]
    assert counts[("/world/camera", "Transform3D:translation")] == summary["frames_used"]
    assert counts[("/world/camera/image/rgb", "Image:buffer")] == summary["rerun"]["images"] >= 3  # 1 per second
    assert counts[("/field/slice", "Image:buffer")] == summary["rerun"]["slices"] >= 1
    assert not list(tmp_path.glob(".live.rrd.*"))  # written under a temp name, renamed at the end


def test_simulate_trial_rerun_logs_every_frame_and_tick(tmp_path, cli):
    need("rerun")
    from conftest import ROOT

    rrd = tmp_path / "sim.rrd"
    res = cli(
        "simulate-trial",
        ROOT / "scenarios" / "box.yaml",
        "--method",
        "parametric",
        "--out",
        tmp_path / "trial",
        "--noise",
        "none",
        "--rerun",
        rrd,
        "--json",
    )
    out = json.loads(res.stdout[res.stdout.index("{") :])
    counts, timelines = logged(rrd)
    ticks, frames = out["ticks"], (out["ticks"] + 1) // 2  # the camera at 10 Hz, the controller at 20
    assert out["rerun"]["ticks"] == ticks and out["rerun"]["frames"] == frames
    assert counts[("/world/camera", "Transform3D:translation")] == frames
    assert counts[("/world/camera/image/rgb", "Image:buffer")] == out["rerun"]["images"] >= ticks // 20
    assert counts[("/world/robot", "Arrows3D:origins")] == ticks
    for k in ("h", "v", "w", "clearance"):
        assert counts[(f"/sim/{k}", "Scalars:scalars")] == ticks
    assert counts[("/world/mesh/gt", "Mesh3D:vertex_positions")] > 0
    assert counts[("/world/robot/path", "LineStrips3D:strips")] == 1
    assert "replay" in timelines
