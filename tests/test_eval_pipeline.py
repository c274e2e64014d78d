"""`rnbf render`, `rnbf eval` and the TSDF baseline on the fixture mesh."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rnbf_cli.errors import EXIT_INPUT

from conftest import FIXTURES, error_line

# one xdist worker runs this whole module (make test's --dist loadgroup): noisy_dataset, a module fixture, is rendered once
pytestmark = pytest.mark.xdist_group("test_eval_pipeline")


@pytest.fixture(scope="module")
def noisy_dataset(cli, tmp_path_factory, fixture_info):
    out = tmp_path_factory.mktemp("render") / "ds"
    i = fixture_info["intrinsics"]
    cli(
        "render",
        FIXTURES / "scene_mesh.ply",
        out,
        "--poses",
        FIXTURES / "tum" / "groundtruth.txt",
        "--intrinsics",
        f"{i['fx']} {i['fy']} {i['cx']} {i['cy']} {i['width']} {i['height']}",
        "--noise",
        "d435",
        "--seed",
        3,
    )
    return out


def test_render_writes_a_noisy_dataset_with_its_ground_truth(noisy_dataset, rendered_frames):
    from rnbf_cli.dataset.store import Dataset

    ds = Dataset(noisy_dataset)
    m = ds.manifest
    assert len(ds) == 40 and m["gt_mesh"].endswith("scene_mesh.ply") and m["noise"]["name"] == "d435"
    d, clean = ds[20].depth, rendered_frames[20].depth
    both = (d > 0) & (clean > 0)
    err = d[both] - clean[both]
    assert 0.002 < np.median(np.abs(err)) < 0.05  # noisy, but the same scene
    assert (d == 0).mean() > 0.01  # dropouts
    np.testing.assert_allclose(ds.timestamps, [f.stamp for f in rendered_frames], atol=1e-6)


def test_eval_over_time_needs_snapshots(cli, fixture_dataset, tmp_path):
    from rnbf_cli.config import Config
    from rnbf_cli.sdf.run import train_run

    from conftest import TEST_CONFIG

    cfg = Config.from_dict(TEST_CONFIG)
    cfg.train.snapshot_every_s = 0.0
    cfg.train.max_updates = 5
    train_run(fixture_dataset, tmp_path / "nosnap", cfg)
    line = error_line(
        cli(
            "eval",
            tmp_path / "nosnap",
            "--gt",
            FIXTURES / "scene_mesh.ply",
            "--over-time",
            "--out",
            tmp_path / "r",
            expect=EXIT_INPUT,
        )
    )
    assert "--over-time needs snapshots" in line


def test_tsdf_baseline_is_a_distance_field(cli, noisy_dataset, tmp_path):
    r = json.loads(cli("train", noisy_dataset, "--out", tmp_path / "tsdf", "--method", "tsdf", "--json").stdout)
    assert r["method"] == "tsdf" and r["triangles"] > 1000 and r["ms_per_frame"] > 0
    from rnbf_cli.fields.run import Run

    field = Run(tmp_path / "tsdf").field()
    s, g = field.query(np.array([[0.0, 0.0, 1.2], [-0.3, 0.4, 1.0]]))  # the middle of the room
    assert (s > 0.3).all() and np.allclose(np.linalg.norm(g, axis=1), 1.0, atol=0.1)
    rep = json.loads(cli("eval", tmp_path / "tsdf", "--out", tmp_path / "rep", "--no-mesh", "--json").stdout)
    assert rep["runs"][0]["method"] == "tsdf" and rep["runs"][0]["visible"]["observed"]["l1"] < 0.1


def test_compare_losses_with_an_unknown_preset_is_one_line_and_exit_2(cli, fixture_dataset, tmp_path):
    line = error_line(
        cli(
            "compare-losses",
            fixture_dataset,
            "--gt",
            FIXTURES / "scene_mesh.ply",
            "--work",
            tmp_path / "w",
            "--preset",
            "turbo",
            expect=2,
        )
    )
    assert "--preset turbo" in line and "bare" in line
    assert not (tmp_path / "w").exists()


@pytest.mark.slow(minutes=5)
def test_compare_losses_sweep_and_its_script(cli, noisy_dataset, tmp_path):
    tiny = [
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
        "--set",
        "train.rate=5",
    ]
    work = tmp_path / "sweep"
    cli(
        "compare-losses",
        noisy_dataset,
        "--gt",
        FIXTURES / "scene_mesh.ply",
        "--work",
        work,
        "--deltas",
        "0.05",
        "--seeds",
        "0 1",
        "--floor",
        "off",
        "--jobs",
        2,
        *tiny,
    )
    text = (work / "report" / "report.md").read_text()
    assert "| d435 | none | l1 | 2 |" in text and "| d435 | none | huber 0.05 | 2 |" in text
    assert "Which wins where" in text and "lowest visible-region error" in text
    assert "barrier L1 at robot, observed / whole mesh" in text
    assert (work / "report" / "huber_vs_l1.png").exists()
    scripts = [Path(p) for p in (work / "cell_scripts.txt").read_text().splitlines()]
    assert len(scripts) == 4 and all(p.stat().st_mode & 0o100 for p in scripts)
    assert (work / "sweep.sh").stat().st_mode & 0o100
    # every run trained from the paper's exact settings, not `rnbf train`'s default preset
    import yaml

    from rnbf_cli.config import Config

    bare = Config().to_dict()
    for cell in (work / "cells").iterdir():
        cfg = yaml.safe_load((cell / cell.name / "config.yaml").read_text())
        assert cfg["train"]["warmup_iters"] == bare["train"]["warmup_iters"]
        assert cfg["loss"]["huber_per_delta"] is bare["loss"]["huber_per_delta"] is False
        assert cfg["sampling"]["bound_frame_points"] == bare["sampling"]["bound_frame_points"]
    assert "--report-only" in (work / "sweep.sh").read_text().splitlines()[-1]
    rows = json.loads((work / "results.json").read_text())
    assert rows["executor"] == {"executor": "local", "jobs": 2, "threads_per_cell": 1}
    name = rows["cells"][0]["name"]
    assert (work / "report" / "runs" / name / "report.md").exists()
    # one cell's script, run on its own by bash (moved to another folder), reproduces its weights exactly
    import subprocess

    import torch

    script = next(p for p in scripts if p.stem == name)
    again = tmp_path / "again.sh"
    again.write_text(script.read_text().replace(str(work / "cells"), str(tmp_path / "again")))
    subprocess.run(["bash", str(again)], check=True)
    a = torch.load(work / "cells" / name / name / "model.pt", weights_only=False)["model"]
    b = torch.load(tmp_path / "again" / name / name / "model.pt", weights_only=False)["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)
