"""The run folder's format, in one place: every file a run holds is named here, and every module
that writes a run (`RunWriter`) or reads one (`RunFolder`) goes through this module.

RUN/
  run.json            kind (neural | tsdf), dataset, status (running | interrupted | failed |
                      complete), the resolved up axis, counts, versions
  config.yaml         the effective config (reloadable with --config)
  log.jsonl           one line per update: time, frame, keyframe flag, each loss term, step time
  probe.jsonl         one line per update: SDF and gradient at the camera and the robot position
  model.pt            the final model
  checkpoints/latest.pt   every --checkpoint-every updates, and on interrupt (for --resume)
  snapshots/index.json    + snapshots/NNNN.pt: the model as it was at replay time t
  floor.json          the fitted floor plane (when the geometric segmenter found one)
  tsdf_mesh.ply, tsdf_voxels.npz   a TSDF baseline run's fused result
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from rnbf_cli.errors import InputError
from rnbf_cli.io import atomic_path, atomic_write_json, resolve_beside
from rnbf_cli.output import check_not_an_input, check_replaceable, swap_in

RUN_JSON = "run.json"
CONFIG = "config.yaml"
LOG = "log.jsonl"
PROBE = "probe.jsonl"
MODEL = "model.pt"
CHECKPOINT = "checkpoints/latest.pt"
SNAPSHOTS = "snapshots"  # the folder of snapshots, and run.json's count of them
SNAPSHOT_INDEX = "snapshots/index.json"
FLOOR = "floor.json"
TSDF_MESH = "tsdf_mesh.ply"
TSDF_VOXELS = "tsdf_voxels.npz"
RECORDING = "run.rrd"  # `rnbf view`'s default output
VIEW_CACHE = "view-cache"  # coarse snapshot meshes `rnbf view` keeps for its next call
CHECK_DIR = "cbf-check"  # where `rnbf cbf-check` writes by default, and `rnbf view` looks
# Which of a run's models a consumer follows over time (cbf-check --field): the snapshot in force
# at each moment, or the final model throughout.
FIELD_SOURCES = (SNAPSHOTS, "final")


def _read_json(path: Path, what: str):
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise InputError(f"{path}: unreadable {what} ({type(err).__name__}: {str(err)[:80]})") from None


def load_torch_file(path: Path, what: str = "model file") -> dict:
    """A model, snapshot or checkpoint file, or an InputError naming it when missing or corrupt."""
    import torch

    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: {what} missing (is the run complete? try --resume)")
    try:
        state = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:  # torch raises many types for truncated or foreign files
        raise InputError(f"{path}: corrupt {what} ({type(err).__name__})") from None
    if not isinstance(state, dict) or "model" not in state:
        raise InputError(f"{path}: not an rnbf {what}")
    return state


class WriteError(InputError):
    """The file system refused a run's file (a full disk, a file-size limit): exit 3, one line."""


def save_torch_file(path: Path, state: dict) -> None:
    import torch

    try:
        with atomic_path(Path(path)) as tmp:
            torch.save(state, tmp)
    except (OSError, RuntimeError) as err:  # torch reports a failed write as a RuntimeError
        raise WriteError(f"{path}: could not be written ({str(err).strip().splitlines()[0][:120]})") from None


class RunFolder:
    """A run folder, read: its metadata, config, snapshots, floor and the paths of its models."""

    def __init__(self, path: Path):
        self.path = Path(path)
        if not (self.path / RUN_JSON).is_file():
            raise InputError(f"{self.path}: not a run folder (no {RUN_JSON}); train one with 'rnbf train'")
        self.meta = _read_json(self.path / RUN_JSON, "run metadata")
        if not isinstance(self.meta, dict) or not isinstance(self.meta.get("dataset"), str) or not self.meta["dataset"]:
            raise InputError(f"{self.path / RUN_JSON}: not rnbf run metadata (no dataset path)")
        idx = self.path / SNAPSHOT_INDEX
        self.snapshots: list[dict] = _read_json(idx, "snapshot index") if idx.exists() else []
        floor = self.path / FLOOR
        self.floor: dict | None = _read_json(floor, "floor plane") if floor.exists() else None

    @property
    def is_tsdf(self) -> bool:
        return self.meta.get("method") == "tsdf"

    @property
    def dataset_path(self) -> Path:
        """run.json's dataset; a relative one lies beside the run folder (io.resolve_beside)."""
        return resolve_beside(self.path, self.meta["dataset"])

    def up_axis(self, poses):
        """The up axis the run resolved when it started (run.json's `up`). Runs written before it
        was stored resolve it as they did then: from their config.yaml, which holds the resolved
        axis, and the camera poses."""
        import numpy as np

        from rnbf_cli.geometry.up import resolve_up

        up = self.meta.get("up")
        return np.asarray(up, float) if up is not None else resolve_up(self.config().floor.up, poses)

    def config(self):
        from rnbf_cli.config import Config

        return Config.load(self.path / CONFIG)

    def floor_plane(self):
        """The fitted floor as a FloorPlane, or None."""
        if self.floor is None:
            return None
        from rnbf_cli.perception.floor import FloorPlane

        try:
            return FloorPlane.from_dict(self.floor)
        except (KeyError, TypeError, ValueError):
            raise InputError(f"{self.path / FLOOR}: not a floor plane (normal, offset)") from None

    @property
    def model_file(self) -> Path:
        return self.path / MODEL

    @property
    def checkpoint_file(self) -> Path:
        return self.path / CHECKPOINT

    def snapshot_file(self, entry: dict) -> Path:
        return self.path / SNAPSHOTS / entry["file"]

    @property
    def tsdf_mesh_file(self) -> Path:
        return self.path / TSDF_MESH

    @property
    def tsdf_voxels_file(self) -> Path:
        return self.path / TSDF_VOXELS


