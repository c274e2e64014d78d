"""`rnbf train --rerun FILE`: the same recording as `rnbf view`, logged while training runs.

Scalars are gathered every update and sent as columns every `flush_every` updates (and at the
end): one call per series instead of one per value and per update, so the recording's own
threads wake up rarely on a machine with two cores. Images, depth and the floor mask are logged at most every `image_every_s`
of replay and the SDF slice every `slice_every_s`, so a training update is never held up by
the viewer.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from rnbf_cli.sdf.run import LOSS_TERMS, TrainingObserver
from rnbf_cli.viz import recording as R
from rnbf_cli.viz.scene import slice_plane, slice_values


class LiveRecorder(TrainingObserver):
    wants_color = True  # it logs the colour images

    def __init__(self, path: Path, dataset, up, image_every_s: float = 1.0, slice_every_s: float = 2.0, flush_every: int = 50):
        self.rec = R.Recorder(path, name=f"train-{Path(path).stem}", live=True)
        self.t0 = float(dataset.timestamps[0])
        self.up = np.asarray(up, float)
        self.lo, self.hi = _camera_box(dataset.poses)
        self.image_every_s, self.slice_every_s = image_every_s, slice_every_s
        self.next_image, self.next_slice = -np.inf, 0.0
        self.updates = self.images = self.slices = 0
        self.flush_every = flush_every
        self.pending = R.ScalarColumns()
        self.seconds = 0.0  # spent in this recorder's calls: what the recording costs the training loop

    def frame(self, t: float, frame, added: dict, floor_mask_bits) -> None:
        start = time.perf_counter()
        self._frame(t - self.t0, frame, added, floor_mask_bits)
        self.seconds += time.perf_counter() - start

    def update(self, update: int, t: float, line: dict | None, probe: dict, sdf) -> None:
        start = time.perf_counter()
        self._update(update, t - self.t0, line, probe, sdf)
        self.seconds += time.perf_counter() - start

    def _frame(self, rel: float, frame, added: dict, floor_mask_bits) -> None:
        self.rec.at(rel)
        self.rec.camera(frame.intrinsics, frame.pose)
        if added.get("keyframe"):
            self.rec.keyframe(frame.index, frame.pose[:3, 3])
        if rel >= self.next_image:
            h, w = frame.depth.shape
            mask = None if floor_mask_bits is None else np.unpackbits(floor_mask_bits)[: h * w].reshape(h, w)
            self.rec.images(frame.rgb, frame.depth, mask)
            self.images += 1
            self.next_image = rel + self.image_every_s

    def _update(self, update: int, rel: float, line: dict | None, probe: dict, sdf) -> None:
        self.rec.at(rel, update)
        values = {
            "probe/robot_sdf": probe["robot_sdf"],
            "probe/camera_sdf": probe["camera_sdf"],
            "probe/robot_grad_norm": float(np.linalg.norm(probe["robot_grad"])),
        }
        if line is not None:
            values |= {f"losses/{k}": line[k] for k in LOSS_TERMS if k in line}
            values |= {"timing/step_ms": line["step_ms"], "keyframes/count": line["n_keyframes"]}
        self.pending.add(rel, values, update)
        self.updates += 1
        if self.updates % self.flush_every == 0:
            self.pending.flush(self.rec)
        if rel >= self.next_slice:
            plane = getattr(sdf.floor, "plane", None)
            spec = slice_plane(self.up, plane, None, np.asarray([probe["robot"]]), self.lo, self.hi)
            self.rec.slice_image(R.slice_rgb(slice_values(sdf.query, spec)))
            self.slices += 1
            self.next_slice = rel + self.slice_every_s

    def close(self) -> dict:
        start = time.perf_counter()
        self.pending.flush(self.rec)
        path = self.rec.close()
        self.seconds += time.perf_counter() - start
        return {
            "recording": str(path),
            "updates": self.updates,
            "images": self.images,
            "slices": self.slices,
            "seconds_in_recorder": round(self.seconds, 3),
        }

    def abandon(self) -> None:
        self.rec.abandon()


def _camera_box(poses: np.ndarray, reach: float = 3.0):
    """Where the slice can show anything: the cameras' box, widened by a depth camera's reach."""
    c = np.asarray(poses)[:, :3, 3]
    return c.min(0) - reach, c.max(0) + reach
