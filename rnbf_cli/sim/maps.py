"""What the robot builds from its own camera during a trial, as the controller sees it: the
online SDF (rnbf, isdf) or a TSDF fused frame by frame (tsdf).

Both share one timing rule. Each update takes the newest frame (added once), then does its work
(one optimiser step; one integration and a mesh extraction). Under the simulated clock the result
is published at once, or `latency_s` after the update began (the latency model: a fixed, simulated
delay, so a trial stays deterministic); under `clock="wall"` it reaches the controller only after
the update's measured compute time. While a result is in flight the next update waits for it
(sim/trial.py asks `busy`).
"""

from __future__ import annotations

import copy
import time

import numpy as np

SNAPSHOT_EVERY_S = 1.0  # simulated seconds between the snapshots a learned trial's run folder keeps
TSDF_VOXEL_M = 0.02  # the TSDF baseline's voxel (baselines/tsdf.py; make eval uses the same)
TSDF_BLOCKS = 20000  # its voxel blocks (16^3 voxels each), allocated at once: 0.66 GB for a ward and corridor


class OnlineMap:
    """The timing; subclasses say what a frame and an update do, and what a published field is."""

    method = "neural"

    def __init__(self, wall: bool, latency_s: float = 0.0):
        self.wall, self.latency_s = wall, latency_s
        self.published = None  # what the controller queries
        self.published_pose = None  # camera-to-world of the newest frame the published field trained on
        self.pending: tuple[float, object, object] | None = None  # (time it lands, field, pose) when delayed
        self.frame_pose = None
        self.last_frame = -1
        self.updates = 0
        self.step_ms: list[float] = []

    def update(self, t: float, frame) -> None:
        if frame is not None and frame.index != self.last_frame:
            self._add(frame)
            self.last_frame, self.frame_pose = frame.index, frame.pose
        if self.last_frame < 0:
            return
        t0 = time.perf_counter()
        result = self._step()
        dt = time.perf_counter() - t0
        self.updates += 1
        self.step_ms.append(dt * 1e3)
        if self.wall or self.latency_s > 0:
            self.pending = (t + (dt if self.wall else self.latency_s), result, self.frame_pose)
        else:
            self.published, self.published_pose = result, self.frame_pose
        self._after(t)

    @property
    def delayed(self) -> bool:
        """Whether a result reaches the controller after its update began (a copy is served until then)."""
        return self.wall or self.latency_s > 0

    def busy(self, t: float) -> bool:
        """A delayed update in flight holds the next one back; one that has landed is published."""
        if self.pending is not None and t + 1e-9 >= self.pending[0]:
            _, self.published, self.published_pose = self.pending
            self.pending = None
        return self.pending is not None

    def query(self, points):
        """SDF and gradient of the published field (fields/base.DistanceField's contract)."""
        return self.published.query(points)

    def _add(self, frame) -> None: ...

    def _step(self): ...

    def _after(self, t: float) -> None: ...


class LearnedField(OnlineMap):
    """The online SDF (sdf/online.OnlineSDF), trained as `rnbf train` trains: the first update
    also takes the config's warm-up steps on the first frame (`train.warmup_iters`, as the
    simulated clock does; under the wall clock they count in that update's compute time). Its
    snapshots every SNAPSHOT_EVERY_S become the trial's run folder."""

    def __init__(self, cfg, intrinsics, up, wall: bool, latency_s: float = 0.0):
        from rnbf_cli.sdf.online import OnlineSDF

        super().__init__(wall, latency_s)
        self.warmup = cfg.train.warmup_iters
        self.sdf = OnlineSDF(cfg, intrinsics, up=np.asarray(up, float))
        # a delayed update: the controller holds a copy until it lands; else the live model
        self.published = self._publishable()
        self.snapshots: list[dict] = []  # {"time", "update", "model"}: the field as it was

    def _publishable(self):
        """A delayed update's result is a fixed copy, served as a loaded field is (fields/neural.py:
        a controller's few points through the numpy path); else the live model."""
        from rnbf_cli.fields.neural import NeuralField

        return NeuralField(copy.deepcopy(self.sdf.served)) if self.delayed else self.sdf.served

    def query(self, points):
        from rnbf_cli.sdf.online import query_model

        if self.delayed:
            return self.published.query(points)
        return query_model(self.published, points)  # the live weights: no cached small-batch copy

    def _add(self, frame) -> None:
        self.sdf.add_frame(frame)

    def _step(self):
        for _ in range(1 + (self.warmup if self.updates == 0 else 0)):
            self.sdf.step()
        return self._publishable()

    def _after(self, t: float) -> None:
        if t + 1e-9 >= len(self.snapshots) * SNAPSHOT_EVERY_S:
            self.snapshots.append(
                {
                    "time": t,
                    "update": self.updates,
                    "model": {k: v.detach().clone() for k, v in self.sdf.served.state_dict().items()},
                }
            )


class FusedTsdf(OnlineMap):
    """The TSDF baseline (baselines/tsdf.TsdfFusion) fused online: each update integrates the
    newest frame and extracts the field; frames between updates are not fused, as the neural
    methods do not train on them either."""

    method = "tsdf"

    def __init__(self, cfg, intrinsics, up, wall: bool, latency_s: float = 0.0):
        from rnbf_cli.baselines.tsdf import TsdfFusion

        super().__init__(wall, latency_s)
        self.fusion = TsdfFusion(cfg, intrinsics, np.asarray(up, float), TSDF_VOXEL_M, block_count=TSDF_BLOCKS)
        self.published = self.latest = self.fusion.field()
        self.frame = None

    def _add(self, frame) -> None:
        self.frame = frame

    def _step(self):
        if self.frame is not None:  # a new frame: fuse it and extract the field again
            self.fusion.integrate(self.frame)
            self.frame = None
            self.latest = self.fusion.field()
        return self.latest
