"""Atomic file and folder writes: nothing half-written is ever left where a result belongs."""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from rnbf_cli.errors import ConfigError, OutputExistsError


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _as_if_created(path, folder: bool = False) -> None:
    """Give a temp file (0600) or folder (0700) the mode a plain create would: 0666 or 0777 less
    the umask, so results are as readable as any other file the user writes."""
    os.chmod(path, (0o777 if folder else 0o666) & ~_umask())


def atomic_write_bytes(path: Path, data: bytes) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    _as_if_created(tmp)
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
    atomic_write_bytes(path, text.encode())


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
    _as_if_created(tmp)
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def check_output_free(path: Path, force: bool) -> None:
    """Refuse to touch an existing output unless --force was given."""
    path = Path(path)
    if path.exists() and not force:
        raise OutputExistsError(f"{path}: already exists; pass --force to overwrite it")


def check_not_an_input(out: Path, inputs) -> None:
    """An output may never be an input of the same command, nor contain one: --force would
    delete the input."""
    o = Path(out).resolve()
    for src in inputs:
        s = Path(src).resolve()
        if s == o or o in s.parents:
            raise ConfigError(f"{out}: the output would replace this command's input {src}; choose another output")


def check_replaceable(out: Path, force: bool, marker: str | None, kind: str, hint: str) -> None:
    """Refuse an existing non-empty `out` unless --force, and even then unless rnbf wrote it
    (its `marker` file says which kind of folder it is)."""
    out = Path(out)
    if not out.exists() or (out.is_dir() and not any(out.iterdir())):
        return
    if not force:
        raise OutputExistsError(f"{out}: already exists; {hint}")
    if not out.is_dir() or (marker is not None and not (out / marker).is_file()):
        raise OutputExistsError(f"{out}: exists and is not an rnbf {kind} (no {marker}); "
                                f"refusing to replace it, even with --force")


def prepare_output_dir(out: Path, force: bool, *, marker: str | None, kind: str, inputs=(),
                       hint: str = "pass --force to overwrite it") -> None:
    """Make `out` an empty folder, replacing an earlier rnbf folder of the same kind only with --force."""
    out = Path(out)
    check_not_an_input(out, inputs)
    check_replaceable(out, force, marker, kind, hint)
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)


@contextmanager
def atomic_dir(out: Path, force: bool = False, *, marker: str | None = None, kind: str = "output",
               inputs=()) -> Iterator[Path]:
    """Build a folder under a temp name beside `out`, then rename it into place.

    An exception (or Ctrl-C) removes the temp folder, so `out` is either the old content or the
    complete new one, never half of either.
    """
    out = Path(out)
    check_not_an_input(out, inputs)
    check_replaceable(out, force, marker, kind, "pass --force to overwrite it")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".partial", dir=out.parent))
    _as_if_created(tmp, folder=True)
    try:
        yield tmp
        if out.exists():
            old = out.with_name(f".{out.name}.old")
            shutil.rmtree(old, ignore_errors=True)
            os.replace(out, old)
            os.replace(tmp, out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def resolve_beside(folder: Path, name: str | Path) -> Path:
    """A path a file names: an absolute one as it is, a relative one from `folder`, the folder of
    the naming file (a simulated trial names its dataset and scene so, so the trial can move)."""
    path = Path(name)
    return path if path.is_absolute() else (Path(folder) / path).resolve()
