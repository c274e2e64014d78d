"""Third-party imports that change the process's environment, made with it put back.

Why: a library that imports rnbf must find its environment as it was, and so must the child
processes it starts. open3d's first import sets TCM_ENABLE=1, cv2's prepends its own folder to
LD_LIBRARY_PATH (see opencv.py), and torch's first optimiser loads torch._dynamo, which sets
TORCHINDUCTOR_CACHE_DIR. Each is made once, here, with the environment restored after it.
"""

from __future__ import annotations

import os
import sys
from contextlib import contextmanager


@contextmanager
def environment_kept():
    """Undo whatever the block sets, adds or removes in os.environ."""
    before = dict(os.environ)
    try:
        yield
    finally:
        for key in set(os.environ) - set(before):
            del os.environ[key]
        for key, value in before.items():
            if os.environ.get(key) != value:
                os.environ[key] = value


def open3d():
    """The open3d module (imported on first use: it is heavy). Once loaded it is returned as it
    is: a training step asks for it at every nearest-point search."""
    loaded = sys.modules.get("open3d")
    if loaded is not None:
        return loaded
    with environment_kept():
        import open3d
    return open3d


def load_torch_dynamo() -> None:
    """torch._dynamo, which torch's optimisers import when the first one is made."""
    with environment_kept():
        import torch._dynamo  # noqa: F401
