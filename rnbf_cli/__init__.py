"""rnbf: real-time RGB-D neural barrier functions from recorded datasets."""

import os as _os

__version__ = "0.1.0"

# Let torch's OpenMP threads spin only briefly at a barrier, then sleep. libgomp's default spin
# (about 300,000 iterations) is fast on an idle machine, but beside one busy process on two cores
# a spinning thread keeps the core that its peer needs, and each of an update's many small
# parallel regions then waits a scheduler slice: updates took 3.7x their idle time. 1,000 spins
# cost nothing idle and keep the slowdown near 2x (BENCHMARKS.md). It must be set before torch
# loads libgomp, so here, at the package's first import; a value the user set is kept.
_os.environ.setdefault("GOMP_SPINCOUNT", "1000")

# Reuse freed blocks instead of page-faulting new ones in (rnbf_cli/allocator.py).
from rnbf_cli.allocator import keep_freed_memory as _keep_freed_memory  # noqa: E402

KEEPS_FREED_MEMORY = _keep_freed_memory()
