"""`rnbf simulate --rerun`: a trial logged live, in the layout of `viz/recording.py`.

The camera's pose every frame and its images at most every `image_every_s` of simulated time;
the robot's position and heading every controller tick (red while the filter intervenes,
infeasible ticks in the event log); h, the nominal and filtered inputs and the true clearance as
scalars, gathered and sent as columns every `flush_every` ticks; the scene mesh once. The
timeline `replay` is the simulated time.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from rnbf_cli.viz import recording as R

SERIES = ("h", "v", "w", "v_nom", "w_nom", "clearance")


class SimRecorder:
    def __init__(self, path: Path, name: str, scene_mesh, image_every_s: float = 1.0, flush_every: int = 100):
        self.rec = R.Recorder(path, name=name, live=True)
        self.image_every_s, self.flush_every = image_every_s, flush_every
        self.next_image = -np.inf
        self.frames = self.images = self.ticks = 0
        self.pending = R.ScalarColumns()
        self.path_xyz: list[np.ndarray] = []
        self.seconds = 0.0
        self.rec.mesh(R.GT_MESH, np.asarray(scene_mesh.vertices), np.asarray(scene_mesh.triangles), static=True)

    def frame(self, t: float, frame) -> None:
        start = time.perf_counter()
        self.rec.at(t)
        self.rec.camera(frame.intrinsics, frame.pose)
        if t >= self.next_image:
            self.rec.images(frame.rgb, frame.depth, None)
            self.images += 1
            self.next_image = t + self.image_every_s
        self.frames += 1
        self.seconds += time.perf_counter() - start

    def tick(self, t: float, xyz, heading, values: dict, active: bool, feasible: bool) -> None:
        start = time.perf_counter()
        self.rec.at(t)
        self.rec.log_robot(xyz, heading, active)
        if not feasible:
            self.rec.event(f"t = {t:.2f} s: no admissible input (infeasible)")
        self.pending.add(t, {f"sim/{k}": values[k] for k in SERIES})
        self.path_xyz.append(np.asarray(xyz, float))
        self.ticks += 1
        if self.ticks % self.flush_every == 0:
            self.pending.flush(self.rec)
        self.seconds += time.perf_counter() - start

    def close(self) -> dict:
        self.pending.flush(self.rec)
        if self.path_xyz:
            self.rec.robot_path(np.stack(self.path_xyz))
        path = self.rec.close()
        return {
            "recording": str(path),
            "frames": self.frames,
            "images": self.images,
            "ticks": self.ticks,
            "seconds_in_recorder": round(self.seconds, 3),
        }

    def abandon(self) -> None:
        self.rec.abandon()