class RunLogs:
    """The two append-only logs of a training run, open for its duration."""

    def __init__(self, root: Path):
        self._log = open(root / LOG, "a")
        self._probe = open(root / PROBE, "a")

    def update(self, line: dict) -> None:
        self._log.write(json.dumps(line) + "\n")

    def probe(self, line: dict) -> None:
        self._probe.write(json.dumps(line) + "\n")

    def flush(self) -> None:
        self._log.flush()
        self._probe.flush()

    def close(self) -> None:
        self._log.close()
        self._probe.close()


def staging_path(target: Path) -> Path:
    """Where a run that replaces the run at `target` (--force) trains until it is complete: the
    old run stays whole at `target` until then, also when the new one fails or is stopped."""
    target = Path(target)
    return target.parent / f".{target.name}.replacing"


class RunWriter:
    """A run folder, written: created fresh (or reopened to resume), then filled file by file.
    `path` is where the files go, `target` the run folder the user named: the same folder, or
    for a run replacing another (`--force`) its staging folder until `commit`."""

    def __init__(self, path: Path, target: Path | None = None):
        self.path = Path(path)
        self.target = Path(target) if target is not None else self.path

    @classmethod
    def create(cls, path: Path, force: bool, inputs: tuple[Path, ...] = ()) -> "RunWriter":
        """A new, empty run folder; an existing one is replaced only with `force`, and only once
        the new one is complete (`commit`). Call it with the target's lock held (output.locked)."""
        import shutil

        path = Path(path)
        check_not_an_input(path, inputs)
        check_replaceable(path, force, RUN_JSON, "run folder", "pass --force to overwrite it or --resume to continue")
        staged = staging_path(path)
        if staged.exists():  # an earlier replacement that never completed: this one replaces it too
            shutil.rmtree(staged)
        where = staged if path.exists() and any(path.iterdir()) else path
        (where / SNAPSHOTS).mkdir(parents=True, exist_ok=True)
        (where / CHECKPOINT).parent.mkdir(parents=True, exist_ok=True)
        return cls(where, target=path)

    @classmethod
    def reopen(cls, path: Path) -> "RunWriter":
        """An interrupted run to continue (the replacement of `path` when one is staged);
        refuses complete runs and folders with no checkpoint."""
        path = Path(path)
        staged = staging_path(path)
        where = staged if (staged / CHECKPOINT).is_file() else path
        run = RunFolder(where)
        if not run.checkpoint_file.exists():
            raise InputError(f"{path}: nothing to resume (no {CHECKPOINT})")
        if run.meta.get("status") == "complete":
            raise InputError(f"{path}: run is already complete; nothing to resume")
        return cls(where, target=path)

    def commit(self) -> None:
        """The complete run in place at `target` (a replacement swaps in now)."""
        if self.path != self.target:
            swap_in(self.path, self.target)
            self.path = self.target

    def read(self) -> RunFolder:
        return RunFolder(self.path)

    def write_meta(self, meta: dict) -> None:
        atomic_write_json(self.path / RUN_JSON, meta)

    def write_config(self, cfg) -> None:
        cfg.dump(self.path / CONFIG)

    @contextmanager
    def logs(self) -> Iterator[RunLogs]:
        logs = RunLogs(self.path)
        try:
            yield logs
        finally:
            logs.close()

    def truncate_logs(self, keep_below: int) -> None:
        """On resume, drop log lines written after the checkpoint (they are replayed identically)."""
        for name in (LOG, PROBE):
            path = self.path / name
            if not path.exists():
                continue
            lines = [ln for ln in path.read_text().splitlines() if ln and json.loads(ln)["update"] < keep_below]
            with atomic_path(path) as tmp:
                tmp.write_text("".join(ln + "\n" for ln in lines))

    def save_model(self, state: dict) -> None:
        save_torch_file(self.path / MODEL, state)

    def save_checkpoint(self, state: dict) -> None:
        save_torch_file(self.path / CHECKPOINT, state)

    def load_checkpoint(self) -> dict:
        return load_torch_file(self.path / CHECKPOINT, "checkpoint")

    def save_snapshot(self, index: list[dict], state: dict, entry: dict) -> list[dict]:
        """Write snapshot number len(index) and the index that lists it; returns the new index."""
        entry = {"snapshot": len(index), **entry, "file": f"{len(index):04d}.pt"}
        save_torch_file(self.path / SNAPSHOTS / entry["file"], state)
        index = index + [entry]
        atomic_write_json(self.path / SNAPSHOT_INDEX, index)
        return index

    def write_floor(self, floor) -> None:
        """The segmenter's fitted plane, when it has one."""
        if getattr(floor, "plane", None) is not None:
            atomic_write_json(self.path / FLOOR, floor.plane.to_dict() | {"method": floor.name})

    @contextmanager
    def tsdf_files(self) -> Iterator[tuple[Path, Path]]:
        """Temp paths for the fused mesh and voxels, renamed into place when the block succeeds."""
        with atomic_path(self.path / TSDF_MESH) as mesh, atomic_path(self.path / TSDF_VOXELS) as voxels:
            yield mesh, voxels
