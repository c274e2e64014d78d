"""Importing rnbf changes nothing process-wide, and its library calls leave the process as they
found it: the environment, the allocator, torch's and numpy's global generators, the denormal
mode, the thread counts, torch's compute settings and matplotlib's backend. Each probe runs in a
fresh interpreter, so nothing an earlier test did can hide a change."""

from __future__ import annotations

import json
import subprocess
import sys

from conftest import FIXTURES, ROOT

_STATE = r'''
import ctypes, hashlib, json, os, sys
import matplotlib, numpy as np, torch

libc = ctypes.CDLL(None)
libc.malloc.restype, libc.malloc.argtypes = ctypes.c_void_p, (ctypes.c_size_t,)
libc.free.argtypes = (ctypes.c_void_p,)


def rss_kb():
    with open("/proc/self/status") as f:
        return next(int(l.split()[1]) for l in f if l.startswith("VmRSS:"))


def freed_memory_returned():
    """glibc's defaults give a freed 96 MB block back at once; rnbf's allocator settings keep it."""
    before = rss_kb()
    p = libc.malloc(96 << 20)
    ctypes.memset(p, 1, 96 << 20)
    libc.free(p)
    return rss_kb() - before < 48 << 10


def state():
    np_state = np.random.get_state()
    return {"environ": dict(os.environ), "torch_seed": torch.initial_seed(),
            "torch_rng": hashlib.sha256(torch.get_rng_state().numpy().tobytes()).hexdigest(),
            "numpy_rng": hashlib.sha256(np_state[1].tobytes()).hexdigest() + str(np_state[2]),
            "denormal_torch": float((torch.tensor([1e-30]) * 1e-9).item()) != 0.0,
            "denormal_numpy": float(np.float32(1e-30) * np.float32(1e-9)) != 0.0,
            "threads": torch.get_num_threads(), "interop_threads": torch.get_num_interop_threads(),
            "matmul_precision": torch.get_float32_matmul_precision(),
            "deterministic": torch.are_deterministic_algorithms_enabled(), "grad": torch.is_grad_enabled(),
            "default_dtype": str(torch.get_default_dtype()),
            "mpl_backend": str(dict.__getitem__(matplotlib.rcParams, "backend")),
            "freed_memory_returned": freed_memory_returned()}
'''

_IMPORT_ALL = (
    _STATE
    + r"""
import importlib, pkgutil
import rnbf_cli
before = state()
names = sorted(m.name for m in pkgutil.walk_packages(rnbf_cli.__path__, "rnbf_cli."))
for name in names:
    importlib.import_module(name)
print(json.dumps({"modules": names, "before": before, "after": state()}))
"""
)


def _probe(code: str, *args: str) -> dict:
    r = subprocess.run([sys.executable, "-c", code, *args], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


def _changes(before: dict, after: dict) -> dict:
    """What differs; for the environment, only the variables that differ."""
    out = {k: (before[k], after[k]) for k in before if before[k] != after[k] and k != "environ"}
    env_a, env_b = before["environ"], after["environ"]
    return out | {f"${k}": (env_a.get(k), env_b.get(k)) for k in env_a.keys() | env_b.keys() if env_a.get(k) != env_b.get(k)}


def test_importing_every_module_changes_nothing_process_wide():
    out = _probe(_IMPORT_ALL)
    assert len(out["modules"]) > 80 and "rnbf_cli.errors" in out["modules"]
    assert out["before"]["freed_memory_returned"] and out["before"]["denormal_torch"]  # the probes can see a change
    assert _changes(out["before"], out["after"]) == {}


def test_importing_the_errors_module_leaves_the_environment_seeds_and_denormals():
    """The issue's own probe: `python -c "import rnbf_cli.errors"`, with nothing imported before it."""
    code = (
        "import os; env = dict(os.environ); import rnbf_cli.errors, numpy as np, torch; "
        "print(env == dict(os.environ), torch.initial_seed() != 0, (torch.tensor([1e-39]) * 1.0).item() != 0.0)"
    )
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.stdout.split() == ["True", "True", "True"], r.stderr[-2000:]


def test_the_api_s_calls_leave_the_process_as_they_found_it(tmp_path):
    """The library's calls, in one process: ingest, train (the fixture, a tiny network), a query,
    a slice with its PNG, and cbf-check with its plots."""
    from conftest import TINY

    sets = [TINY[i + 1] for i in range(0, len(TINY), 2)]
    code = (
        _STATE
        + r"""
before = state()
import rnbf_cli as rnbf
from pathlib import Path
from rnbf_cli.export.slice import SliceSpec, plot_slice
work = Path(sys.argv[1])
rnbf.ingest(sys.argv[2], work / "ds")
rnbf.train(work / "ds", work / "run", sets=json.loads(sys.argv[3]), max_updates=20)
field = rnbf.load_run(work / "run")
spec = SliceSpec.make("z", 1.0, [-2, -2, 0], [2, 2, 2], 0.1)
s, g = field.query(spec.points())
plot_slice(s.reshape(spec.shape), g.reshape(*spec.shape, 3), spec, work / "slice.png")
rnbf.cbf_check(work / "run")
print(json.dumps({"before": before, "after": state()}))
"""
    )
    out = _probe(code, str(tmp_path), str(FIXTURES / "tum"), json.dumps(sets))
    assert (tmp_path / "slice.png").stat().st_size > 1000 and (tmp_path / "run" / "cbf-check").is_dir()
    assert _changes(out["before"], out["after"]) == {}
