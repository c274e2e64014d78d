"""One trial as an animation: what the camera saw, and the SDF the robot had learnt by then,
sliced at the camera's height, with the path so far. Read from the trial folder alone (its
ticks, dataset and run snapshots), so it can be drawn again for any finished trial.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from rnbf_cli.errors import InputError

FPS = 4.0  # a snapshot per simulated second (sim/maps.SNAPSHOT_EVERY_S): four times real speed
VMAX_M = 1.5  # the slice's colour range: what matters to the barrier is within a metre or so


def write_trial_movie(trial_dir: Path, scenario, out: Path, resolution: float = 0.05) -> int:
    """The animation (.gif or .mp4) of the learned trial in `trial_dir`; returns its frame count."""
    from rnbf_cli.export.slice import assemble_animation
    from rnbf_cli.fields.run import Run
    from rnbf_cli.sim.scenes import load_scene
    from rnbf_cli.sim.world import World

    trial_dir = Path(trial_dir)
    run = Run(trial_dir / "run")
    if run.is_tsdf or not run.snapshots:
        raise InputError(f"{trial_dir}: not a neural trial with snapshots; a movie shows the learnt SDF")
    ticks = np.load(trial_dir / "ticks.npz")
    world = World(load_scene(scenario.scene, scenario.up, scenario.floor_height), scenario)
    plane = _plane(world, ticks, scenario, resolution)
    ds = run.dataset()
    with tempfile.TemporaryDirectory() as scratch:
        pngs = []
        for k, snap in enumerate(run.snapshots):
            t = float(snap["time"]) - run.start_time()
            png = Path(scratch) / f"{k:04d}.png"
            _draw(png, run.field(snapshot=k), plane, ticks, ds, t, scenario.name)
            pngs.append(png)
        assemble_animation(pngs, out, fps=FPS)
    return len(pngs)


def _plane(world, ticks, scenario, resolution: float) -> dict:
    """A floor-plan grid around the path, start and goal, lifted to the camera's height."""
    xy = np.stack([ticks["x"], ticks["y"]], 1)
    pts = np.concatenate([xy, [scenario.start[:2], scenario.goal]])
    lo, hi = pts.min(0) - 1.5, pts.max(0) + 1.5
    gx, gy = np.meshgrid(np.arange(lo[0], hi[0], resolution), np.arange(lo[1], hi[1], resolution), indexing="xy")
    base = world.frame.to_world(np.stack([gx.ravel(), gy.ravel()], 1))
    points = (base + scenario.camera.height * world.frame.up).astype(np.float32)
    world.at(0.0)
    truth = world.parametric.sdf(points).reshape(gx.shape)  # the scene at t = 0, for reference
    return {"points": points, "shape": gx.shape, "extent": (lo[0], hi[0], lo[1], hi[1]), "xy": xy, "truth": truth}


def _draw(png: Path, field, plane: dict, ticks, ds, t: float, name: str) -> None:
    from matplotlib.colors import TwoSlopeNorm

    from rnbf_cli.plots import save_png, subplots

    sdf = field.sdf(plane["points"]).reshape(plane["shape"])
    now = ticks["t"] <= t + 1e-9
    i = max(0, int(np.searchsorted(ds.timestamps, ds.timestamps[0] + t + 1e-9, side="right")) - 1)
    fig, (cam, top) = subplots(1, 2, figsize=(10, 4.2), dpi=90, gridspec_kw={"width_ratios": [1, 1.4]})
    cam.imshow(ds[i].rgb)
    cam.set_title(f"camera, t = {t:.1f} s")
    cam.axis("off")
    im = top.imshow(
        sdf,
        origin="lower",
        extent=plane["extent"],
        cmap="RdBu",
        norm=TwoSlopeNorm(vmin=-VMAX_M, vcenter=0.0, vmax=VMAX_M),
        interpolation="nearest",
    )
    if sdf.min() < 0 < sdf.max():
        top.contour(sdf, levels=[0.0], colors="k", linewidths=1.2, extent=plane["extent"], origin="lower")
    top.contour(
        plane["truth"], levels=[0.0], colors="0.45", linewidths=0.9, linestyles="--", extent=plane["extent"], origin="lower"
    )  # the true surfaces at this height
    xy = plane["xy"][now]
    top.plot(xy[:, 0], xy[:, 1], "-", color="magenta", lw=1.5)
    if len(xy):
        top.plot(*xy[-1], "o", color="magenta", ms=6)
    fig.colorbar(im, ax=top, label="learnt SDF at camera height (m)")
    top.set_title(f"{name}: learnt zero level (black), true surfaces (dashed)", fontsize=9)
    top.set_xlabel("x (m)")
    top.set_ylabel("y (m)")
    top.set_aspect("equal")
    fig.tight_layout()
    save_png(fig, png)
