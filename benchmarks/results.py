"""What every benchmark script does with its figures: a JSON file under docs/bench, and stdout."""

from __future__ import annotations

import json
import time
from pathlib import Path


def when() -> str:
    return time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())


def write_result(path: Path, out: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps(out, indent=2))
