"""`rnbf view RUN`: a run folder, finished or interrupted, as one Rerun recording.

It reads only what the run wrote (run.json, log.jsonl, probe.jsonl, snapshots, the model, a
cbf-check beside it) and the run's dataset, so what was interrupted is shown up to where it
stopped. The floor mask is recomputed with the run's own segmenter and seed, frame by frame.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rnbf_cli.errors import ConfigError, InputError
from rnbf_cli.output import check_file_output
from rnbf_cli.runfolder import CHECK_DIR, LOG, PROBE, RECORDING, SNAPSHOTS, VIEW_CACHE
from rnbf_cli.viz import recording as R
from rnbf_cli.viz.scene import coarse_mesh, slice_plane, slice_values


@dataclass
class ViewOptions:
    out: Path | None = None  # default RUN/run.rrd
    above_floor: float | None = None  # the slice plane; default: the robot's height
    image_every: int = 1  # log every N-th frame's images (poses of every frame)
    check: Path | None = None  # a cbf-check report folder (default RUN/cbf-check, when there)
    spawn: bool = False
    force: bool = False

    def validate(self) -> None:
        if self.image_every < 1:
            raise ConfigError(f"--image-every must be >= 1 (got {self.image_every})")


def read_jsonl(path: Path) -> list[dict]:
    """The complete lines of a log (a run killed mid-write may end in a partial one)."""
    if not path.exists():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except ValueError:
            break
    return rows


def record_run(run_path: Path, opts: ViewOptions, on_step: Callable[[str, int], Callable[[], None]] | None = None) -> dict:
    from rnbf_cli.fields.run import Run

    opts.validate()
    run = Run(run_path)  # a non-run folder is the usual one-line error
    if run.is_tsdf:
        raise InputError(f"{run.path}: a TSDF baseline run has no training to view")
    out = Path(opts.out or run.path / RECORDING)
    check_file_output(out, opts.force, kind="Rerun recording", inputs=(run.path / LOG, run.model_file), accept=R.is_recording)
    R.import_rerun()
    ds = run.dataset()
    logs, probes = read_jsonl(run.path / LOG), read_jsonl(run.path / PROBE)
    t0 = run.start_time()
    rec = R.Recorder(out, name=f"{run.path.name}")
    try:
        counts = {"frames": _log_frames(rec, run, ds, logs, probes, opts, t0, on_step)}
        counts["updates"] = _log_scalars(rec, logs, probes, t0)
        counts[SNAPSHOTS] = _log_snapshots(rec, run, probes, opts, t0, on_step)
        counts["meshes"] = _log_final_meshes(rec, run, ds, probes)
        counts["check_ticks"] = _log_check(
            rec, Path(opts.check) if opts.check else run.path / CHECK_DIR, explicit=opts.check is not None
        )
    except BaseException:
        rec.abandon()
        raise
    rec.close()
    return {"recording": str(out), "status": run.meta.get("status"), **counts, "open": _open(out, opts.spawn)}


def _log_frames(rec, run, ds, logs, probes, opts, t0, on_step) -> dict:
    """Pose of every frame that arrived; images, depth and floor mask of every N-th."""
    from rnbf_cli.geometry.normals import depth_normals
    from rnbf_cli.perception.floor import make_floor

    cfg = run.config()
    last_t = max([r["t"] for r in probes] or [t0])
    n = run.frames_until(last_t)
    keyframes = {r["new_frame"] for r in logs if r.get("keyframe") and r.get("new_frame") is not None}
    seg = make_floor(cfg.floor, cfg.train.seed, run.up_axis(ds.poses))
    tick = on_step("frames", n) if on_step else (lambda: None)
    images = 0
    for i in range(n):
        f = ds[i]
        rec.at(f.timestamp - t0)
        rec.camera(f.intrinsics, f.pose)
        if i % opts.image_every == 0:
            mask = seg.mask(f.rgb, f.depth, f.pose, f.intrinsics, depth_normals(f.depth, f.intrinsics, f.pose))
            rec.images(f.rgb, f.depth, mask)
            images += 1
        if i in keyframes:
            rec.keyframe(i, f.pose[:3, 3])
        tick()
    return {"poses": n, "images": images, "keyframes": len(keyframes & set(range(n)))}


def _log_scalars(rec, logs, probes, t0) -> int:
    from rnbf_cli.sdf.run import LOSS_TERMS

    if logs:
        t = np.array([r["t"] - t0 for r in logs])
        u = np.array([r["update"] for r in logs])
        for term in (*LOSS_TERMS, "step_ms"):
            path = f"timing/{term}" if term == "step_ms" else f"losses/{term}"
            rec.scalar_columns(path, t, [r.get(term, np.nan) for r in logs], u)
        rec.scalar_columns("keyframes/count", t, [r["n_keyframes"] for r in logs], u)
    if probes:
        t = np.array([r["t"] - t0 for r in probes])
        u = np.array([r["update"] for r in probes])
        for key in ("robot_sdf", "camera_sdf"):
            rec.scalar_columns(f"probe/{key}", t, [r[key] for r in probes], u)
        rec.scalar_columns("probe/robot_grad_norm", t, [float(np.linalg.norm(r["robot_grad"])) for r in probes], u)
    return len(probes)


def _log_snapshots(rec, run, probes, opts, t0, on_step) -> int:
    """At each snapshot: the slice at the robot's height and a coarse mesh (cached)."""
    if not run.snapshots:
        return 0
    from rnbf_cli.export.run_export import Region

    lo, hi, _ = Region().resolve(run)
    robot = np.array([r["robot"] for r in probes]).reshape(-1, 3)
    spec = slice_plane(run.up_axis(run.dataset().poses), run.floor_plane(), opts.above_floor, robot, lo, hi)
    cache = run.path / VIEW_CACHE
    tick = on_step(SNAPSHOTS, len(run.snapshots)) if on_step else (lambda: None)
    for k, entry in enumerate(run.snapshots):
        field = run.field(snapshot=k)
        rec.at(entry["time"] - t0, entry["update"])
        rec.slice_image(R.slice_rgb(slice_values(field.query, spec)))
        stamp = int(run.snapshot_file(entry).stat().st_mtime_ns)
        mesh = coarse_mesh(field, lo, hi, cache / f"snapshot_{k:04d}_{stamp}.npz")
        if mesh is not None:
            rec.mesh(R.SNAPSHOT_MESH, *mesh)
        tick()
    return len(run.snapshots)


