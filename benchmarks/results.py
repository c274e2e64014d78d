"""What every benchmark does with its figures: a JSON result file, the provenance of that result
(command, commit, date, machine) in docs/bench/provenance.json, and BENCHMARKS.md rewritten from
all the results (results_page.py)."""

from __future__ import annotations

import json
import os
import platform
import subprocess
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PROVENANCE = ROOT / "docs" / "bench" / "provenance.json"


def when() -> str:
    return time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())


def write_result(path: Path, out) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps(out, indent=2))


# the widest matrix instructions first (machine() says why they matter)
_WIDEST_ISA = (("amx_tile", "AMX"), ("avx512_bf16", "AVX512-BF16"), ("avx512f", "AVX-512"), ("avx2", "AVX2"))


def _cpu_name() -> str:
    info: dict[str, str] = {}  # the first CPU's fields of /proc/cpuinfo
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            info.setdefault(key.strip(), value.strip())
    except OSError:
        pass
    name = info.get("model name") or platform.processor() or "unknown CPU"
    family, flags = info.get("cpu family"), set(info.get("flags", "").split())
    isa = next((label for flag, label in _WIDEST_ISA if flag in flags), "")
    return ", ".join(x for x in (name, f"family {family}" if family else "", isa) if x)


def machine() -> dict:
    """The CPU (model, family and the widest matrix instructions: AMX, AVX512-BF16 or AVX2, which
    set a training update's speed up to 3x), cores and torch's version and threads."""
    import torch

    return {
        "cpu": _cpu_name(),
        "cores": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "torch": torch.__version__,
        "python": platform.python_version(),
        "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None,
    }


def commit() -> str:
    """The checked-out commit, with "+changes" when rnbf_cli or benchmarks differ from it."""

    def git(*args):
        return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True).stdout.strip()

    head = git("rev-parse", "--short", "HEAD") or "unknown"
    return head + ("+changes" if git("status", "--porcelain", "--", "rnbf_cli", "benchmarks") else "")


def record(section: str, command: str) -> dict:
    """Note that `command` has just made `section`'s result, here and now, and rewrite BENCHMARKS.md."""
    from results_page import write_page

    known = json.loads(PROVENANCE.read_text()) if PROVENANCE.exists() else {}
    known[section] = {"command": command, "commit": commit(), "date": when(), "machine": machine()}
    PROVENANCE.write_text(json.dumps(known, indent=2, sort_keys=True) + "\n")
    write_page()
    return known[section]
