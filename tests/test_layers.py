"""The import contract (scripts/check_layers.py, run by `make lint`): it holds on the package, and
it catches a layer violation and an import cycle, function-local imports included."""

from __future__ import annotations

import shutil
import subprocess
import sys

from conftest import ROOT

CHECK = ROOT / "scripts" / "check_layers.py"


def _check(package) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(CHECK), str(package)], capture_output=True, text=True, timeout=120)


def test_the_package_keeps_its_layers_and_has_no_import_cycle():
    r = _check(ROOT / "rnbf_cli")
    assert r.returncode == 0 and r.stdout == "", r.stdout


def test_a_reader_importing_the_cli_is_a_violation(tmp_path):
    pkg = shutil.copytree(ROOT / "rnbf_cli", tmp_path / "rnbf_cli", ignore=shutil.ignore_patterns("__pycache__"))
    with open(pkg / "readers" / "base.py", "a") as f:
        f.write("\n\ndef _late():\n    from rnbf_cli.cli.main import app  # noqa: F401\n")
    r = _check(pkg)
    assert r.returncode == 1
    assert "rnbf_cli.readers.base (readers) imports rnbf_cli.cli.main (cli), a layer above it" in r.stdout


def test_a_cycle_hidden_in_a_function_is_found(tmp_path):
    pkg = shutil.copytree(ROOT / "rnbf_cli", tmp_path / "rnbf_cli", ignore=shutil.ignore_patterns("__pycache__"))
    with open(pkg / "geometry" / "camera.py", "a") as f:
        f.write("\n\ndef _late():\n    from rnbf_cli.geometry import poses  # noqa: F401\n")
    with open(pkg / "geometry" / "poses.py", "a") as f:
        f.write("\n\ndef _late():\n    from rnbf_cli.geometry import camera  # noqa: F401\n")
    r = _check(pkg)
    assert r.returncode == 1
    assert "import cycle: rnbf_cli.geometry.camera -> rnbf_cli.geometry.poses" in r.stdout, r.stdout


def test_a_new_package_must_be_placed_in_a_layer(tmp_path):
    pkg = shutil.copytree(ROOT / "rnbf_cli", tmp_path / "rnbf_cli", ignore=shutil.ignore_patterns("__pycache__"))
    (pkg / "planner").mkdir()
    (pkg / "planner" / "__init__.py").write_text("from rnbf_cli.errors import InputError  # noqa: F401\n")
    r = _check(pkg)
    assert r.returncode == 1 and "layer 'planner' is not in LAYERS" in r.stdout
