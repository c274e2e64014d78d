"""A run folder as distance fields: its final model, a snapshot, the snapshot in force at a replay
time, or its TSDF; plus the dataset it trained on and the points it observed."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from rnbf_cli.errors import ConfigError, InputError
from rnbf_cli.runfolder import FIELD_SOURCES, RunFolder, load_torch_file


class Run(RunFolder):
    def dataset(self):
        """The run's dataset, loaded once (exports and eval ask for it repeatedly)."""
        if getattr(self, "_dataset", None) is None:
            from rnbf_cli.dataset.store import Dataset

            if not self.dataset_path.exists():
                raise InputError(f"{self.path}: its dataset {self.dataset_path} is gone; observed bounds and colours need it")
            self._dataset = Dataset(self.dataset_path)
        return self._dataset

    def _load(self, file: Path, label: str, time: float | None):
        from rnbf_cli.fields.neural import load_neural_field

        if not file.exists():
            status = self.meta.get("status", "unknown")
            hint = (
                "train it again with --force"
                if status == "complete" or not self.checkpoint_file.exists()
                else f"continue it with: rnbf train --resume {self.path}"
            )
            raise InputError(f"{file}: missing; the run's status is '{status}' ({hint})")
        state = load_torch_file(file, "model file")
        try:
            return load_neural_field(state, label, time)
        except (KeyError, RuntimeError, TypeError, ValueError, ConfigError) as err:
            raise InputError(f"{file}: not a model of this rnbf ({type(err).__name__})") from None

    def field(self, snapshot: int | None = None, at: float | None = None):
        """The final model, snapshot K, or the latest snapshot taken at or before replay time `at`
        (seconds from the first frame)."""
        if self.is_tsdf:
            if snapshot is not None or at is not None:
                raise InputError(f"{self.path}: a TSDF baseline run has no snapshots")
            from rnbf_cli.fields.tsdf import TsdfField

            return TsdfField(self)
        if snapshot is None and at is None:
            return self._load(self.model_file, "final", None)
        if not self.snapshots:
            raise InputError(f"{self.path}: run has no snapshots; train with --snapshot-every S")
        if snapshot is not None:
            if not 0 <= snapshot < len(self.snapshots):
                raise InputError(f"{self.path}: no snapshot {snapshot}; it has 0..{len(self.snapshots) - 1}")
            s = self.snapshots[snapshot]
        else:
            k = self.snapshot_index_at(at)
            if k is None:
                raise InputError(
                    f"{self.path}: no snapshot at or before t = {at} s "
                    f"(first is at {self.snapshots[0]['time'] - self.start_time():.2f} s)"
                )
            s = self.snapshots[k]
        return self._load(self.snapshot_file(s), f"snapshot {s['snapshot']}", s["time"])

    def field_at(self, source: str, final=None) -> Callable[[float], object]:
        """t -> the field a controller had at replay time t: the latest snapshot (the first one
        before it was taken) for 'snapshots', the final model (`final`, when already loaded) for
        'final'. Loads each once."""
        if source not in FIELD_SOURCES:
            raise ConfigError(f"--field must be {' or '.join(FIELD_SOURCES)} (got '{source}')")
        final = final if final is not None else self.field()
        if source == FIELD_SOURCES[1]:
            return lambda t: final
        if not self.snapshots:
            raise InputError(f"{self.path}: the run has no snapshots; train with --snapshot-every S, or pass --field final")
        cache: dict[int, object] = {}

        def at(t: float):
            k = self.snapshot_index_at(t)
            k = 0 if k is None else k
            if k not in cache:
                cache.clear()
                cache[k] = self.field(snapshot=k)
            return cache[k]

        return at

    def snapshot_index_at(self, at: float) -> int | None:
        """Index of the latest snapshot taken at or before replay time `at` (seconds from the
        first frame), or None when the first one came later."""
        t0 = self.start_time()
        ok = [k for k, s in enumerate(self.snapshots) if s["time"] - t0 <= at + 1e-6]
        return ok[-1] if ok else None

    def start_time(self) -> float:
        return float(self.dataset().timestamps[0])

    def frames_until(self, t: float | None) -> int:
        """How many of the dataset's frames had arrived by absolute time t (all for None)."""
        ds = self.dataset()
        return len(ds) if t is None else int(np.searchsorted(ds.timestamps, t + 1e-9, side="right"))

    def observed_points(self, max_points: int = 200_000, until: float | None = None) -> np.ndarray:
        """World points of the frames the run trained on (depth in range), subsampled evenly."""
        from rnbf_cli.geometry.camera import backproject

        s = self.config().sampling
        ds = self.dataset()
        n = self.frames_until(until)
        per = max(1, max_points // max(n, 1))
        rng = np.random.default_rng(0)
        pts = []
        for i in range(n):
            d = ds.depth(i)
            p = backproject(np.where((d >= s.min_depth) & (d <= s.max_depth), d, 0), ds.intrinsics, ds.poses[i])
            pts.append(p[rng.choice(len(p), per, replace=False)] if len(p) > per else p)
        if not pts or not sum(len(p) for p in pts):
            raise InputError(f"{self.path}: its frames have no depth in range")
        return np.concatenate(pts)
