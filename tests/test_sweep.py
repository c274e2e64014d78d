"""The sweep runner: the same cells on a local pool and on Ray give the same table; a killed
sweep resumes with only the missing cells; a failed cell is reported and the others finish."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from rnbf_cli.errors import EXIT_CELLS_FAILED, EXIT_INPUT, EXIT_USAGE

from conftest import FIXTURES, error_line, need

# one xdist worker runs this whole module (make test's --dist loadgroup): the Ray heads and the
# sweeps' cells do not compete for ports and cores
pytestmark = pytest.mark.xdist_group("test_sweep")

TINY = {
    "model.hidden_layers": 2,
    "model.hidden_dim": 32,
    "model.concat_layer": 1,
    "sampling.rays_per_frame": 40,
    "keyframes.test_rays": 40,
    "train.rate": 5,
    "floor.method": "none",
}
RNBF = [sys.executable, "-m", "rnbf_cli.cli.main"]


def write_spec(path: Path, datasets, *, gt: bool = True, seeds=(0, 1)) -> Path:
    spec = {
        "datasets": [str(d) for d in datasets],
        "seeds": list(seeds),
        "set": TINY,
        "grid": {"loss.near_surface": ["l1", "huber"]},
    }
    if gt:
        spec |= {"gt": str(FIXTURES / "scene_mesh.ply"), "eval": ["--no-mesh", "--every", "10"]}
    path.write_text(yaml.safe_dump(spec))
    return path


def table(work: Path) -> dict:
    """Cell name -> the numbers a cell produced (everything but timings and paths)."""
    out = {}
    for c in json.loads((work / "results.json").read_text())["cells"]:
        assert c["status"] == "done", c
        r = c["result"]["runs"][0]
        out[c["name"]] = (
            r["updates"],
            r["visible"]["observed"]["l1"],
            r["visible"]["observed"]["signed"],
            r["visible"]["grad_cosine_distance"],
            r["barrier"]["value_l1"],
        )
    return out


def wait_for_port(port: int, proc: subprocess.Popen, timeout: float) -> None:
    deadline = time.time() + timeout
    while time.time() < deadline:
        assert proc.poll() is None, "ray start exited early"
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.5)
    raise AssertionError(f"the test's Ray head did not listen on port {port} within {timeout} s")


def raylets() -> set[str]:
    return set(subprocess.run(["pgrep", "-f", "raylet"], capture_output=True, text=True).stdout.split())


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow(minutes=3)
def test_local_pool_and_ray_cluster_agree_cell_for_cell(cli, fixture_dataset, tmp_path):
    need("ray")
    spec = write_spec(tmp_path / "spec.yaml", [fixture_dataset], seeds=(0,))  # two cells: L1 and Huber
    out = json.loads(cli("sweep", spec, "--work", tmp_path / "local", "--jobs", 2, "--json").stdout)
    assert out["run"] == {**out["run"], "cells": 2, "ran": 2, "failed": 0, "skipped": 0}
    local = table(tmp_path / "local")
    assert len(local) == 2 and len({v[1] for v in local.values()}) == 2  # two different runs

    ray_bin = Path(sys.executable).with_name("ray")
    port = free_port()
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0", "RAY_AUTH_MODE": "disabled"}  # loopback only
    # a one-node cluster of this test's own, on loopback, in the foreground (--block) so that
    # stopping it stops only its processes, never another Ray on this machine
    head = subprocess.Popen(
        [
            ray_bin,
            "start",
            "--head",
            "--block",
            "--node-ip-address=127.0.0.1",
            f"--port={port}",
            "--num-cpus=2",
            "--include-dashboard=false",
            "--disable-usage-stats",
        ],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        wait_for_port(port, head, timeout=120)
        r = subprocess.run(
            [
                *RNBF,
                "sweep",
                spec,
                "--work",
                tmp_path / "ray",
                "--executor",
                "ray",
                "--ray-address",
                f"127.0.0.1:{port}",
                "--cpus-per-task",
                "1",
                "--json",
            ],
            capture_output=True,
            text=True,
            timeout=300,
            env=env,
        )
        assert r.returncode == 0, r.stderr[-2000:]
    finally:
        os.killpg(head.pid, signal.SIGTERM)
        try:
            head.wait(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(head.pid, signal.SIGKILL)
        deadline = time.time() + 60
        while raylets() and time.time() < deadline:  # its processes go down with it
            time.sleep(0.5)
    assert json.loads(r.stdout)["run"]["ran"] == 2
    assert table(tmp_path / "ray") == local  # CPU runs are deterministic per seed and thread count
    described = json.loads((tmp_path / "ray" / "results.json").read_text())["executor"]
    assert described == {
        "executor": "ray",
        "address": f"127.0.0.1:{port}",
        "cpus_per_task": 1,
        "threads_per_cell": 1,
        "gpus_per_task": 0.0,
        "cluster": "joined",
        "gcs_address": described["gcs_address"],
        "cluster_cpus": described["cluster_cpus"],
    }
    assert described["cluster_cpus"] >= 1 and described["gcs_address"].endswith(f":{port}")  # the cluster Ray names
    report = (tmp_path / "ray" / "report.md").read_text()
    assert f"Ran on Ray, joined at {described['gcs_address']}" in report and "1 torch thread(s) per cell" in report


def test_a_ray_address_that_does_not_answer_is_one_line_within_30_s(fixture_dataset, tmp_path):
    """--ray-address to a closed port, and RAY_ADDRESS when no --ray-address is given: exit 2 and
    one line naming the address, never a sweep waiting at 0 of N."""
    need("ray")
    spec = write_spec(tmp_path / "spec.yaml", [fixture_dataset], gt=False, seeds=(0,))
    port = free_port()  # nothing listens there
    for flags, extra_env in (([f"--ray-address=127.0.0.1:{port}"], {}), ([], {"RAY_ADDRESS": f"127.0.0.1:{port}"})):
        start = time.time()
        r = subprocess.run(
            [*RNBF, "sweep", spec, "--work", tmp_path / "w", "--executor", "ray", *flags],
            capture_output=True,
            text=True,
            timeout=60,
            env={**os.environ, **extra_env},
        )
        assert time.time() - start < 30 and r.returncode == EXIT_USAGE, r.stderr[-2000:]
        lines = [l for l in r.stderr.splitlines() if l.startswith("error:")]
        assert len(lines) == 1 and f"127.0.0.1:{port}" in lines[0] and "Traceback" not in r.stderr


@pytest.mark.slow(minutes=1)
def test_ray_started_here_runs_on_loopback_and_shuts_down(fixture_dataset, tmp_path):
    need("ray")
    spec = write_spec(tmp_path / "spec.yaml", [fixture_dataset], gt=False, seeds=(0,))
    before = raylets()
    r = subprocess.run(
        [*RNBF, "sweep", spec, "--work", tmp_path / "w", "--executor", "ray", "--json"],
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "RAY_USAGE_STATS_ENABLED": "0"},
    )
    assert r.returncode == 0, r.stderr[-2000:]
    assert json.loads(r.stdout)["run"]["ran"] == 2
    rows = json.loads((tmp_path / "w" / "results.json").read_text())["cells"]
    assert [c["result"]["status"] for c in rows] == ["complete", "complete"]  # each cell's run.json
    assert raylets() <= before, "a Ray started by rnbf must be shut down at the end"


@pytest.mark.slow(minutes=2)
def test_a_killed_sweep_reruns_only_the_missing_cells(cli, fixture_dataset, tmp_path):
    spec = write_spec(tmp_path / "spec.yaml", [fixture_dataset], gt=False)
    work = tmp_path / "w"
    proc = subprocess.Popen(
        [*RNBF, "sweep", spec, "--work", work, "--jobs", "1"],
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.time() + 240
    while time.time() < deadline and not list(work.glob("cells/*/cell.json")):
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)  # the whole job, as a batch scheduler kills it
    proc.wait()
    done = {p.parent.name: p.read_bytes() for p in work.glob("cells/*/cell.json")}
    assert 1 <= len(done) < 4, "the sweep was to be killed mid-way"
    models = {n: (work / "cells" / n / n / "model.pt").stat().st_mtime_ns for n in done}
    out = json.loads(cli("sweep", spec, "--work", work, "--jobs", 2, "--json").stdout)
    assert out["run"]["skipped"] == len(done) and out["run"]["ran"] == 4 - len(done)
    for n, raw in done.items():  # the complete cells were not touched
        assert (work / "cells" / n / "cell.json").read_bytes() == raw
        assert (work / "cells" / n / n / "model.pt").stat().st_mtime_ns == models[n]
    rows = json.loads((work / "results.json").read_text())["cells"]
    assert [c["status"] for c in rows] == ["done"] * 4
    again = json.loads(cli("sweep", spec, "--work", work, "--json").stdout)
    assert again["run"]["skipped"] == 4 and again["run"]["ran"] == 0
    moved = tmp_path / "moved"  # a work folder moved elsewhere stays complete, its logs named where they are
    work.rename(moved)
    after = json.loads(cli("sweep", spec, "--work", moved, "--json").stdout)
    assert after["run"]["skipped"] == 4 and after["run"]["ran"] == 0
    logs = [Path(c["log"]) for c in json.loads((moved / "results.json").read_text())["cells"]]
    assert all(p.is_relative_to(moved) and p.exists() for p in logs)


def test_a_failed_cell_is_reported_and_the_others_finish(cli, fixture_dataset, tmp_path):
    bad = tmp_path / "bad"
    shutil.copytree(fixture_dataset, bad)
    (bad / "poses.npy").write_bytes(b"\x93NUMPY garbage" * 10)
    spec = write_spec(tmp_path / "spec.yaml", [fixture_dataset, bad], gt=False, seeds=(0,))
    line = error_line(cli("sweep", spec, "--work", tmp_path / "w", "--jobs", 2, expect=EXIT_CELLS_FAILED))
    assert "2 of 4 sweep cells failed" in line and "bad__" in line and "log.txt" in line
    rows = {c["name"]: c for c in json.loads((tmp_path / "w" / "results.json").read_text())["cells"]}
    assert sorted(c["status"] for c in rows.values()) == ["done", "done", "failed", "failed"]
    failed = [c for c in rows.values() if c["status"] == "failed"]
    assert all(c["exit_code"] == 3 and str(bad) in c["error"] and Path(c["log"]).exists() for c in failed)
    report = (tmp_path / "w" / "report.md").read_text()
    assert report.count("| done |") == 2 and "failed (exit 3)" in report
    # where the cells ran and how many torch threads each had: CPU results depend on it
    assert "Ran on the local pool, 2 at a time; 1 torch thread(s) per cell." in report


@pytest.mark.parametrize(
    "text, words",
    [
        ("datasets: [DS]\ngrid: {loss.near_surface: [l1, hubr]}\n", "loss.near_surface"),
        ("datasets: [DS]\ngrid: {model.no_such_key: [1]}\n", "unknown config key"),
        ("datasets: [DS]\nseeds: [zero]\n", "seeds must be integers"),
        ("datasets: [DS]\ncolours: red\n", "unknown key 'colours'"),
        ("[a, b]\n", "a sweep spec is a mapping"),
        ("datasets: [DS\n", "cannot read the sweep spec"),
    ],
)
def test_a_bad_spec_is_one_line_and_exit_2(cli, fixture_dataset, tmp_path, text, words):
    spec = tmp_path / "spec.yaml"
    spec.write_text(text.replace("DS", str(fixture_dataset)))
    line = error_line(cli("sweep", spec, "--work", tmp_path / "w", expect=EXIT_USAGE))
    assert str(spec) in line and words in line


def test_a_missing_dataset_is_exit_3_in_sweep_and_compare_losses_as_in_train(cli, tmp_path):
    """A dataset that is not there is bad input (exit 3) in every command that takes one."""
    spec = tmp_path / "spec.yaml"
    spec.write_text("datasets: [nowhere]\n")
    line = error_line(cli("sweep", spec, "--work", tmp_path / "w", expect=EXIT_INPUT))
    assert str(spec) in line and "nowhere is not an rnbf dataset" in line
    line = error_line(
        cli(
            "compare-losses",
            tmp_path / "nowhere",
            "--gt",
            FIXTURES / "scene_mesh.ply",
            "--work",
            tmp_path / "w2",
            expect=EXIT_INPUT,
        )
    )
    assert "nowhere: not an rnbf dataset" in line
    line = error_line(cli("train", tmp_path / "nowhere", "--out", tmp_path / "run", expect=EXIT_INPUT))
    assert "nowhere" in line


def test_unknown_executor_and_missing_ray_are_usage_errors(cli, fixture_dataset, tmp_path, monkeypatch):
    spec = write_spec(tmp_path / "spec.yaml", [fixture_dataset], gt=False)
    assert "--executor must be one of local, ray" in error_line(cli("sweep", spec, "--executor", "slurm", expect=EXIT_USAGE))
    assert "--jobs must be >= 1" in error_line(cli("sweep", spec, "--jobs", 0, expect=EXIT_USAGE))
    monkeypatch.setitem(sys.modules, "ray", None)  # as if the extra were not installed
    line = error_line(cli("sweep", spec, "--work", tmp_path / "w", "--executor", "ray", expect=EXIT_USAGE))
    assert "pip install 'rnbf[ray]'" in line
    assert not (tmp_path / "w" / "cells").exists()


def test_a_record_from_before_the_placeholder_fingerprint_survives_a_move(tmp_path):
    """cell.json files written before `{cell}` hashed the commands with absolute paths; the log
    they name tells where they ran, so a moved folder of them is still complete."""
    import hashlib

    from rnbf_cli.sweep.cell import CELL_JSON, Cell

    def cell(folder: Path, seed: str = "0") -> Cell:
        return Cell("a", folder, (("train", "data", "--out", str(folder / "run"), "--seed", seed),), "run/run.json")

    old = cell(tmp_path / "w" / "cells" / "a")
    old.folder.mkdir(parents=True)
    digest = hashlib.sha256(json.dumps([list(s) for s in old.steps]).encode()).hexdigest()[:16]
    (old.folder / CELL_JSON).write_text(json.dumps({"status": "done", "fingerprint": digest, "log": str(old.folder / "log.txt")}))
    assert old.is_done()
    (tmp_path / "w").rename(tmp_path / "moved")
    here = tmp_path / "moved" / "cells" / "a"
    assert cell(here).is_done() and cell(here).status()["log"] == str(here / "log.txt")
    assert not cell(here, seed="1").is_done()  # other commands: not complete
