"""The one owner of every output a command writes: a dataset, a run, a report folder, a sweep's
or a simulation's work folder, a mesh, a config file.

Every output goes through the same four rules, so no command can lose a file:
- it is never an input of the same command, nor holds one (`--force` would delete the input);
- an existing output is replaced only with `--force`, and even then only if rnbf wrote it (a
  folder's marker file says which kind it is; a file's `accept` test reads it);
- it is built aside (a `.NAME.*.partial` sibling) and swapped in only once complete, so the old
  output stays whole until then; what a killed command left aside is removed by the next one;
- it is locked (`.NAME.lock` beside it) while it is written, so two commands writing one path
  do not silently replace each other's work: the second stops with one line.
"""

from __future__ import annotations

import errno
import fcntl
import os
import shutil
import tempfile
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path

from rnbf_cli.errors import ConfigError, OutputExistsError
from rnbf_cli.io import as_if_created

PARTIAL = ".partial"


def check_not_an_input(out: Path, inputs: Iterable) -> None:
    """An output may never be an input of the same command, nor contain one: --force would
    delete the input."""
    o = Path(out).resolve()
    for src in inputs:
        if src is None:
            continue
        s = Path(src).resolve()
        if s == o or o in s.parents:
            raise ConfigError(f"{out}: the output would replace this command's input {src}; choose another output")


def check_replaceable(
    out: Path,
    force: bool,
    marker: str | None,
    kind: str,
    hint: str = "pass --force to overwrite it",
    own: tuple[str, ...] | None = None,
) -> None:
    """Refuse an existing non-empty `out` unless --force, and even then unless rnbf wrote it
    (its `marker` file says which kind of folder it is; with `own`, the name patterns of every
    entry such a folder holds, so a file the user added is never deleted with it)."""
    out = Path(out)
    if not out.exists() and not out.is_symlink():
        return
    if out.is_dir() and not out.is_symlink() and not any(out.iterdir()):
        return
    if not force:
        raise OutputExistsError(f"{out}: already exists; {hint}")
    if out.is_symlink() or not out.is_dir() or (marker is not None and not (out / marker).is_file()):
        raise OutputExistsError(
            f"{out}: exists and is not an rnbf {kind}"
            + (f" (no {marker})" if marker else "")
            + "; refusing to replace it, even with --force"
        )
    if own is not None:
        import fnmatch

        foreign = sorted(p.name for p in out.iterdir() if not any(fnmatch.fnmatch(p.name, pat) for pat in own))
        if foreign:
            raise OutputExistsError(
                f"{out / foreign[0]}: not written by rnbf; move it out of the {kind} before replacing it with --force"
            )


def check_file_replaceable(path: Path, force: bool, kind: str, accept: Callable[[Path], bool] | None) -> None:
    """A single-file output: an existing one needs --force, and `accept` (when given) must see
    in it a file of this kind, so --force never replaces a user's other file."""
    path = Path(path)
    if not path.exists() and not path.is_symlink():
        return
    if not force:
        raise OutputExistsError(f"{path}: already exists; pass --force to overwrite it")
    if path.is_symlink() or not path.is_file() or (accept is not None and not accept(path)):
        raise OutputExistsError(f"{path}: exists and is not an rnbf {kind}; refusing to replace it, even with --force")


def _lock_path(out: Path) -> Path:
    return out.parent / f".{out.name}.lock"


