"""One controller tick of a `seen` trial, drawn from above: what the learned field says over the
robot's height band (the body barrier on it), what the memory has seen free, and the robot.
The README's figure: `python scripts/barrier_figure.py` (about a minute on 2 cores)."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


class _Stop(Exception):
    pass


class _Snapshot:
    """A trial observer that keeps the trial's state at the first tick at or after `at` seconds."""

    def __init__(self, at: float):
        self.at, self.trial, self.kept = at, None, None

    def frame(self, t, frame) -> None:
        pass

    def tick(self, t, xyz, forward, values, active, feasible) -> None:
        if t + 1e-9 >= self.at:
            self.kept = (t, self.trial.state.copy(), dict(values))
            raise _Stop


def main() -> None:
    from rnbf_cli.control.seen import OCCUPIED
    from rnbf_cli.sim.scenario import load_scenario
    from rnbf_cli.sim.scenes import load_scene
    from rnbf_cli.sim.trial import Trial, TrialOptions, trial_barrier
    from rnbf_cli.sim.world import World

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--scenario", default=str(ROOT / "scenarios" / "hospital-1-column.yaml"))
    ap.add_argument("--method", default="rnbf")
    ap.add_argument("--preset", default="fast")
    ap.add_argument("--at", type=float, default=12.0, help="the tick's time (s)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(ROOT / "docs" / "img" / "barrier_tick.png"))
    args = ap.parse_args()

    sc = load_scenario(Path(args.scenario))
    world = World(load_scene(sc.scene, sc.up, sc.floor_height), sc)
    opts = TrialOptions(method=args.method, barrier="seen", preset=args.preset, seed=args.seed)
    snap = _Snapshot(args.at)
    trial = Trial(sc, world, opts, snap)
    snap.trial = trial
    try:
        trial.run()
    except _Stop:
        pass
    if snap.kept is None:
        raise SystemExit(f"the trial ended before {args.at} s")
    t, state, values = snap.kept
    mem, field = trial.memory, trial.filt.field
    body = trial_barrier(TrialOptions(barrier="body", margin=opts.margin), sc, world)  # the trial's own terms
    point = trial_barrier(TrialOptions(barrier="point", margin=opts.margin), sc, world)

    half_x, half_y, step = 3.5, 2.5, 0.05
    xs = np.arange(state[0] - half_x, state[0] + half_x + 1e-9, step)
    ys = np.arange(state[1] - half_y, state[1] + half_y + 1e-9, step)
    gx, gy = np.meshgrid(xs, ys)
    xis = np.stack([gx.ravel(), gy.ravel()], 1)
    learned = body.values(field, xis).reshape(gx.shape)
    at_camera = point.values(field, xis).reshape(gx.shape)
    truth = body.values(world.parametric, xis).reshape(gx.shape)
    ext = [xs[0], xs[-1], ys[0], ys[-1]]

    fig, axes = plt.subplots(1, 3, figsize=(17, 4.4), dpi=90)
    ax = axes[0]
    ax.imshow(at_camera, origin="lower", extent=ext, cmap="RdBu", vmin=-1.0, vmax=1.0)
    ax.contour(gx, gy, at_camera, [0.0], colors="tab:red", linewidths=1.2)
    ax.contour(gx, gy, truth, [0.0], colors="k", linewidths=1.0, linestyles="--")
    ax.set_title(
        f"the {args.method} field at the camera ({sc.camera.height:.1f} m) less r + margin\nh = 0: red; "
        "body barrier on the true field: black dashes",
        fontsize=9,
    )
    ax = axes[1]
    im = ax.imshow(learned, origin="lower", extent=ext, cmap="RdBu", vmin=-1.0, vmax=1.0)
    ax.contour(gx, gy, learned, [0.0], colors="tab:red", linewidths=1.2)
    ax.contour(gx, gy, truth, [0.0], colors="k", linewidths=1.0, linestyles="--")
    fig.colorbar(im, ax=ax, fraction=0.035).ax.set_title("h (m)", fontsize=8)  # above: beside, it reads as the next axis's
    ax.set_title(
        f"body barrier on the {args.method} field ({args.preset}), t = {t:.1f} s\nh = 0: red; on the true field: black dashes",
        fontsize=9,
    )

    ax = axes[2]
    clear = mem.columns_clear()
    occupied = np.any(mem.state == OCCUPIED, axis=2)
    img = np.where(clear, 1.0, 0.55)
    img[occupied] = 0.0
    n = clear.shape[0]
    mext = [mem.corner[0], mem.corner[0] + n * mem.cell, mem.corner[1], mem.corner[1] + n * mem.cell]
    ax.imshow(img.T, origin="lower", extent=mext, cmap="gray", vmin=0, vmax=1, interpolation="nearest")
    ax.contour(gx, gy, truth, [0.0], colors="tab:orange", linewidths=1.0, linestyles="--")
    h_mem = mem.distance(state[:2])[0] - sc.robot.radius - opts.margin
    ax.set_title(
        f"seen barrier's memory: clear (white), not seen (grey), occupied (black)\n"
        f"h = {values['h']:.2f} m (memory term {h_mem:.2f}); true h = 0: orange dashes",
        fontsize=9,
    )
    for ax in axes:
        ax.set_xlim(ext[0], ext[1])
        ax.set_ylim(ext[2], ext[3])
        ax.plot(trial.rec["x"], trial.rec["y"], color="tab:green", lw=1.0)
        for r, style in ((sc.robot.radius, "-"), (sc.robot.radius + opts.margin, ":")):
            ax.add_patch(plt.Circle(state[:2], r, fill=False, color="tab:green", ls=style, lw=1.2))
        fov = math.radians(sc.camera.hfov_deg) / 2
        for s in (-1, 1):
            a = state[2] + s * fov
            ax.plot([state[0], state[0] + 3 * math.cos(a)], [state[1], state[1] + 3 * math.sin(a)], color="tab:green", lw=0.6)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
    axes[0].set_ylabel("y (m)")
    fig.tight_layout()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    print(f"wrote {out} (t = {t:.1f} s, h = {values['h']:.3f}, memory term {h_mem:.3f})")


if __name__ == "__main__":
    main()
