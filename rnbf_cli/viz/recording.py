"""The entity layout of an rnbf Rerun recording, and the calls that log each kind of thing.

One `Recorder` is used by `rnbf view` (a finished or interrupted run, read back from its folder)
and by `rnbf train --rerun` (live), so both recordings have the same paths:

    world/camera               pose per frame (Transform3D); world/camera/image: the pinhole
    world/camera/image/rgb     colour, .../depth (metres), .../floor (the floor mask, segmentation)
    world/keyframes            the keyframes' camera positions so far; events: keyframe markers
    field/slice                the SDF slice at each snapshot (image, zero level in black)
    world/mesh/snapshot        the snapshot's coarse mesh; world/mesh/final, world/mesh/gt
    losses/<term>, timing/step_ms, probe/<value>   scalars per training update
    check/<value>, world/robot  a cbf-check: inputs, h, clearance, path and heading
    sim/<value>, world/robot    a simulation trial (rnbf simulate --rerun), live

Timelines: `replay` (seconds from the first frame) everywhere, and `update` (the training
update index) on what an update produced.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from rnbf_cli.errors import ConfigError

REPLAY, UPDATE = "replay", "update"
CAMERA, IMAGE = "world/camera", "world/camera/image"
RGB, DEPTH, FLOOR = f"{IMAGE}/rgb", f"{IMAGE}/depth", f"{IMAGE}/floor"
KEYFRAMES, EVENTS, SLICE = "world/keyframes", "events", "field/slice"
SNAPSHOT_MESH, FINAL_MESH, GT_MESH = "world/mesh/snapshot", "world/mesh/final", "world/mesh/gt"
ROBOT, ROBOT_PATH = "world/robot", "world/robot/path"


def import_rerun():
    try:
        import rerun as rr
    except ImportError:
        raise ConfigError("a Rerun recording needs rerun-sdk: pip install 'rnbf[view]' (or make setup EXTRAS=view)") from None
    return rr


class Recorder:
    """A Rerun recording written to `path`: via a temp name renamed in `close`, or with `live`
    straight to `path`, so a viewer can follow the file as it grows (what was recorded stays,
    also when the run is interrupted)."""

    def __init__(self, path: Path, name: str, live: bool = False):
        self.rr = rr = import_rerun()
        self.path, self.live = Path(path), live
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = self.path if live else self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        self.rec = rr.RecordingStream("rnbf", recording_id=name)
        self.rec.save(str(self.tmp))
        self.keyframe_positions: list[np.ndarray] = []
        self.rec.log(FLOOR, rr.AnnotationContext([(0, "other", (0, 0, 0, 0)), (1, "floor", (40, 200, 80, 140))]), static=True)

    def at(self, t: float, update: int | None = None) -> None:
        self.rec.reset_time()
        self.rec.set_time(REPLAY, duration=float(t))
        if update is not None:
            self.rec.set_time(UPDATE, sequence=int(update))

    def camera(self, intrinsics, pose: np.ndarray) -> None:
        rr, K = self.rr, intrinsics
        self.rec.log(CAMERA, rr.Transform3D(translation=pose[:3, 3], mat3x3=pose[:3, :3]))
        self.rec.log(
            IMAGE,
            rr.Pinhole(
                image_from_camera=[[K.fx, 0, K.cx], [0, K.fy, K.cy], [0, 0, 1]],
                resolution=[K.width, K.height],
                camera_xyz=rr.ViewCoordinates.RDF,
            ),
        )

    def images(self, rgb: np.ndarray | None, depth: np.ndarray, floor: np.ndarray | None) -> None:
        rr = self.rr
        if rgb is not None:
            self.rec.log(RGB, rr.Image(rgb))
        self.rec.log(DEPTH, rr.DepthImage(depth.astype(np.float32), meter=1.0))
        if floor is not None:
            self.rec.log(FLOOR, rr.SegmentationImage(floor.astype(np.uint8)))

    def keyframe(self, frame: int, position: np.ndarray) -> None:
        self.keyframe_positions.append(np.asarray(position, np.float32))
        self.rec.log(KEYFRAMES, self.rr.Points3D(np.stack(self.keyframe_positions), radii=0.03, colors=(255, 160, 0)))
        self.rec.log(EVENTS, self.rr.TextLog(f"frame {frame} became a keyframe", level="INFO"))

    def scalar_columns(self, path: str, t, values, updates=None) -> None:
        """A whole series at once (an offline recording): far cheaper than a log call per row.
        Non-finite values are left out."""
        rr = self.rr
        values = np.asarray(values, float)
        ok = np.isfinite(values)
        idx = [rr.TimeColumn(REPLAY, duration=np.asarray(t, float)[ok])]
        if updates is not None:
            idx.append(rr.TimeColumn(UPDATE, sequence=np.asarray(updates, np.int64)[ok]))
        self.rec.send_columns(path, indexes=idx, columns=rr.Scalars.columns(scalars=values[ok]))

    def slice_image(self, rgb: np.ndarray) -> None:
        self.rec.log(SLICE, self.rr.Image(rgb))

    def mesh(self, path: str, vertices, faces, color=(180, 180, 200), static: bool = False) -> None:
        self.rec.log(
            path,
            self.rr.Mesh3D(
                vertex_positions=np.asarray(vertices, np.float32),
                triangle_indices=np.asarray(faces, np.uint32),
                albedo_factor=color,
            ),
            static=static,
        )

    def log_robot(self, xyz, heading, active: bool) -> None:
        """The robot at the current time: its position and a 0.4 m heading arrow, red while the
        filter intervenes, blue otherwise."""
        color = (230, 60, 40) if active else (40, 140, 230)
        self.rec.log(ROBOT, self.rr.Arrows3D(origins=[xyz], vectors=[0.4 * np.asarray(heading)], colors=color))

    def event(self, text: str) -> None:
        self.rec.log(EVENTS, self.rr.TextLog(text, level="WARN"))

    def robot_path(self, xyz) -> None:
        self.rec.log(ROBOT_PATH, self.rr.LineStrips3D([np.asarray(xyz, np.float32)], colors=(90, 90, 90)), static=True)

    def robot(self, t, xyz, heading, active, infeasible) -> None:
        """The checked robot: its whole path (static), and per tick its position and heading,
        red while the filter intervenes; infeasible ticks are marked in the event log."""
        self.robot_path(xyz)
        for k in range(len(t)):
            self.at(float(t[k]))
            self.log_robot(xyz[k], heading[k], bool(active[k]))
            if infeasible[k]:
                self.event(f"cbf-check tick {k}: no admissible input (infeasible)")

    def close(self) -> Path:
        self.rec.flush()
        self.rec.disconnect()
        if not self.live:
            os.replace(self.tmp, self.path)
        return self.path

    def abandon(self) -> None:
        self.rec.disconnect()
        if not self.live:
            self.tmp.unlink(missing_ok=True)


def is_recording(path: Path) -> bool:
    """Whether the file at `path` is a Rerun recording (its magic bytes), so --force replaces
    only such files."""
    with open(path, "rb") as fh:
        return fh.read(3) == b"RRF"


class ScalarColumns:
    """Scalars gathered row by row and sent as one column per series (`Recorder.scalar_columns`):
    what the live recorders do instead of a log call per value."""

    def __init__(self):
        self.rows: dict[str, tuple[list, list, list]] = {}  # path -> (replay t, update, value)

    def add(self, t: float, values: dict, update: int | None = None) -> None:
        for path, v in values.items():
            col = self.rows.setdefault(path, ([], [], []))
            col[0].append(t)
            if update is not None:
                col[1].append(update)
            col[2].append(np.nan if v is None else float(v))

    def flush(self, rec: "Recorder") -> None:
        for path, (t, u, v) in self.rows.items():
            rec.scalar_columns(path, t, v, u or None)
        self.rows = {}


def slice_rgb(sdf: np.ndarray, vmax: float = 1.0) -> np.ndarray:
    """The slice as a diverging heat map (blue free, red inside), the zero level in black."""
    from matplotlib import colormaps

    img = colormaps["RdBu"](0.5 + 0.5 * np.clip(sdf / vmax, -1, 1))[..., :3]
    zero = np.zeros_like(sdf, bool)
    zero[:-1] |= np.signbit(sdf[:-1]) != np.signbit(sdf[1:])
    zero[:, :-1] |= np.signbit(sdf[:, :-1]) != np.signbit(sdf[:, 1:])
    img[zero] = 0.0
    return (255 * img).astype(np.uint8)[::-1]  # row 0 at the top: the second axis points up
