"""Shared test fixtures: paths to the shipped fixtures and the shared real data, and a CLI runner."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from typer.testing import CliRunner

from rnbf_cli.fixtures.configs import FIXTURE_CONFIG
from rnbf_cli.process import configure_process

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = ROOT / "fixtures"
SHARED = ROOT.parent / "shared"
DATA = SHARED / "data"

if os.environ.get("PYTEST_XDIST_WORKER"):
    # Under `pytest -n K` (make test), K workers share the cores: one torch thread each, here and
    # in the commands the tests start, so the workers do not oversubscribe the machine.
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("MKL_NUM_THREADS", "1")
configure_process()  # as the CLI's main() does, before the tests import torch


def need(module: str):
    """An optional extra's module for its tests: skipped without the extra, except under
    `make test`, which installs the extras and sets RNBF_REQUIRE_EXTRAS so a missing one fails."""
    if os.environ.get("RNBF_REQUIRE_EXTRAS"):
        return __import__(module)
    return pytest.importorskip(module)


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
                f"exit {result.exit_code} != {expect}\nstdout+stderr:\n{result.output}\nexception: {result.exception!r}"
            )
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


# The smallest network and sampling, for tests that only need a run to exist (CLI flags).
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
    "--set",
    "keyframes.render_samples=8",
    "--set",
    "model.embed_freqs=2",
]


def digest(folder: Path) -> str:
    """A hash of every file under `folder` (names and bytes): equal before and after means intact."""
    import hashlib

    h = hashlib.sha256()
    for p in sorted(Path(folder).rglob("*")):
        if p.is_file():
            h.update(str(p.relative_to(folder)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()


def built_once(tmp_path_factory, name: str, build) -> Path:
    """`build(path)` run once per test session, also across xdist workers: the first worker to ask
    builds under a lock in the session's shared temp folder; the others wait and reuse it."""
    from filelock import FileLock

    base = tmp_path_factory.getbasetemp()
    root = base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base  # popen-gwN's parent: the test run's
    path, done = root / name, root / f"{name}.done"
    with FileLock(str(root / f"{name}.lock")):
        if not done.exists():
            build(path)
            done.touch()
    return path


@pytest.fixture(scope="session")
def fixture_dataset(tmp_path_factory, cli) -> Path:
    """The TUM fixture ingested once for the session."""
    return built_once(tmp_path_factory, "fixture_ds", lambda out: cli("ingest", FIXTURES / "tum", out))


# The small test config (rnbf_cli/fixtures/configs.py says why each value).
TEST_CONFIG = FIXTURE_CONFIG


@pytest.fixture(scope="session")
def trained_fixture_run(fixture_dataset, tmp_path_factory):
    """The fixture trained once per session with TEST_CONFIG (half a minute on a Xeon, 4-6 minutes on
    a 2-core AMD EPYC), across xdist workers too."""
    from rnbf_cli.config import Config
    from rnbf_cli.sdf.run import train_run

    return built_once(tmp_path_factory, "fixture_run", lambda out: train_run(fixture_dataset, out, Config.from_dict(TEST_CONFIG)))


def pytest_collection_modifyitems(items):
    """The slow tests first, longest first (their marker's minutes: under load on a 2-core AMD EPYC),
    so that under xdist they start at once on separate workers and the short ones fill in around
    them (a long test collected last would run alone at the end).
    Before them, one test that needs the trained fixture run: its worker trains it while the others
    run slow tests, instead of a worker waiting on the lock later."""
    first = next(
        (i for i in items if "trained_fixture_run" in i.fixturenames and i.get_closest_marker("xdist_group") is None), None
    )
    groups: dict[str, list] = {}
    for item in items:
        if (g := item.get_closest_marker("xdist_group")) is not None:
            groups.setdefault(g.args[0], []).append(item)
    for name, members in groups.items():  # a group is sent whole, at the place of its first test
        if any(i.get_closest_marker("slow") for i in members) and any("trained_fixture_run" in i.fixturenames for i in members):
            raise pytest.UsageError(
                f"xdist group {name}: a slow test sends it early, and its tests of the "
                "trained fixture run would wait for another worker to train it"
            )

    def order(item):
        slow = item.get_closest_marker("slow")
        return (0, 0) if item is first else (1, -slow.kwargs.get("minutes", 1)) if slow else (2, 0)

    items.sort(key=order)
