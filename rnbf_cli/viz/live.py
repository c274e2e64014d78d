"""`rnbf train --rerun FILE`: the same recording as `rnbf view`, logged while training runs.

Scalars go out every update (a few microseconds each: Rerun batches and writes them on its own
thread). Images, depth and the floor mask are logged at most every `image_every_s` of replay and
the SDF slice every `slice_every_s`, so a training update is never held up by the viewer.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rnbf_cli.sdf.run import LOSS_TERMS, TrainingObserver
from rnbf_cli.viz import recording as R
from rnbf_cli.viz.scene import slice_plane, slice_values


class LiveRecorder(TrainingObserver):
    def __init__(self, path: Path, dataset, up, image_every_s: float = 1.0, slice_every_s: float = 2.0):
        self.rec = R.Recorder(path, name=f"train-{Path(path).stem}")
        self.t0 = float(dataset.timestamps[0])
        self.up = np.asarray(up, float)
        self.lo, self.hi = _camera_box(dataset.poses)
        self.image_every_s, self.slice_every_s = image_every_s, slice_every_s
        self.next_image, self.next_slice = -np.inf, 0.0
        self.updates = self.images = self.slices = 0

    def frame(self, t: float, frame, added: dict, floor_mask_bits) -> None:
        rel = t - self.t0
        self.rec.at(rel)
        self.rec.camera(frame.intrinsics, frame.pose)
        if added.get("keyframe"):
            self.rec.keyframe(frame.index, frame.pose[:3, 3])
        if rel >= self.next_image:
            h, w = frame.depth.shape
            mask = None if floor_mask_bits is None else np.unpackbits(floor_mask_bits)[:h * w].reshape(h, w)
            self.rec.images(frame.rgb, frame.depth, mask)
            self.images += 1
            self.next_image = rel + self.image_every_s

    def update(self, update: int, t: float, line: dict | None, probe: dict, sdf) -> None:
        rel = t - self.t0
        self.rec.at(rel, update)
        values = {"probe/robot_sdf": probe["robot_sdf"], "probe/camera_sdf": probe["camera_sdf"],
                  "probe/robot_grad_norm": float(np.linalg.norm(probe["robot_grad"]))}
        if line is not None:
            values |= {f"losses/{k}": line[k] for k in LOSS_TERMS if k in line}
            values |= {"timing/step_ms": line["step_ms"], "keyframes/count": line["n_keyframes"]}
        self.rec.scalars(values)
        self.updates += 1
        if rel >= self.next_slice:
            plane = getattr(sdf.floor, "plane", None)
            spec = slice_plane(self.up, plane, None, np.asarray([probe["robot"]]), self.lo, self.hi)
            self.rec.slice_image(R.slice_rgb(slice_values(sdf.query, spec)))
            self.slices += 1
            self.next_slice = rel + self.slice_every_s

    def close(self) -> dict:
        path = self.rec.close()
        return {"recording": str(path), "updates": self.updates, "images": self.images, "slices": self.slices}

    def abandon(self) -> None:
        self.rec.abandon()


def _camera_box(poses: np.ndarray, reach: float = 3.0):
    """Where the slice can show anything: the cameras' box, widened by a depth camera's reach."""
    c = np.asarray(poses)[:, :3, 3]
    return c.min(0) - reach, c.max(0) + reach
