"""The surface residual: how far from zero a field is at measured surface points it never saw.

Real recordings have no ground-truth mesh, but their depth is a measurement of the surface: a
good field is ~0 at the back-projected depth of a frame, and a frame the run did not train on
(held out by timestamp) tests the field, not its memory of that frame. `rnbf eval --holdout`
reports the mean |SDF| there (and its signed mean: positive = the surface is seen as farther
than it is, the unsafe side), for runs of any method, side by side with the TSDF.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rnbf_cli.errors import InputError

RESIDUAL_JSON = "residual.json"  # the report folder's marker
STRIDE = 4  # every 4th pixel along each image axis: ~19k points of a 640x480 frame


def held_out_frames(holdout, trained_stamps: np.ndarray, tol: float = 1e-4) -> list[int]:
    """Indices of `holdout` frames whose timestamps are not among the run's training frames."""
    stamps = np.asarray(holdout.timestamps, float)
    trained = np.asarray(trained_stamps, float)
    nearest = np.abs(stamps[:, None] - trained[None, :]).min(axis=1)  # recordings: thousands of frames at most
    return [int(i) for i in np.flatnonzero(nearest > tol)]


def surface_residual(field, holdout, frames: list[int], max_depth: float) -> dict:
    """Mean |SDF| and signed mean at the held-out frames' depth points (within max_depth)."""
    from rnbf_cli.geometry.camera import backproject

    intr = holdout.intrinsics.scaled(1.0 / STRIDE)
    per_frame, values = [], []  # in the frames' order: time
    for i in frames:
        d = holdout.depth(i)[::STRIDE, ::STRIDE][: intr.height, : intr.width]
        d = np.where(d < max_depth, d, 0.0)
        s = field.query(backproject(d, intr, holdout.poses[i]))[0]
        per_frame.append(float(np.abs(s).mean()) if len(s) else float("nan"))
        values.append(s)
    s = np.concatenate(values) if values else np.zeros(0)
    return {
        "frames": len(frames),
        "points": int(len(s)),
        "mean_abs": float(np.abs(s).mean()),
        "median_abs": float(np.median(np.abs(s))),
        "signed": float(s.mean()),
        "per_frame_mean_abs": per_frame,
        "by_third": [float(np.abs(np.concatenate(v)).mean()) if v else None for v in _thirds(values)],
    }


def _thirds(values: list) -> list[list]:
    """The per-frame values split into the first, middle and last third of the held-out frames."""
    n = len(values)
    return [values[k * n // 3 : (k + 1) * n // 3] for k in range(3)]


def residual_run(run_path: Path, holdout) -> dict:
    from rnbf_cli.fields.run import Run

    run = Run(run_path)
    frames = held_out_frames(holdout, run.dataset().timestamps)
    if not frames:
        raise InputError(f"{holdout.root}: every frame has a timestamp the run {run_path} trained on; nothing is held out")
    cfg = run.config()
    out = surface_residual(run.field(), holdout, frames, cfg.sampling.max_depth)
    return {
        "run": str(run_path),
        "method": "tsdf" if run.is_tsdf else "neural",
        "encoding": None if run.is_tsdf else cfg.model.encoding,
        "updates": run.meta.get("updates"),
        "wall_s": run.meta.get("wall_s"),
        "real_time_factor": run.meta.get("real_time_factor"),
    } | out


def residual_report(runs: list[Path], holdout_path: Path, out: Path, force: bool = False, on_run=None) -> dict:
    """Score each run on the held-out frames; write residual.json, residual.md and a bar chart."""
    from rnbf_cli.dataset.store import Dataset
    from rnbf_cli.output import output_dir

    holdout = Dataset(holdout_path)
    with output_dir(out, force, marker=RESIDUAL_JSON, kind="residual report", inputs=(*runs, holdout_path)) as tmp:
        results = []
        for r in runs:
            results.append(residual_run(r, holdout))
            if on_run:
                on_run()
        _write_residual(tmp, holdout_path, results)
    return {"runs": results, "report": str(Path(out) / "residual.md")}


def _write_residual(out: Path, holdout_path: Path, results: list[dict]) -> None:
    from rnbf_cli.io import atomic_write_json, atomic_write_text

    atomic_write_json(out / RESIDUAL_JSON, {"holdout": str(holdout_path), "runs": results})
    lines = [
        "# Surface residual on held-out frames",
        "",
        f"held-out dataset: `{holdout_path}`",
        "",
        "| run | method | updates | frames | mean abs SDF (cm) | median (cm) | signed (cm) |",
        "|---|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {Path(r['run']).name} | {r['method']}{'/' + r['encoding'] if r['encoding'] else ''} | {r['updates']} | "
        f"{r['frames']} | {100 * r['mean_abs']:.2f} | {100 * r['median_abs']:.2f} | {100 * r['signed']:+.2f} |"
        for r in results
    ]
    from rnbf_cli.plots import save_png, subplots

    fig, ax = subplots(figsize=(max(4, 1.2 * len(results)), 3))
    ax.bar([Path(r["run"]).name for r in results], [100 * r["mean_abs"] for r in results])
    ax.set_ylabel("mean |SDF| at held-out depth (cm)")
    ax.tick_params(axis="x", rotation=30)
    fig.tight_layout()
    png = save_png(fig, out / "residual.png")
    atomic_write_text(out / "residual.md", "\n".join(lines) + f"\n\n![residual]({png.name})\n")