def _log_final_meshes(rec, run, ds, probes) -> list[str]:
    """The final model's coarse mesh (a complete run) and the dataset's ground-truth mesh."""
    from rnbf_cli.export.run_export import Region

    logged = []
    if run.model_file.exists():
        lo, hi, _ = Region().resolve(run)
        mesh = coarse_mesh(run.field(), lo, hi)
        if mesh is not None:
            rec.mesh(R.FINAL_MESH, *mesh, color=(120, 170, 230), static=True)
            logged.append("final")
    gt = ds.gt_mesh
    if gt and gt.exists():
        import trimesh

        m = trimesh.load(gt, force="mesh", process=False)
        rec.mesh(R.GT_MESH, m.vertices, m.faces, color=(200, 200, 200), static=True)
        logged.append("gt")
    return logged


def _log_check(rec, folder: Path, explicit: bool) -> int:
    """A cbf-check report: the robot's path and heading, inputs, h, clearance, markers."""
    from rnbf_cli.control.check import REPORT_JSON, TICKS

    ticks_file, summary_file = folder / TICKS, folder / REPORT_JSON
    if not (ticks_file.exists() and summary_file.exists()):
        if explicit:
            raise InputError(f"{folder}: not a cbf-check report (no {REPORT_JSON} and {TICKS})")
        return 0
    plane = json.loads(summary_file.read_text())["plane"]
    with np.load(ticks_file) as z:
        rec_ = {k: z[k] for k in z.files}
    o, e1, e2 = (np.asarray(plane[k], float) for k in ("origin", "e1", "e2"))
    xyz = o + rec_["x"][:, None] * e1 + rec_["y"][:, None] * e2
    heading = np.cos(rec_["theta"])[:, None] * e1 + np.sin(rec_["theta"])[:, None] * e2
    t = rec_["t"]
    for name, key in (
        ("h", "h"),
        ("v_nominal", "v_nom"),
        ("v_filtered", "v"),
        ("omega_nominal", "w_nom"),
        ("omega_filtered", "w"),
        ("true_clearance", "true"),
    ):
        rec.scalar_columns(f"check/{name}", t, rec_[key])
    rec.scalar_columns("check/intervention", t, rec_["active"].astype(float))
    rec.scalar_columns("check/infeasible", t, (~rec_["feasible"].astype(bool)).astype(float))
    rec.robot(t, xyz, heading, rec_["active"].astype(bool), ~rec_["feasible"].astype(bool))
    return int(len(t))


def _open(out: Path, spawn: bool) -> str:
    viewer = shutil.which("rerun")
    if spawn and viewer:
        import subprocess

        subprocess.Popen([viewer, str(out)], start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        return f"opened in the Rerun viewer ({viewer})"
    return f"open it with: rerun {out}" + ("" if viewer or not spawn else " (no viewer on PATH: pip install rerun-sdk)")
