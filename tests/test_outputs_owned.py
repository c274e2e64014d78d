"""Every output has one owner (rnbf_cli/output.py): no command loses a file, replaces what rnbf did
not write, deletes an input kept inside its output, runs a command nobody typed, or silently
replaces what another command is writing."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from rnbf_cli.errors import EXIT_EXISTS, EXIT_INPUT, EXIT_USAGE
from rnbf_cli.output import locked

from conftest import FIXTURES, ROOT, TINY, digest, error_line

RNBF = [sys.executable, "-m", "rnbf_cli.cli.main"]
# a cell's `rnbf train`: the smallest network, one update
CELL_TRAIN = [*TINY, "--max-updates", "1", "--preset", "bare"]


def spec_file(path: Path, datasets, train=CELL_TRAIN) -> Path:
    path.write_text(yaml.safe_dump({"datasets": [str(d) for d in datasets], "seeds": [0], "train": train}))
    return path


# -- nothing runs that nobody typed ------------------------------------------------------------------


def test_no_shell_ever_sees_a_string(tmp_path):
    """No `sh -c`, `shell=True` or `os.system` anywhere in the package: every command is an
    argument list or a script file."""
    hits = []
    for py in (ROOT / "rnbf_cli").rglob("*.py"):
        for k, line in enumerate(py.read_text().splitlines(), 1):
            if re.search(r"\bsh -c\b|shell\s*=\s*True|os\.system\(|os\.popen\(", line):
                hits.append(f"{py.relative_to(ROOT)}:{k}: {line.strip()}")
    assert not hits, hits


def test_sweep_script_keeps_a_dataset_path_with_a_semicolon_or_a_space_one_argument(cli, tmp_path, fixture_dataset):
    """sweep.sh runs each cell's script as a file: `d;touch INJECTED;` and `with space` are
    dataset names, not commands, and the cells train on them."""
    odd = [tmp_path / "d;touch INJECTED;", tmp_path / "with space"]
    for d in odd:
        shutil.copytree(fixture_dataset, d)
    spec = spec_file(tmp_path / "sp.yaml", odd)
    work = tmp_path / "w"
    cli("sweep", spec, "--work", work, "--script-only")
    text = (work / "sweep.sh").read_text()
    assert "sh -c" not in text
    r = subprocess.run(
        ["bash", str(work / "sweep.sh")], cwd=work, env=dict(os.environ, JOBS="1"), capture_output=True, text=True, timeout=600
    )
    assert r.returncode == 0, r.stderr
    assert not list(tmp_path.rglob("INJECTED")) and not (work / "INJECTED").exists()
    runs = sorted(p.parent for p in (work / "cells").glob("*/*/run.json"))
    assert len(runs) == 2
    for run in runs:
        meta = json.loads((run / "run.json").read_text())
        assert meta["status"] == "complete" and Path(meta["dataset"]) in {d.resolve() for d in odd}


def test_compare_losses_script_reports_from_absolute_paths(cli, tmp_path, fixture_dataset, monkeypatch):
    """The report line at the end of sweep.sh names every path absolutely: relative paths given
    on the command line still work when the script runs from its own folder."""
    shutil.copytree(fixture_dataset, tmp_path / "ds")
    shutil.copy(FIXTURES / "scene_mesh.ply", tmp_path / "mesh.ply")
    monkeypatch.chdir(tmp_path)
    cli(
        "compare-losses",
        "ds",
        "--gt",
        "mesh.ply",
        "--work",
        "w",
        "--seeds",
        "0",
        "--deltas",
        "0.05",
        "--floor",
        "off",
        "--script-only",
    )
    import shlex

    argv = shlex.split((tmp_path / "w" / "sweep.sh").read_text().splitlines()[-1])
    assert argv[:3] == RNBF and argv[3] == "compare-losses" and "--report-only" in argv
    for flag, name in (("--gt", "mesh.ply"), ("--work", "w"), ("--report", "w/report")):
        assert argv[argv.index(flag) + 1] == str(tmp_path / name)
    assert argv[4] == str(tmp_path / "ds")


def test_a_scenario_name_is_a_safe_folder_name(cli, tmp_path):
    """A scenario named ../../victim would put its trials outside --out; it is refused, and
    what lies there is left alone."""
    victim = tmp_path / "victim" / "nominal-s0"
    victim.mkdir(parents=True)
    (victim / "keep.txt").write_text("mine")
    sc = yaml.safe_load((ROOT / "scenarios" / "box.yaml").read_text()) | {"name": "../../victim"}
    (tmp_path / "a" / "b").mkdir(parents=True)
    path = tmp_path / "a" / "b" / "sc.yaml"
    path.write_text(yaml.safe_dump(sc))
    line = error_line(cli("simulate", path, "--out", tmp_path / "a" / "b" / "sim", "--method", "nominal", expect=EXIT_USAGE))
    assert "'../../victim' is not a safe folder name" in line and str(path) in line
    assert (victim / "keep.txt").read_text() == "mine"


def test_simulate_force_never_deletes_a_scenario_or_a_mesh_kept_in_the_folder(cli, tmp_path):
    sim = tmp_path / "sim"
    sim.mkdir()
    (sim / ".rnbf-sim").touch()  # an rnbf simulation folder
    shutil.copy(FIXTURES / "scene_mesh.ply", sim / "room.ply")
    sc = yaml.safe_load((ROOT / "scenarios" / "box.yaml").read_text())
    (sim / "box.yaml").write_text(yaml.safe_dump(sc))
    before = digest(sim)
    line = error_line(cli("simulate", sim / "box.yaml", "--out", sim, "--force", "--method", "nominal", expect=EXIT_USAGE))
    assert "input" in line and "box.yaml" in line
    meshed = sc | {"scene": str(sim / "room.ply"), "name": "room"}
    (tmp_path / "room.yaml").write_text(yaml.safe_dump(meshed))
    line = error_line(cli("simulate", tmp_path / "room.yaml", "--out", sim, "--force", "--method", "nominal", expect=EXIT_USAGE))
    assert "input" in line and "room.ply" in line
    assert digest(sim) == before


# -- nothing is replaced that rnbf did not write ------------------------------------------------------


def test_sweep_takes_only_an_empty_folder_or_its_own(cli, tmp_path, fixture_dataset):
    """A --work folder of the user's (its report.md, results.json, sweep.sh) is refused; a
    dataset or spec kept in the work folder is an input, never a cell to clear."""
    mine = tmp_path / "mine"
    mine.mkdir()
    for name in ("report.md", "results.json", "sweep.sh"):
        (mine / name).write_text("the user's")
    spec = spec_file(tmp_path / "sp.yaml", [fixture_dataset])
    before = digest(mine)
    line = error_line(cli("sweep", spec, "--work", mine, "--script-only", expect=EXIT_EXISTS))
    assert "not an rnbf sweep folder" in line
    assert digest(mine) == before
    work = tmp_path / "w"
    kept = work / "cells" / "kept"
    shutil.copytree(fixture_dataset, kept)
    (work / ".rnbf-sweep").touch()
    before = digest(kept)
    line = error_line(cli("sweep", spec_file(tmp_path / "sp2.yaml", [kept]), "--work", work, expect=EXIT_USAGE))
    assert "input" in line
    assert digest(kept) == before
    # a work folder an earlier rnbf wrote before the marker (its cells hold the runner's records) resumes
    earlier = tmp_path / "earlier"
    (earlier / "cells" / "c").mkdir(parents=True)
    (earlier / "cells" / "c" / "cell.json").write_text("{}")
    cli("sweep", spec, "--work", earlier, "--script-only")
    assert (earlier / ".rnbf-sweep").is_file()


def test_a_cell_never_clears_a_folder_it_did_not_write(tmp_path):
    from rnbf_cli.errors import OutputExistsError
    from rnbf_cli.sweep.cell import Cell, run_cell

    folder = tmp_path / "cells" / "c"
    folder.mkdir(parents=True)
    (folder / "thesis.tex").write_text("mine")
    with pytest.raises(OutputExistsError, match="not an rnbf sweep cell"):
        run_cell(Cell("c", folder, (("--version",),), "x.json"), 1)
    assert (folder / "thesis.tex").read_text() == "mine"


def test_dump_config_writes_what_train_trains_and_replaces_only_a_config(cli, tmp_path, fixture_dataset):
    ply = tmp_path / "scan.ply"
    ply.write_bytes((FIXTURES / "scene_mesh.ply").read_bytes())
    before = ply.read_bytes()
    error_line(cli("dump-config", ply, expect=EXIT_EXISTS))
    line = error_line(cli("dump-config", ply, "--force", expect=EXIT_EXISTS))
    assert "not an rnbf config file" in line and ply.read_bytes() == before
    mine = tmp_path / "my.yaml"
    cli("dump-config", mine)
    error_line(cli("dump-config", mine, expect=EXIT_EXISTS))
    cli("dump-config", mine, "--force")
    fast = tmp_path / "fast.yaml"
    cli("dump-config", fast, "--preset", "fast")
    assert yaml.safe_load(fast.read_text())["model"]["encoding"] == "grid"
    # the README's recipe: dump-config, then train --config, trains the same settings as train alone
    cli("train", fixture_dataset, "--out", tmp_path / "a", "--max-updates", 1)
    cli("train", fixture_dataset, "--out", tmp_path / "b", "--max-updates", 1, "--config", mine)
    assert (tmp_path / "a" / "config.yaml").read_text() == (tmp_path / "b" / "config.yaml").read_text()
    from rnbf_cli.presets import DEFAULT_PRESET

    assert json.loads((tmp_path / "a" / "run.json").read_text())["preset"] == DEFAULT_PRESET


def test_eval_takes_only_an_empty_folder_or_its_own_report(cli, tmp_path, trained_fixture_run):
    mine = tmp_path / "notes"
    mine.mkdir()
    (mine / "report.md").write_text("the user's")
    gt = FIXTURES / "scene_mesh.ply"
    for force in ([], ["--force"]):
        error_line(cli("eval", trained_fixture_run, "--gt", gt, "--out", mine, *force, expect=EXIT_EXISTS))
    assert (mine / "report.md").read_text() == "the user's"
    other = tmp_path / "other_run"
    shutil.copytree(trained_fixture_run, other)
    before = digest(other)
    line = error_line(cli("eval", trained_fixture_run, "--gt", gt, "--out", other, "--force", expect=EXIT_EXISTS))
    assert "not an rnbf evaluation report" in line and digest(other) == before


def test_force_never_deletes_an_input_kept_inside_the_output(cli, tmp_path, fixture_dataset, trained_fixture_run):
    ds = tmp_path / "ds"
    shutil.copytree(fixture_dataset, ds)
    (ds / "ext.txt").write_text("1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")
    before = digest(ds)
    line = error_line(cli("ingest", FIXTURES / "tum", ds, "--force", "--extrinsic", ds / "ext.txt", expect=EXIT_USAGE))
    assert "ext.txt" in line and digest(ds) == before
    (ds / "noise.yaml").write_text("axial: quadratic\nc: 0.003\n")
    before = digest(ds)
    line = error_line(
        cli(
            "render",
            FIXTURES / "scene_mesh.ply",
            ds,
            "--poses",
            FIXTURES / "tum" / "groundtruth.txt",
            "--intrinsics",
            "60 60 39.5 29.5 80 60",
            "--first",
            2,
            "--noise",
            ds / "noise.yaml",
            "--force",
            expect=EXIT_USAGE,
        )
    )
    assert "noise.yaml" in line and digest(ds) == before
    check = tmp_path / "check"
    check.mkdir()
    (check / "cbf_check.json").write_text("{}")  # an earlier cbf-check report
    shutil.copy(FIXTURES / "scene_mesh.ply", check / "mesh.ply")
    before = digest(check)
    line = error_line(
        cli("cbf-check", trained_fixture_run, "--out", check, "--gt", check / "mesh.ply", "--force", expect=EXIT_USAGE)
    )
    assert "mesh.ply" in line and digest(check) == before
    run = tmp_path / "run"
    shutil.copytree(trained_fixture_run, run)
    before = digest(run)
    line = error_line(cli("train", fixture_dataset, "--config", run / "config.yaml", "--out", run, "--force", expect=EXIT_USAGE))
    assert "config.yaml" in line and digest(run) == before


# -- one writer at a time; nothing left aside ---------------------------------------------------------


def test_a_path_being_written_is_refused_to_a_second_command(cli, tmp_path, fixture_dataset, trained_fixture_run):
    for args, out in (
        (("ingest", FIXTURES / "tum"), tmp_path / "ds"),
        (("cbf-check", trained_fixture_run, "--field", "final", "--out"), tmp_path / "check"),
        (("export-mesh", trained_fixture_run, "--resolution", "0.1", "--out"), tmp_path / "mesh.ply"),
        (("train", fixture_dataset, *TINY, "--max-updates", "1", "--out"), tmp_path / "run"),
    ):
        with locked(out):
            line = error_line(cli(*args, out, expect=EXIT_EXISTS))
        assert "another rnbf command is writing it" in line and str(out) in line
        assert not out.exists()


def test_two_ingests_into_one_path_at_once_one_wins_the_other_says_so(tmp_path):
    out = tmp_path / "ds"
    procs = [
        subprocess.Popen(
            [*RNBF, "ingest", str(FIXTURES / "tum"), str(out)],
            cwd=ROOT,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        for _ in range(2)
    ]
    codes = sorted(p.wait(timeout=300) for p in procs)
    errs = [p.stderr.read() for p in procs]
    assert codes == [0, EXIT_EXISTS], errs
    assert (out / "manifest.json").exists()


def test_what_a_killed_command_left_aside_is_removed_by_the_next(cli, tmp_path):
    out = tmp_path / "ds"
    left = tmp_path / ".ds.k1ll3d.partial"  # as a SIGKILLed ingest leaves its half-built folder
    (left / "depth").mkdir(parents=True)
    (left / "depth" / "000000.png").write_bytes(b"x" * 1000)
    cli("ingest", FIXTURES / "tum", out)
    assert not left.exists() and (out / "manifest.json").exists()
    assert not list(tmp_path.glob(".ds.*"))


def test_a_symlinked_output_is_refused_by_its_name(cli, tmp_path, fixture_dataset):
    link = tmp_path / "link"
    link.symlink_to(fixture_dataset, target_is_directory=True)
    line = error_line(cli("ingest", FIXTURES / "tum", link, "--force", expect=EXIT_EXISTS))
    assert str(link) in line and "a file" not in line


def test_a_complete_run_without_its_model_asks_for_a_new_run_not_a_resume(cli, tmp_path, trained_fixture_run):
    run = tmp_path / "run"
    shutil.copytree(trained_fixture_run, run)
    (run / "model.pt").unlink()
    line = error_line(cli("export-mesh", run, expect=EXIT_INPUT))
    assert "--force" in line and "--resume" not in line
