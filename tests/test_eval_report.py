"""`rnbf eval` on the trained fixture run: the report's figures and files, and a mesh in another frame."""

from __future__ import annotations

import json

from rnbf_cli.errors import EXIT_EXISTS, EXIT_INPUT

from conftest import FIXTURES, error_line

# Not in test_eval_pipeline.py's xdist group: a worker that runs that module whole would wait there
# for the trained run another worker builds (92 s of a 10-minute suite on a 2-core AMD EPYC).


def test_eval_report_on_a_trained_run(cli, trained_fixture_run, tmp_path):
    out = tmp_path / "report"
    r = json.loads(
        cli("eval", trained_fixture_run, "--gt", FIXTURES / "scene_mesh.ply", "--out", out, "--over-time", "--json").stdout
    )
    run = r["runs"][0]
    assert run["visible"]["observed"]["l1"] < 0.05 and run["visible"]["whole_mesh"]["l1"] < 0.06
    assert 0 <= run["visible"]["grad_cosine_distance"] < 0.3
    # the same points split by the sixth of the sequence that saw them: all of them, in six parts
    sixths = run["visible"]["observed_by_sixth"]
    assert [p["part"] for p in sixths] == list(range(6)) and sum(p["n"] for p in sixths) == run["visible"]["observed"]["n"]
    assert abs(sum(p["n"] * p["l1"] for p in sixths) / run["visible"]["observed"]["n"] - run["visible"]["observed"]["l1"]) < 1e-9
    assert run["mesh"]["f_score"] > 0.6
    barrier = run["barrier"]
    assert barrier["positions"] == 40 and barrier["value_l1"] < 0.1
    # against the surfaces the frames saw: the field's own error where the robot is
    assert barrier["observed"]["value_l1"] < 0.1 and barrier["observed"]["gradient_angle_deg"] < 45
    assert len(run["over_time"]) >= 3
    assert run["over_time"][-1]["l1"] <= run["over_time"][0]["l1"]  # it learns as frames arrive
    for name in ("metrics.json", "report.md", "error_by_distance.png", "error_over_time.png"):
        assert (out / name).exists(), name
    report = (out / "report.md").read_text()
    assert "visible L1, observed" in report and "barrier L1 at robot, observed / whole mesh" in report

    # --force over it with another set of runs: the earlier report's own files do not outlive it,
    # and a file the user put in it is never deleted with it
    assert (out / f"error_map_0_{trained_fixture_run.name}.png").exists()
    (out / "notes.txt").write_text("mine")
    line = error_line(
        cli(
            "eval",
            trained_fixture_run,
            "--gt",
            FIXTURES / "scene_mesh.ply",
            "--out",
            out,
            "--no-mesh",
            "--force",
            expect=EXIT_EXISTS,
        )
    )
    assert "notes.txt: not written by rnbf" in line and (out / "notes.txt").read_text() == "mine"
    (out / "notes.txt").unlink()
    cli(
        "eval",
        trained_fixture_run,
        trained_fixture_run,
        "--gt",
        FIXTURES / "scene_mesh.ply",
        "--out",
        out,
        "--no-mesh",
        "--force",
    )
    assert not (out / "error_over_time.png").exists()  # this one was not asked --over-time
    assert sorted(p.name for p in out.glob("error_map_*.png")) == [
        f"error_map_{k}_{trained_fixture_run.name}.png" for k in (0, 1)
    ]
    assert len(json.loads((out / "metrics.json").read_text())["runs"]) == 2


def test_eval_refuses_a_mesh_in_another_frame(cli, trained_fixture_run, tmp_path):
    import open3d as o3d

    m = o3d.io.read_triangle_mesh(str(FIXTURES / "scene_mesh.ply"))
    m.translate((1.5, 0.0, 0.7))
    o3d.io.write_triangle_mesh(str(tmp_path / "moved.ply"), m)
    line = error_line(
        cli("eval", trained_fixture_run, "--gt", tmp_path / "moved.ply", "--out", tmp_path / "r", expect=EXIT_INPUT)
    )
    assert "another frame" in line
