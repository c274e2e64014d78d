"""Seeded fuzzing of every file rnbf reads: mutated bags, image folders, manifests, pose files,
models, snapshots, scenarios, sweep specs, configs and noise models end in exit 0 (a harmless
mutation, e.g. in pixel data), 2 or 3 with one error line;
never exit 1, a traceback or a crash. The worker runs in its own process, so a native crash
shows up as its exit code here."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections import Counter

from conftest import ROOT

MIN_CASES = 1000
DEADLINE_S = 600  # the worker stops here even if it has not reached MIN_CASES (the test then fails)


def test_mutated_inputs_never_crash(tmp_path):
    seed = int(os.environ.get("RNBF_FUZZ_SEED", "20261212"))
    results = tmp_path / "results.jsonl"
    r = subprocess.run(
        [
            sys.executable,
            str(ROOT / "tests" / "fuzz_worker.py"),
            str(seed),
            str(MIN_CASES),
            str(DEADLINE_S),
            str(tmp_path / "work"),
            str(results),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=DEADLINE_S + 120,
    )
    rows = [json.loads(line) for line in results.read_text().splitlines()] if results.exists() else []
    summary = Counter((row["target"], row["exit"]) for row in rows)
    sys.__stdout__.write(f"\nfuzz: {len(rows)} mutated inputs (seed {seed}); (target, exit): {dict(summary)}\n")
    assert r.returncode == 0, f"the worker died (exit {r.returncode}) after case {len(rows) - 1}: {r.stderr[-2000:]}"
    assert len(rows) >= MIN_CASES, f"only {len(rows)} cases within {DEADLINE_S} s"
    bad = [
        row for row in rows if row["exit"] not in (0, 2, 3) or row["traceback"] or (row["exit"] != 0 and len(row["errors"]) != 1)
    ]
    assert not bad, bad[:5]
    assert sum(1 for row in rows if row["exit"] in (2, 3)) > MIN_CASES // 3  # the mutations do bite
