"""The fuzz test's worker (tests/test_fuzz.py runs it in its own process, so that a native crash
is caught and reported rather than taking the test run down).

    python tests/fuzz_worker.py SEED MIN_CASES DEADLINE_S WORK RESULTS.jsonl

Mutates copies of the fixture bags (ROS1, ROS2 sqlite3, ROS2 mcap), of image folders (TUM's lists
and trajectory, 7-Scenes' poses and camera), of a dataset's manifest and pose file, of a run's model
and snapshot files, of a scenario, a sweep spec, a training config and a noise model, by random
byte flips, zeroed blocks and truncations; runs the command that reads each one in-process through
the CLI, and appends one JSON line per case (what was mutated, how, the exit code, the output's
error lines).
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
        b[start : start + int(rng.integers(1, 4096))] = bytes(min(len(b) - start, 4096))
        return bytes(b[: len(data)]), "zero"
    return bytes(b[: int(rng.integers(0, max(len(b), 1)))]), "truncate"


TINY = [
    "--set",
    "model.hidden_layers=2",
    "--set",
    "model.hidden_dim=16",
    "--set",
    "model.concat_layer=1",
    "--set",
    "sampling.rays_per_frame=20",
    "--set",
    "keyframes.test_rays=20",
]


def pristine_files(work: Path, runner, app) -> dict[str, Path]:
    """The small text inputs, each in a folder of its own: a scenario (a short box run), a sweep
    spec over the pristine dataset, a training config, a noise model, a 7-Scenes subset."""
    import yaml

    out = {}
    sc = yaml.safe_load((ROOT / "scenarios" / "box.yaml").read_text()) | {"timeout_s": 1.0, "wait_s": 0.0}
    out["scenario"] = work / "pristine_scenario"
    out["scenario"].mkdir()
    (out["scenario"] / "box.yaml").write_text(yaml.safe_dump(sc))
    out["spec"] = work / "pristine_spec"
    out["spec"].mkdir()
    (out["spec"] / "spec.yaml").write_text(
        yaml.safe_dump(
            {
                "datasets": [str(work / "pristine_ds")],
                "seeds": [0, 1],
                "grid": {"loss.near_surface": ["l1", "huber"]},
                "set": {"train.rate": 5},
                "train": ["--max-updates", "1"],
            }
        )
    )
    out["config"] = work / "pristine_config"
    runner.invoke(app, ["dump-config", str(out["config"] / "config.yaml"), "--preset", "bare"])
    out["noise"] = work / "pristine_noise"
    out["noise"].mkdir()
    (out["noise"] / "noise.yaml").write_text(
        "axial: quadratic\nc: 0.004\nlateral_px: 0.5\ndropout: 0.01\nquantisation: mm\nmax_depth: 8.0\n"
    )
    kitchen = ROOT.parent / "shared" / "data" / "7scenes-redkitchen"
    if kitchen.exists():
        out["kitchen"] = work / "pristine_kitchen"
        (out["kitchen"] / "frames").mkdir(parents=True)
        shutil.copy(kitchen / "camera-intrinsics.txt", out["kitchen"])
        for n in (0, 5, 10):
            for p in (kitchen / "frames").glob(f"frame-{n:06d}.*"):
                shutil.copy(p, out["kitchen"] / "frames")
    return out


ODD_VALUES = ["nan", "-1", "0", "1e9", "-inf", "true", "[]", "{}", "''", "x", "1e-3", "null", "96.5", "..", "/"]


def mutate_text(data: bytes, rng: np.random.Generator) -> tuple[bytes, str]:
    """A change a person could type: a number or word replaced by an odd value, a line dropped or
    repeated, two lines swapped. Bytes flips leave most text unreadable; these reach the checks."""
    import re

    lines = data.decode(errors="replace").splitlines()
    if not lines:
        return data, "text-none"
    kind = rng.choice(["value", "drop", "repeat", "swap"], p=[0.6, 0.15, 0.15, 0.1])
    k = int(rng.integers(0, len(lines)))
    if kind == "value":
        tokens = list(re.finditer(r"[-+]?\d+\.?\d*(?:e[-+]?\d+)?|[A-Za-z_]+", lines[k]))
        if tokens:
            t = tokens[int(rng.integers(0, len(tokens)))]
            lines[k] = lines[k][: t.start()] + str(rng.choice(ODD_VALUES)) + lines[k][t.end() :]
    elif kind == "drop":
        del lines[k]
    elif kind == "repeat":
        lines.insert(k, lines[k])
    else:
        j = int(rng.integers(0, len(lines)))
        lines[k], lines[j] = lines[j], lines[k]
    return ("\n".join(lines) + "\n").encode(), f"text-{kind}"


def targets(work: Path, runner, app):
    """(name, the file to mutate inside a pristine copy, the copy's root, the command to run)."""
    ds, run = work / "pristine_ds", work / "pristine_run"
    runner.invoke(app, ["ingest", str(FIXTURES / "tum"), str(ds)])
    runner.invoke(app, ["train", str(ds), "--out", str(run), "--max-updates", "3", "--snapshot-every", "0.1", *TINY])
    snap = sorted((run / "snapshots").glob("*.pt"))[0].name
    files = pristine_files(work, runner, app)

    def ingest(p, o):
        return ["ingest", str(p), str(o)]

    more = [
        ("tum depth list", FIXTURES / "tum", "depth.txt", ingest),
        ("tum trajectory", FIXTURES / "tum", "groundtruth.txt", ingest),
        ("tum intrinsics", FIXTURES / "tum", "intrinsics.txt", ingest),
        (
            "scenario",
            files["scenario"],
            "box.yaml",
            lambda p, o: ["simulate-trial", str(p / "box.yaml"), "--method", "nominal", "--out", str(o)],
        ),
        (
            "sweep spec",
            files["spec"],
            "spec.yaml",
            lambda p, o: ["sweep", str(p / "spec.yaml"), "--work", str(o), "--script-only"],
        ),
        (
            "config",
            files["config"],
            "config.yaml",
            lambda p, o: ["train", str(ds), "--out", str(o), "--config", str(p / "config.yaml"), *TINY, "--max-updates", "1"],
        ),
        (
            "noise model",
            files["noise"],
            "noise.yaml",
            lambda p, o: [
                "render",
                str(FIXTURES / "scene_mesh.ply"),
                str(o),
                "--poses",
                str(FIXTURES / "tum" / "groundtruth.txt"),
                "--intrinsics",
                "40 40 19.5 14.5 40 30",
                "--first",
                "2",
                "--noise",
                str(p / "noise.yaml"),
            ],
        ),
    ]
    if "kitchen" in files:
        more += [
            ("7-scenes pose", files["kitchen"], "frames/frame-000005.pose.txt", ingest),
            ("7-scenes camera", files["kitchen"], "camera-intrinsics.txt", ingest),
        ]
    return more + [
        ("ros1 bag", FIXTURES / "scene.bag", "scene.bag", lambda p, o: ["ingest", str(p), str(o)]),
        ("ros2 sqlite3", FIXTURES / "scene_sqlite3", "scene_sqlite3.db3", lambda p, o: ["ingest", str(p), str(o)]),
        ("ros2 mcap", FIXTURES / "scene_mcap", "scene_mcap.mcap", lambda p, o: ["ingest", str(p), str(o)]),
        ("ros2 metadata", FIXTURES / "scene_mcap", "metadata.yaml", lambda p, o: ["info", str(p)]),
        ("manifest", ds, "manifest.json", lambda p, o: ["info", str(p), "--json"]),
        ("poses", ds, "poses.npy", lambda p, o: ["info", str(p), "--json"]),
        ("model", run, "model.pt", lambda p, o: ["export-slice", str(p), "--at", "0.5", "--resolution", "0.25", "--out", str(o)]),
        (
            "snapshot",
            run,
            f"snapshots/{snap}",
            lambda p, o: ["export-slice", str(p), "--at", "0.5", "--time", "0.05", "--resolution", "0.25", "--out", str(o)],
        ),
    ]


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
            text = target.suffix in (".yaml", ".txt", ".json") and rng.random() < 0.5
            data, how = (mutate_text if text else mutate)(target.read_bytes(), rng)
            target.write_bytes(data)
            r = runner.invoke(app, command(copy, case / "out"))
            errors = [ln for ln in r.output.splitlines() if ln.startswith("error:")]
            log.write(
                json.dumps(
                    {
                        "case": k,
                        "target": name,
                        "mutation": how,
                        "exit": r.exit_code,
                        "errors": errors,
                        "traceback": "Traceback" in r.output,
                        "exception": None if r.exit_code in (0, 2, 3) else repr(r.exception),
                    }
                )
                + "\n"
            )
            log.flush()
            shutil.rmtree(case, ignore_errors=True)
            k += 1


if __name__ == "__main__":
    main(int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3]), Path(sys.argv[4]), Path(sys.argv[5]))
