"""The Python API (rnbf_cli/api.py): the README's example runs as written, on a real bag, and the
calls train with the CLI's defaults, the default preset included."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys

import yaml

from conftest import FIXTURES, ROOT, TINY


def _readme_example() -> str:
    text = (ROOT / "README.md").read_text()
    section = text[text.index("## Use from Python") :]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def test_the_readme_example_runs_as_written(tmp_path):
    shutil.copy(FIXTURES / "scene.bag", tmp_path / "rec.bag")  # the example's recording: a ROS1 bag
    r = subprocess.run([sys.executable, "-c", _readme_example()], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    updates, sdf, passed = r.stdout.split()
    run = json.loads((tmp_path / "run" / "run.json").read_text())
    assert int(updates) == run["updates"] == 40 and run["preset"] == "fast" and run["status"] == "complete"
    assert abs(float(sdf)) < 5.0 and passed in ("True", "False")
    assert (tmp_path / "run" / "cbf-check" / "cbf_check.json").exists() and (tmp_path / "run" / "snapshots").is_dir()


def test_the_api_trains_what_the_cli_trains(cli, fixture_dataset, tmp_path):
    """The same dataset, flags and seed through `rnbf_cli.train` and `rnbf train`: the same config,
    preset and weights, with the default preset."""
    import rnbf_cli

    sets = [TINY[i + 1] for i in range(0, len(TINY), 2)]
    rnbf_cli.train(fixture_dataset, tmp_path / "api", sets=sets, seed=4, max_updates=3)
    cli("train", fixture_dataset, "--out", tmp_path / "cli", *TINY, "--seed", 4, "--max-updates", 3)
    api, cmd = (yaml.safe_load((tmp_path / k / "config.yaml").read_text()) for k in ("api", "cli"))
    assert api == cmd and api["train"]["seed"] == 4 and api["train"]["warmup_iters"] == 200  # the paper preset's
    meta = [json.loads((tmp_path / k / "run.json").read_text()) for k in ("api", "cli")]
    assert meta[0]["preset"] == meta[1]["preset"] == "paper"
    import torch

    a, b = (torch.load(tmp_path / k / "model.pt", weights_only=False)["model"] for k in ("api", "cli"))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
