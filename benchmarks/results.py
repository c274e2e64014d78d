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


def update_section(path: Path, name: str, md: str) -> None:
    """Replace the text between `<!-- NAME:START -->` and `<!-- NAME:END -->` (appended if absent)."""
    text = path.read_text() if path.exists() else "# Benchmarks\n"
    a, b = f"<!-- {name}:START -->", f"<!-- {name}:END -->"
    if a not in text:
        text += f"\n{a}\n{b}\n"
    pre, rest = text.split(a, 1)
    _, post = rest.split(b, 1)
    path.write_text(pre + a + "\n" + md + b + post)
