"""What the `rnbf` command sets for its own process before any command loads torch.

Importing rnbf_cli changes nothing process-wide; the CLI's `main()` calls `configure_process()`
first thing, and a script or a test suite that wants the command's speed calls it before it
imports torch.

- A short OpenMP spin: torch's threads spin briefly at a barrier, then sleep. libgomp's default
  spin (about 300,000 iterations) is fast on an idle machine, but beside one busy process on two
  cores a spinning thread keeps the core that its peer needs, and each of an update's many small
  parallel regions then waits a scheduler slice: updates took 3.7x their idle time. 1,000 spins
  cost nothing idle and keep the slowdown near 2x (see D7). libgomp reads the variable when it
  loads, so it must be set before torch is imported; a value the user set is kept.
- Freed memory kept for reuse (allocator.py).
"""

from __future__ import annotations

import os

from rnbf_cli.allocator import keep_freed_memory

SPIN_COUNT = "1000"


def configure_process() -> dict:
    """Apply the settings above; returns what was applied."""
    os.environ.setdefault("GOMP_SPINCOUNT", SPIN_COUNT)
    return {"gomp_spincount": os.environ["GOMP_SPINCOUNT"], "keeps_freed_memory": keep_freed_memory()}
