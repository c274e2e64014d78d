"""The fuzz test's worker (tests/test_fuzz.py runs it in its own process, so that a native crash
is caught and reported rather than taking the test run down).

    python tests/fuzz_worker.py SEED MIN_CASES DEADLINE_S WORK RESULTS.jsonl

Mutates copies of the fixture bags (ROS1, ROS2 sqlite3, ROS2 mcap), of a dataset's manifest and
pose file, and of a run's model and snapshot files, by random byte flips, zeroed blocks and
truncations; runs the command that reads each one in-process through the CLI, and appends one
JSON line per case (what was mutated, how, the exit code, the output's error lines).
"""

from __future__ import annotations

import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = ROOT / "fixtures"


def mutate(data: bytes, rng: np.random.Generator) -> tuple[bytes, str]:
    """One of: a few flipped bytes, a zeroed block, a truncation."""
    b = bytearray(data)
    kind = rng.choice(["flip", "zero", "truncate"], p=[0.5, 0.2, 0.3])
    if kind == "flip" and b:
        for pos in rng.integers(0, len(b), int(rng.integers(1, 24))):
            b[pos] ^= int(rng.integers(1, 256))
        return bytes(b), "flip"
    if kind == "zero" and b:
        start = int(rng.integers(0, len(b)))
        b[start:start + int(rng.integers(1, 4096))] = bytes(min(len(b) - start, 4096))
        return bytes(b[: len(data)]), "zero"
    return bytes(b[: int(rng.integers(0, max(len(b), 1)))]), "truncate"


def targets(work: Path, runner, app):
    """(name, the file to mutate inside a pristine copy, the copy's root, the command to run)."""
    ds, run = work / "pristine_ds", work / "pristine_run"
    runner.invoke(app, ["ingest", str(FIXTURES / "tum"), str(ds)])
    runner.invoke(app, ["train", str(ds), "--out", str(run), "--max-updates", "3", "--snapshot-every", "0.1",
                        "--set", "model.hidden_layers=2", "--set", "model.hidden_dim=16",
                        "--set", "model.concat_layer=1", "--set", "sampling.rays_per_frame=20",
                        "--set", "keyframes.test_rays=20"])
    snap = sorted((run / "snapshots").glob("*.pt"))[0].name
    return [("ros1 bag", FIXTURES / "scene.bag", "scene.bag", lambda p, o: ["ingest", str(p), str(o)]),
            ("ros2 sqlite3", FIXTURES / "scene_sqlite3", "scene_sqlite3.db3", lambda p, o: ["ingest", str(p), str(o)]),
            ("ros2 mcap", FIXTURES / "scene_mcap", "scene_mcap.mcap", lambda p, o: ["ingest", str(p), str(o)]),
            ("ros2 metadata", FIXTURES / "scene_mcap", "metadata.yaml", lambda p, o: ["info", str(p)]),
            ("manifest", ds, "manifest.json", lambda p, o: ["info", str(p), "--json"]),
            ("poses", ds, "poses.npy", lambda p, o: ["info", str(p), "--json"]),
            ("model", run, "model.pt", lambda p, o: ["export-slice", str(p), "--at", "0.5", "--resolution", "0.25",
                                                     "--out", str(o)]),
            ("snapshot", run, f"snapshots/{snap}", lambda p, o: ["export-slice", str(p), "--at", "0.5",
                                                                 "--time", "0.05", "--resolution", "0.25",
                                                                 "--out", str(o)])]


def main(seed: int, min_cases: int, deadline_s: float, work: Path, results: Path) -> None:
    from typer.testing import CliRunner

    from rnbf_cli.cli.main import app
    runner = CliRunner()
    rng = np.random.default_rng(seed)
    work.mkdir(parents=True, exist_ok=True)
    tgts = targets(work, runner, app)
    start, k = time.time(), 0
    with open(results, "a") as log:
        while k < min_cases and time.time() - start < deadline_s:
            name, src, rel, command = tgts[k % len(tgts)]
            case = work / f"case{k}"
            copy = case / src.name
            shutil.copytree(src, copy) if src.is_dir() else (case.mkdir(parents=True), shutil.copy2(src, copy))
            target = copy / rel if copy.is_dir() else copy
            data, how = mutate(target.read_bytes(), rng)
            target.write_bytes(data)
            r = runner.invoke(app, command(copy, case / "out"))
            errors = [ln for ln in r.output.splitlines() if ln.startswith("error:")]
            log.write(json.dumps({"case": k, "target": name, "mutation": how, "exit": r.exit_code,
                                  "errors": errors, "traceback": "Traceback" in r.output,
                                  "exception": None if r.exit_code in (0, 2, 3) else repr(r.exception)}) + "\n")
            log.flush()
            shutil.rmtree(case, ignore_errors=True)
            k += 1


if __name__ == "__main__":
    main(int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3]), Path(sys.argv[4]), Path(sys.argv[5]))
