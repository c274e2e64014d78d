"""rnbf keeps freed memory for reuse (rnbf_cli/allocator.py): a tensor allocated and freed over
and over is not page-faulted in anew each time, unless the user opts out."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from conftest import ROOT

# 30 times a 40 MB tensor (past glibc's own largest mmap threshold, 32 MB), every page written,
# after as many to let the heap grow to that working size
_PROBE = """
import json, resource
from rnbf_cli.process import configure_process
applied = configure_process()['keeps_freed_memory']
import torch
faults = lambda: resource.getrusage(resource.RUSAGE_SELF).ru_minflt
n = 40 << 18
for _ in range(30):  # the heap grows to its working size
    torch.empty(n).fill_(1.0)
f0 = faults()
for _ in range(30):
    torch.empty(n).fill_(1.0)
print(json.dumps({"applied": applied, "faults": faults() - f0}))
"""
_FRESH = 30 * (40 << 20) // 4096  # faults if every allocation were new 4 KB pages


def _probe(**env) -> dict:
    full = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")} | env
    out = subprocess.run([sys.executable, "-c", _PROBE], cwd=ROOT, env=full, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_freed_tensors_are_reused_not_faulted_in_again():
    kept = _probe()
    assert kept["applied"] is True
    assert kept["faults"] < _FRESH / 10, kept
    default = _probe(RNBF_KEEP_FREED_MEMORY="0")
    assert default["applied"] is False
    assert default["faults"] > _FRESH / 2, default  # glibc's defaults: each one mapped and faulted anew


def test_a_users_own_malloc_setting_is_kept():
    assert _probe(MALLOC_TRIM_THRESHOLD_="1000000")["applied"] is False
