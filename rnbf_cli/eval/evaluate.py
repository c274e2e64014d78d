"""Evaluate runs against a ground-truth mesh: the numbers behind `rnbf eval`."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from rnbf_cli.errors import ConfigError, InputError
from rnbf_cli.eval.gt import MeshGT, gt_gradient, label_volume, run_ground_truth, signed_along_rays
from rnbf_cli.eval.metrics import cosine_distance, mesh_metrics, sdf_errors


def visible_samples(gt: MeshGT, ds, frames, every: int, per_frame: int, seed: int = 0):
    """The visible region's scored points, on the rays of every `every`-th of `frames`, in frame
    order: (points (N, 3), signed distance to the surfaces `frames` observed, to the whole mesh,
    the observed surfaces, the frame each point was seen from)."""
    obs = gt.observed(ds.poses[frames], ds.intrinsics)
    pts, whole, source = signed_along_rays(gt, ds, frames[::every], per_frame=per_frame, seed=seed)
    return pts, np.sign(whole) * obs.unsigned_distance(pts), whole, obs, source


PARTS = 6  # the visible region's error is also given per sixth of the sequence


def by_part(sdf: np.ndarray, true: np.ndarray, source: np.ndarray, frames, parts: int = PARTS) -> list[dict]:
    """L1, signed error and the share over by 5 cm for the points seen in each 1/parts of the
    sequence (by the frame that saw them): a field that forgets what the camera passed scores
    its early parts worse than its late ones."""
    position = np.searchsorted(np.asarray(frames), source)
    part = np.minimum(position * parts // max(len(frames), 1), parts - 1)
    out = []
    for k in range(parts):
        e = sdf_errors(sdf[part == k], true[part == k])
        vals = {key: e[key] if np.isfinite(e[key]) else None for key in ("l1", "signed", "overestimated_5cm")}
        out.append({"part": k, "n": e["n"]} | vals)  # None: no point of this part was scored
    return out


def visible_region(field, gt: MeshGT, ds, frames, every: int, per_frame: int, seed: int = 0) -> dict:
    """SDF error on the visible region, against observed surfaces (main figure) and the whole mesh."""
    pts, observed, whole, obs, source = visible_samples(gt, ds, frames, every, per_frame, seed)
    sign = np.sign(whole)
    sdf, grad = field.query(pts)
    far = np.abs(observed) > 0.02  # central differences need room on both sides
    g_true = gt_gradient(obs, pts[far], sign[far])
    return {
        "observed": sdf_errors(sdf, observed),
        "whole_mesh": sdf_errors(sdf, whole),
        "observed_by_sixth": by_part(sdf, observed, source, frames),
        "grad_cosine_distance": cosine_distance(grad[far], g_true),
        "points": int(len(pts)),
    }


def observed_volume(field, gt: MeshGT, ds, frames, voxel: float = 0.1, max_points: int = 60_000) -> dict:
    from rnbf_cli.export.grid import Grid, observed_bounds
    from rnbf_cli.geometry.camera import backproject

    obs_pts = np.concatenate(
        [
            backproject(ds.depth(i)[::4, ::4], ds.intrinsics.scaled(0.25), ds.poses[i])
            for i in frames[:: max(1, len(frames) // 20)]
        ]
    )
    lo, hi = observed_bounds(obs_pts, 0.1)
    g = Grid.from_bounds(lo, hi, voxel)
    pts = g.points(0, int(np.prod(g.shape)))
    if len(pts) > max_points:
        pts = pts[np.random.default_rng(0).choice(len(pts), max_points, replace=False)]
    lab = label_volume(gt, pts, ds.poses[frames][:: max(1, len(frames) // 30)], ds.intrinsics)
    keep = lab != 0
    pts, lab = pts[keep], lab[keep]
    true = lab * gt.observed(ds.poses[frames], ds.intrinsics).unsigned_distance(pts)
    return sdf_errors(field.query(pts)[0], true) | {"voxel": voxel}


def barrier_at_robot(field, gt: MeshGT, ds, offset, frames) -> dict:
    """What the controller sees: the barrier value and gradient direction at the robot positions
    (each frame's camera position plus the run's probe offset). Against the whole mesh, the
    figure a robot lives with; against the surfaces `frames` observed, the field's own error (the
    nearest surface of the whole mesh is often one the camera never faced, such as a wall behind)."""
    pts = ds.poses[:, :3, 3] + np.asarray(offset, float)
    sdf, grad = field.query(pts)

    def against(renderer) -> dict:
        true = renderer.unsigned_distance(pts)
        g_true = gt_gradient(renderer, pts, np.ones(len(pts)))
        norms = np.maximum(np.linalg.norm(grad, axis=1) * np.linalg.norm(g_true, axis=1), 1e-12)
        cos = np.clip((grad * g_true).sum(1) / norms, -1, 1)
        return {
            "value_l1": float(np.abs(sdf - true).mean()),
            "value_signed": float((sdf - true).mean()),
            "gradient_angle_deg": float(np.degrees(np.arccos(cos)).mean()),
        }

    return {"positions": int(len(pts)), **against(gt.full), "observed": against(gt.observed(ds.poses[frames], ds.intrinsics))}


def mesh_quality(field, gt: MeshGT, ds, frames, voxel: float = 0.03, n: int = 100_000) -> dict:
    import trimesh

    from rnbf_cli.export.grid import Grid, observed_bounds, sample_field
    from rnbf_cli.export.mesh import extract_mesh
    from rnbf_cli.geometry.camera import backproject

    obs_pts = np.concatenate(
        [backproject(ds.depth(i)[::2, ::2], ds.intrinsics.scaled(0.5), ds.poses[i]) for i in frames[:: max(1, len(frames) // 40)]]
    )
    lo, hi = observed_bounds(obs_pts, 0.1)
    grid = Grid.from_bounds(lo, hi, voxel)
    ours = extract_mesh(sample_field(field, grid), grid)
    from rnbf_cli.geometry.nearest import NearestPoints

    tree = NearestPoints(obs_pts)
    gt_mesh = trimesh.Trimesh(np.asarray(gt.mesh.vertices), np.asarray(gt.mesh.triangles), process=False)
    return mesh_metrics(ours, gt_mesh, 0.05, n, crop=lambda p: tree.query(p)[0] < 0.05)


def error_map(field, gt: MeshGT, ds, frames, up: np.ndarray, png: Path, voxel: float = 0.04) -> None:
    """|SDF error| on a horizontal slice at the cameras' mean height, over observed space only."""
    from rnbf_cli.export.grid import observed_bounds
    from rnbf_cli.export.slice import SliceSpec
    from rnbf_cli.plots import save_png, subplots

    cams = ds.poses[frames, :3, 3]
    lo, hi = observed_bounds(cams, 2.0)
    height = float((cams @ (np.asarray(up, float) / np.linalg.norm(up))).mean())
    spec = SliceSpec.on_plane(up, 0.0, height, lo, hi, voxel)  # the top-down frame of slices and cbf-check
    pts = spec.points()
    lab = label_volume(gt, pts, ds.poses[frames][:: max(1, len(frames) // 30)], ds.intrinsics)
    true = lab * gt.observed(ds.poses[frames], ds.intrinsics).unsigned_distance(pts)
    err = np.where(lab != 0, np.abs(field.query(pts)[0] - true), np.nan).reshape(spec.shape)
    ext = [spec.lo[0], spec.lo[0] + (spec.shape[0] - 1) * voxel, spec.lo[1], spec.lo[1] + (spec.shape[1] - 1) * voxel]
    fig, ax = subplots(figsize=(6, 5), dpi=110)
    im = ax.imshow(100 * err.T, origin="lower", extent=ext, cmap="magma", vmin=0, vmax=20)
    fig.colorbar(im, ax=ax, label="|SDF error| (cm); blank = unobserved")
    tr = spec.project(cams)
    ax.plot(tr[:, 0], tr[:, 1], "-", color="cyan", lw=1)
    ax.set_xlabel("plane x (m)")
    ax.set_ylabel("plane y (m)")
    ax.set_title(f"error map at the cameras' mean height ({height:.2f} m along up)")
    fig.tight_layout()
    save_png(fig, png)


def evaluate_run(
    run_path: Path,
    gt_path: Path | None,
    *,
    over_time: bool = False,
    every: int = 5,
    per_frame: int = 400,
    with_mesh: bool = True,
    error_map_png: Path | None = None,
) -> dict:
    from rnbf_cli.fields.run import Run

    run = Run(run_path)
    ds = run.dataset()
    gt = run_ground_truth(run, gt_path)
    tsdf = run.is_tsdf
    if over_time and not run.snapshots and not tsdf:
        raise InputError(f"{run_path}: --over-time needs snapshots; train with --snapshot-every S")
    cfg = run.config()
    field = run.field()
    frames = np.arange(len(ds))
    loss = cfg.loss.near_surface + (f" {cfg.loss.huber_delta:g}" if cfg.loss.near_surface == "huber" else "")
    out = {
        "run": str(run_path),
        "gt": str(gt.path),
        "method": "tsdf" if tsdf else "neural",
        "loss": "tsdf" if tsdf else loss,
        "floor": cfg.floor.method,
        "seed": cfg.train.seed,
        "wall_s": run.meta.get("wall_s"),
        "updates": run.meta.get("updates"),
        "memory_bytes": run.meta.get("grid_bytes")
        if tsdf
        else int(sum(p.numel() * p.element_size() for p in field.model.parameters())),
        "visible": visible_region(field, gt, ds, frames, every, per_frame),
        "volume": observed_volume(field, gt, ds, frames),
        "barrier": barrier_at_robot(field, gt, ds, cfg.train.probe_offset, frames),
    }
    if with_mesh:
        out["mesh"] = mesh_quality(field, gt, ds, frames)
    if error_map_png is not None:
        error_map(field, gt, ds, frames, run.up_axis(ds.poses), error_map_png)
        out["error_map"] = str(error_map_png)
    if over_time and not tsdf:
        out["over_time"] = error_over_time(run, gt, every, per_frame)
    return out


def error_over_time(run, gt: MeshGT, every: int, per_frame: int) -> list[dict]:
    """The visible-region error of every snapshot, on the frames seen by its time."""
    ds = run.dataset()
    t0 = float(ds.timestamps[0])
    series = []
    for s in run.snapshots:
        f = run.field(snapshot=s["snapshot"])
        fr = np.arange(run.frames_until(s["time"]))
        v = visible_region(f, gt, ds, fr, max(1, every), per_frame // 2)
        series.append(
            {
                "time_s": s["time"] - t0,
                "frames_seen": int(len(fr)),
                "l1": v["observed"]["l1"],
                "l1_whole_mesh": v["whole_mesh"]["l1"],
                "grad_cosine_distance": v["grad_cosine_distance"],
            }
        )
    return series


def evaluate_runs(
    runs: list[Path],
    gt: Path | None,
    out: Path,
    *,
    over_time: bool = False,
    every: int = 5,
    per_frame: int = 400,
    with_mesh: bool = True,
    force: bool = False,
    on_run: Callable[[], None] | None = None,
) -> dict:
    """Evaluate runs side by side and write the report folder (metrics.json, report.md, plots)."""
    from rnbf_cli.eval.report import METRICS_JSON, REPORT_FILES, error_map_name, write_report
    from rnbf_cli.output import output_dir

    if every < 1 or per_frame < 1:
        raise ConfigError(f"--every and --per-frame must be >= 1 (got {every} and {per_frame})")
    out = Path(out)
    with output_dir(out, force, marker=METRICS_JSON, kind="evaluation report", inputs=(*runs, gt), own=REPORT_FILES) as tmp:
        results = []
        for k, r in enumerate(runs):
            results.append(
                evaluate_run(
                    r,
                    gt,
                    over_time=over_time,
                    every=every,
                    per_frame=per_frame,
                    with_mesh=with_mesh,
                    error_map_png=tmp / error_map_name(k, r),
                )
            )
            if results[-1].get("error_map"):  # named where the report will lie
                results[-1]["error_map"] = str(out / error_map_name(k, r))
            if on_run:
                on_run()
        written = write_report(results, tmp, named=out)
    return {"runs": results, **written}
