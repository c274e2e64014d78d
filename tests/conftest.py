"""Shared test fixtures: paths to the shipped fixtures and the shared real data, and a CLI runner."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = ROOT / "fixtures"
SHARED = ROOT.parent / "shared"
DATA = SHARED / "data"


def shared_data(name: str) -> Path:
    """A folder of ../shared/data; skip only when ../shared is absent entirely, else fail loudly."""
    if not SHARED.exists():
        pytest.skip("../shared is not present (checkout outside the workplace)")
    path = DATA / name
    assert path.exists(), f"{path} is missing from ../shared/data"
    return path


@pytest.fixture(scope="session")
def fixture_info() -> dict:
    return json.loads((FIXTURES / "fixture.json").read_text())


@pytest.fixture(scope="session")
def rendered_frames():
    """The fixture's frames as rendered (the source truth the formats were written from)."""
    from rnbf_cli.fixtures.generate import render_frames
    from rnbf_cli.fixtures.scene import SceneSpec
    return render_frames(SceneSpec())


class Cli:
    def __init__(self):
        from rnbf_cli.cli.main import app
        self.app = app
        self.runner = CliRunner()

    def __call__(self, *args, expect: int | None = 0):
        result = self.runner.invoke(self.app, [str(a) for a in args])
        if expect is not None:
            assert result.exit_code == expect, (
                f"exit {result.exit_code} != {expect}\nstdout+stderr:\n{result.output}\n"
                f"exception: {result.exception!r}")
        return result


@pytest.fixture(scope="session")
def cli() -> Cli:
    return Cli()


def error_line(result) -> str:
    """The single error line a failed command printed (and proof it printed no traceback)."""
    text = result.output
    assert "Traceback" not in text, text
    lines = [l for l in text.splitlines() if l.startswith("error:")]
    assert len(lines) == 1, text
    return lines[0]


@pytest.fixture(scope="session")
def fixture_dataset(tmp_path_factory, cli) -> Path:
    """The TUM fixture ingested once for the session."""
    out = tmp_path_factory.mktemp("ds") / "fixture"
    cli("ingest", FIXTURES / "tum", out)
    return out


# The small test config: a 3 x 64 network, 150 rays per frame, every frame with iSDF's schedule,
# snapshots every second. The floor is kept (floor.method none) so the ground truth is the whole
# mesh; floor masking is scored on its own (test_trainer_quality.py). The fixture's depth is
# noise-free, so the near-surface loss is L1 here; the Huber default is checked separately
# (on clean depth its gentler slope leaves the surface 2-4 cm off; see BENCHMARKS.md). 150 rays,
# not 100: with 100 the mesh distance spread over seeds (2.1-3.1 cm) reached the 3 cm must.
TEST_CONFIG = {"model": {"hidden_layers": 3, "hidden_dim": 64, "concat_layer": 1},
               "sampling": {"rays_per_frame": 150}, "optim": {"lr": 0.0013},
               "loss": {"near_surface": "l1"}, "floor": {"method": "none"},
               "train": {"clock": "every-frame", "device": "cpu", "checkpoint_every": 1000,
                         "snapshot_every_s": 1.0}}


@pytest.fixture(scope="session")
def trained_fixture_run(fixture_dataset, tmp_path_factory):
    """The fixture trained once per session with TEST_CONFIG (about half a minute)."""
    from rnbf_cli.config import Config
    from rnbf_cli.sdf.run import train_run
    out = tmp_path_factory.mktemp("quality") / "run"
    train_run(fixture_dataset, out, Config.from_dict(TEST_CONFIG))
    return out
