"""A trained run (final model or a snapshot) as a DistanceField, plus what the run observed."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from rnbf_cli.config import Config
from rnbf_cli.errors import InputError


class NeuralField:
    SMALL = 64  # up to this many points, the numpy path (sdf/query.py) is faster than torch

    def __init__(self, model, time: float | None = None, label: str = "final"):
        self.model = model.eval()
        self.time = time
        self.label = label
        self._small = None

    def query(self, points, chunk: int = 65536):
        """SDF and gradient; a controller's few points go through the small-batch path."""
        pts = np.asarray(points, np.float32).reshape(-1, 3)
        if len(pts) <= self.SMALL and next(self.model.parameters()).device.type == "cpu":
            if self._small is None:  # the weights of a loaded run never change: copy them once
                from rnbf_cli.sdf.query import SmallBatchQuery
                self._small = SmallBatchQuery(self.model)
            return self._small(pts)
        from rnbf_cli.sdf.online import query_model
        return query_model(self.model, pts, chunk)

    @torch.no_grad()
    def sdf(self, points, chunk: int = 131072) -> np.ndarray:
        """Values only (a plain forward): what marching cubes needs, 4x cheaper than with gradients."""
        dev = next(self.model.parameters()).device
        pts = torch.as_tensor(np.asarray(points, np.float32), device=dev).reshape(-1, 3)
        return torch.cat([self.model(pts[i:i + chunk]) for i in range(0, len(pts), chunk)]).cpu().numpy()


@dataclass
class Run:
    """A run folder: its config, dataset, snapshots and floor."""

    path: Path

    def __post_init__(self):
        self.path = Path(self.path)
        if not (self.path / "run.json").exists():
            raise InputError(f"{self.path}: not a run folder (no run.json); train one with 'rnbf train'")
        self.meta = json.loads((self.path / "run.json").read_text())
        idx = self.path / "snapshots" / "index.json"
        self.snapshots = json.loads(idx.read_text()) if idx.exists() else []
        floor = self.path / "floor.json"
        self.floor = json.loads(floor.read_text()) if floor.exists() else None

    def dataset(self):
        """The run's dataset, loaded once (exports and eval ask for it repeatedly)."""
        if getattr(self, "_dataset", None) is None:
            from rnbf_cli.dataset.store import Dataset
            p = Path(self.meta["dataset"])
            if not p.exists():
                raise InputError(f"{self.path}: its dataset {p} is gone; observed bounds and colours need it")
            self._dataset = Dataset(p)
        return self._dataset

    def _load(self, file: Path, label: str, time: float | None) -> NeuralField:
        from rnbf_cli.sdf.model import SDFModel
        from rnbf_cli.sdf.online import configure_cpu
        if not file.exists():
            raise InputError(f"{file}: model file missing (is the run complete? try --resume)")
        state = torch.load(file, map_location="cpu", weights_only=False)
        configure_cpu()
        model = SDFModel(Config.from_dict(state["config"]).model)
        model.load_state_dict(state["model"])
        return NeuralField(model, time, label)

    def field(self, snapshot: int | None = None, at: float | None = None) -> NeuralField:
        """The final model, snapshot K, or the latest snapshot taken at or before replay time `at`
        (seconds from the first frame)."""
        if self.meta.get("method") == "tsdf":
            if snapshot is not None or at is not None:
                raise InputError(f"{self.path}: a TSDF baseline run has no snapshots")
            from rnbf_cli.baselines.tsdf import TsdfField
            return TsdfField(self.path)
        if snapshot is None and at is None:
            return self._load(self.path / "model.pt", "final", None)
        if not self.snapshots:
            raise InputError(f"{self.path}: run has no snapshots; train with --snapshot-every S")
        if snapshot is not None:
            if not 0 <= snapshot < len(self.snapshots):
                raise InputError(f"{self.path}: no snapshot {snapshot}; it has 0..{len(self.snapshots) - 1}")
            s = self.snapshots[snapshot]
        else:
            k = self.snapshot_index_at(at)
            if k is None:
                raise InputError(f"{self.path}: no snapshot at or before t = {at} s "
                                 f"(first is at {self.snapshots[0]['time'] - self.start_time():.2f} s)")
            s = self.snapshots[k]
        return self._load(self.path / "snapshots" / s["file"], f"snapshot {s['snapshot']}", s["time"])

    def snapshot_index_at(self, at: float) -> int | None:
        """Index of the latest snapshot taken at or before replay time `at` (seconds from the
        first frame), or None when the first one came later."""
        t0 = self.start_time()
        ok = [k for k, s in enumerate(self.snapshots) if s["time"] - t0 <= at + 1e-6]
        return ok[-1] if ok else None

    def start_time(self) -> float:
        return float(self.dataset().timestamps[0])

    def observed_points(self, max_points: int = 200_000, until: float | None = None) -> np.ndarray:
        """World points of the frames the run trained on (depth in range), subsampled evenly."""
        from rnbf_cli.geometry.camera import backproject
        cfg = Config.load(self.path / "config.yaml")
        ds = self.dataset()
        n = len(ds)
        if until is not None:
            n = int(np.searchsorted(ds.timestamps, until + 1e-9, side="right"))
        per = max(1, max_points // max(n, 1))
        rng = np.random.default_rng(0)
        pts = []
        for i in range(n):
            d = ds.depth(i)
            d = np.where((d >= cfg.sampling.min_depth) & (d <= cfg.sampling.max_depth), d, 0)
            p = backproject(d, ds.intrinsics, ds.poses[i])
            if len(p) > per:
                p = p[rng.choice(len(p), per, replace=False)]
            pts.append(p)
        if not pts or not sum(len(p) for p in pts):
            raise InputError(f"{self.path}: its frames have no depth in range")
        return np.concatenate(pts)