@contextmanager
def locked(out: Path) -> Iterator[None]:
    """Hold `out`'s lock while the block runs; another holder makes this one stop at once.

    The lock file is removed on release; a holder checks after locking that the file it locked is
    still the one on disk, so a file removed in between is never locked by two."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    path = _lock_path(out)
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            os.close(fd)
            if err.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise OutputExistsError(
                    f"{out}: another rnbf command is writing it now (lock {path}); wait for it, or choose another output"
                ) from None
            raise
        try:
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    try:
        yield
    finally:
        Path(path).unlink(missing_ok=True)
        os.close(fd)


def remove_stale_partials(out: Path) -> None:
    """What a killed command left aside for `out` (called with `out`'s lock held, so nothing
    else is building there now)."""
    out = Path(out)
    for p in out.parent.glob(f".{out.name}.*{PARTIAL}"):
        shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)


def _aside(out: Path, folder: bool) -> Path:
    if folder:
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=PARTIAL, dir=out.parent))
    else:
        fd, name = tempfile.mkstemp(prefix=f".{out.name}.", suffix=PARTIAL + out.suffix, dir=out.parent)
        os.close(fd)
        tmp = Path(name)
    as_if_created(tmp, folder=folder)
    return tmp


def swap_in(tmp: Path, out: Path) -> None:
    """Put the complete folder `tmp` at `out`, replacing what was there."""
    if out.exists():
        old = out.with_name(f".{out.name}.old{PARTIAL}")
        shutil.rmtree(old, ignore_errors=True)
        os.replace(out, old)
        os.replace(tmp, out)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, out)


@contextmanager
def output_dir(
    out: Path,
    force: bool = False,
    *,
    marker: str | None,
    kind: str,
    inputs: Iterable = (),
    hint: str = "pass --force to overwrite it",
    own: tuple[str, ...] | None = None,
) -> Iterator[Path]:
    """Build a folder output aside and swap it in when the block succeeds.

    An exception (or Ctrl-C) removes the folder aside, so `out` is either the old content or the
    complete new one, never half of either."""
    out = Path(out)
    check_not_an_input(out, inputs)
    check_replaceable(out, force, marker, kind, hint, own)
    with locked(out):
        remove_stale_partials(out)
        check_replaceable(out, force, marker, kind, hint, own)  # again: another command may have finished meanwhile
        tmp = _aside(out, folder=True)
        try:
            yield tmp
            swap_in(tmp, out)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise


@contextmanager
def output_file(
    path: Path, force: bool = False, *, kind: str, inputs: Iterable = (), accept: Callable[[Path], bool] | None = None
) -> Iterator[Path]:
    """Yield a temp path beside a single-file output (for writers that open the file themselves:
    numpy, trimesh, cv2, torch, rerun) and rename it onto `path` when the block succeeds."""
    path = Path(path)
    check_file_output(path, force, kind=kind, inputs=inputs, accept=accept)
    with locked(path):
        remove_stale_partials(path)
        check_file_replaceable(path, force, kind, accept)  # again: another command may have finished meanwhile
        tmp = _aside(path, folder=False)
        try:
            yield tmp
            os.replace(tmp, path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise


def check_file_output(
    path: Path, force: bool, *, kind: str, inputs: Iterable = (), accept: Callable[[Path], bool] | None = None
) -> None:
    """The checks of `output_file` alone, before a long computation, so it fails fast."""
    check_not_an_input(path, inputs)
    check_file_replaceable(path, force, kind, accept)


@contextmanager
def work_dir(
    out: Path, force: bool, *, marker: str, kind: str, inputs: Iterable = (), adopt: Callable[[Path], bool] | None = None
) -> Iterator[Path]:
    """A folder that a command fills over time and resumes (a sweep's or a simulation's): taken
    only when it is empty or rnbf's own (its marker; or `adopt` recognises one an earlier rnbf
    wrote before it had a marker), cleared with --force, locked while in use. No input may lie
    inside it: --force would delete it."""
    out = Path(out)
    check_not_an_input(out, inputs)
    with locked(out):
        if (out.exists() or out.is_symlink()) and (out.is_symlink() or not out.is_dir()):
            raise OutputExistsError(f"{out}: exists and is not a folder; choose another output")
        if out.exists() and any(out.iterdir()):
            if not (out / marker).is_file() and not (adopt is not None and adopt(out)):
                raise OutputExistsError(f"{out}: exists and is not an rnbf {kind} (no {marker}); choose another output")
            if force:
                shutil.rmtree(out)
        out.mkdir(parents=True, exist_ok=True)
        (out / marker).touch()
        yield out


def replace_own_folder(folder: Path, marks: Iterable[str], kind: str) -> None:
    """Empty `folder` for a fresh start, when it is absent, empty or one that rnbf wrote (any of
    `marks` in it); anything else is refused."""
    folder = Path(folder)
    if folder.is_symlink() or (folder.exists() and not folder.is_dir()):
        raise OutputExistsError(f"{folder}: exists and is not an rnbf {kind}; refusing to replace it")
    if folder.exists() and any(folder.iterdir()):
        if not any((folder / m).exists() for m in marks):
            raise OutputExistsError(f"{folder}: exists and is not an rnbf {kind}; refusing to replace it")
        shutil.rmtree(folder)
    folder.mkdir(parents=True, exist_ok=True)


def safe_name(name, what: str, where: str) -> str:
    """A name read from a file that becomes a path component (a scenario's, a sweep cell's):
    letters, digits and . _ - only, not starting with a dot, so it can never leave its folder."""
    import re

    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9_\-][A-Za-z0-9_.\-]{0,127}", name):
        raise ConfigError(
            f"{where}: {what} {name!r} is not a safe folder name (letters, digits, '.', '_', '-'; not starting with '.')"
        )
    return name
