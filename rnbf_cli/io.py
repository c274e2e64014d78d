"""Atomic file writes: nothing half-written is ever left where a result belongs. Which outputs a
command may write, and how they are swapped in, is `output.py`'s."""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def as_if_created(path, folder: bool = False) -> None:
    """Give a temp file (0600) or folder (0700) the mode a plain create would: 0666 or 0777 less
    the umask, so results are as readable as any other file the user writes."""
    os.chmod(path, (0o777 if folder else 0o666) & ~_umask())


def atomic_write_bytes(path: Path, data: bytes) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    as_if_created(tmp)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: Path, text: str) -> None:
    """UTF-8; a path that is not UTF-8 (held by Python as surrogate escapes) is written back as its
    own bytes, so a script or report naming it names the same file."""
    atomic_write_bytes(path, text.encode("utf-8", "surrogateescape"))


def atomic_write_json(path: Path, obj) -> None:
    """Strict JSON: a NaN or infinity is an error here rather than a file other tools cannot read."""
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=False, allow_nan=False) + "\n")


@contextmanager
def atomic_path(path: Path, suffix: str = "") -> Iterator[Path]:
    """Yield a temp path beside `path`; rename it onto `path` only if the block succeeds.

    For writers (numpy, trimesh, cv2, torch) that insist on opening the file themselves.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=suffix or path.suffix, dir=path.parent)
    os.close(fd)
    as_if_created(tmp)
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def resolve_beside(folder: Path, name: str | Path) -> Path:
    """A path a file names: an absolute one as it is, a relative one from `folder`, the folder of
    the naming file (a simulated trial names its dataset and scene so, so the trial can move)."""
    path = Path(name)
    return path if path.is_absolute() else (Path(folder) / path).resolve()
