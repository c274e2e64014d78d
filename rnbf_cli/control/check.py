"""`rnbf cbf-check`: the CBF-QP safety filter run offline against a trained run.

Two questions, answered at the controller's rate along the recorded trajectory:
- closed loop: a shifted-unicycle robot starts at the first recorded pose and tracks the
  recorded path (its nominal input), the CBF-QP filters every input with the SDF the run had
  learnt by then (its latest snapshot, as the 5-15 Hz SDF updates would deliver it), and the
  robot moves by the filtered input. Does it keep its distance from the true surfaces, and
  how far does the filter pull it off the path?
- recorded decisions: at the recorded pose itself, with the recorded motion as the nominal
  input, would the filter have intervened, and was the recorded motion inside the CBF
  condition?
The robot's point is the camera position plus the run's probe offset, moving in the plane
through its mean height, perpendicular to the floor normal (or the guessed up axis). The barrier
is `rnbf simulate`'s (control/barrier.py): `point` reads the field at the robot's point; `body`
stands the robot's cylinder on the floor below it (the run's fitted floor, else
`camera_height` below the plane), and the true clearance is then judged over that cylinder;
`seen` stands the same cylinder against a memory fed with the run's frames (RecordedFrames).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from rnbf_cli.control.cbf import CBFConfig, SafetyFilter
from rnbf_cli.control.plane import PlanarFrame
from rnbf_cli.control.unicycle import input_matrix, step, tracking_input
from rnbf_cli.errors import InputError
from rnbf_cli.runfolder import CHECK_DIR, FIELD_SOURCES

REPORT_JSON = "cbf_check.json"  # the report folder's marker: --force replaces only such folders
TICKS = "ticks.npz"  # every tick of the closed loop and of the recorded replay
CLEARANCE_STEP = 0.05  # metres between the heights a body's true clearance is read at


@dataclass
class CheckOptions:
    """What `rnbf cbf-check` asks of a run, besides the controller's own CBFConfig."""

    field: str = "auto"  # the run's snapshots, or its final model; auto: the snapshots when it has any
    gt: Path | None = None  # true distances from this mesh (default: the dataset's gt_mesh)
    up: str | None = None  # the plane's normal (default: the floor's, else the run's up axis)
    fail_below: float = 0.05  # fail when the closed-loop clearance drops below this (m)
    seed: int = 0
    out: Path | None = None  # the report folder (default RUN/cbf-check)
    force: bool = False
    barrier: str = "point"  # control/barrier.py's BARRIERS
    robot_radius: float = 0.0  # the margin is kept beyond it
    robot_height: float = 1.2  # the body barrier's cylinder, from the floor
    camera_height: float | None = None  # above the floor; default: from the run's floor, else DEFAULT_CAMERA_HEIGHT

    @property
    def barrier_name(self) -> str:
        """The barrier the check runs: `auto` stands for `seen`, as on every map built from frames."""
        from rnbf_cli.control.barrier import resolve_barrier

        return resolve_barrier(self.barrier, true_distance=False)

    def validate(self) -> "CheckOptions":
        """Refuse an unknown barrier or a robot of no size, naming the flag."""
        import math

        from rnbf_cli.control.barrier import check_barrier_name
        from rnbf_cli.errors import ConfigError

        check_barrier_name(self.barrier)
        sizes = [self.robot_radius, self.robot_height] + ([] if self.camera_height is None else [self.camera_height])
        if not all(math.isfinite(v) for v in sizes) or self.robot_radius < 0 or self.robot_height <= 0:
            raise ConfigError(
                "--robot-radius must be finite and not negative, --robot-height and --camera-height finite, height positive"
            )
        return self


DEFAULT_CAMERA_HEIGHT = 1.1  # metres: the simulated robot's (scenarios/), for a run without a fitted floor


def cbf_check(
    run_path: Path, cbf: CBFConfig, opts: CheckOptions, progress: Callable[[int], Callable[[], None]] | None = None
) -> dict:
    """Run the check on a trained run and write its report folder; returns the summary.

    `progress(total)` may return a callable that is called once per controller tick."""

    from rnbf_cli.eval.gt import run_ground_truth
    from rnbf_cli.fields.run import Run
    from rnbf_cli.io import atomic_write_json
    from rnbf_cli.output import output_dir

    cbf.validate()
    run = Run(run_path)
    source = opts.field if opts.field != "auto" else (FIELD_SOURCES[0] if run.snapshots else FIELD_SOURCES[1])
    ref, field_at, final = _check_inputs(run, opts, source)
    barrier, notes = check_barrier(run, opts, ref.frame, cbf)
    mesh = run_ground_truth(run, opts.gt, required=False)
    if mesh is not None:
        truth, truth_name = mesh.full.unsigned_distance, str(mesh.path)
    else:
        truth, truth_name = (lambda p: final.query(p.astype(np.float32))[0]), "final field"
    out = Path(opts.out) if opts.out else run.path / CHECK_DIR
    with output_dir(out, opts.force, marker=REPORT_JSON, kind="cbf-check report", inputs=(run.path, opts.gt)) as tmp:
        tick = progress(ref.ticks(cbf.rate)) if progress else None
        rec = run_check(field_at, ref, cbf, truth, progress=tick, barrier=barrier)
        summary = summarise(rec, cbf, truth_name, opts.fail_below)
        plane = {"origin": ref.frame.origin.tolist(), "e1": ref.frame.e1.tolist(), "e2": ref.frame.e2.tolist()}
        warnings = notes + (
            []
            if source == opts.field or source == FIELD_SOURCES[0]
            else [
                "the final field throughout: the run has no snapshots; train with --snapshot-every S for a check "
                "of what the controller knew at each moment"
            ]
        )
        summary |= {
            "barrier": opts.barrier_name,
            "run": str(run_path),
            "field": source,
            "warnings": warnings,
            "seed": opts.seed,
            "plane": plane,
            "report": str(out),
            "files": {
                "summary": str(out / REPORT_JSON),
                "ticks": str(out / TICKS),
                "trajectory_png": str(out / "trajectory.png"),
                "barrier_png": str(out / "barrier.png"),
            },
        }
        np.savez(tmp / TICKS, **rec)
        plot(rec, cbf, ref, final, tmp / "trajectory.png", tmp / "barrier.png", barrier)
        atomic_write_json(tmp / REPORT_JSON, summary)
    return summary


def _check_inputs(run, opts: CheckOptions, source: str):
    """(the recorded reference in the robot's plane, t -> field, the final field) of a run."""
    if run.is_tsdf:
        raise InputError(f"{run.path}: a TSDF baseline run has no SDF gradient to filter with; use a neural run")
    final = run.field()
    field_at = run.field_at(source, final)
    ds = run.dataset()
    if len(ds) < 2:
        raise InputError(f"{run.path}: its dataset has {len(ds)} frame(s); a trajectory needs at least 2")
    from rnbf_cli.geometry.up import parse_up

    normal = parse_up(opts.up) if opts.up else None
    if normal is None:
        plane = run.floor_plane()
        normal = plane.normal if plane is not None else run.up_axis(ds.poses)
    ref = recorded_reference(ds.poses, ds.timestamps, run.config().train.probe_offset, normal)
    return ref, field_at, final


def check_barrier(run, opts: CheckOptions, frame: PlanarFrame, cbf: CBFConfig):
    """(the barrier of opts.barrier on the check's plane, warnings). `rnbf-code` also sets the
    published controller's constants on `cbf`. `seen` gets a memory that the replay feeds with
    the run's frames as their time comes (RecordedFrames); the recording makes no promise about
    the ground under its start, so there is no start pad."""
    from rnbf_cli.control.barrier import RobotShape, make_barrier

    notes = []
    camera = opts.camera_height
    if camera is None and opts.barrier_name in ("body", "seen"):
        plane = run.floor_plane()
        if plane is not None:
            camera = float(plane.height(frame.origin[None])[0])
        else:
            camera = DEFAULT_CAMERA_HEIGHT
            notes.append(
                f"the run has no fitted floor: the robot's cylinder stands {camera:g} m below its point (--camera-height)"
            )
    shape = RobotShape(opts.robot_radius, opts.robot_height, -(camera or 0.0), 0.0)
    if opts.barrier_name == "rnbf-code":
        cbf.published_controller()
    memory = None
    if opts.barrier_name == "seen":
        from rnbf_cli.control.seen import SeenSpace, band_top

        floor = PlanarFrame(frame.origin - camera * frame.up, frame.e1, frame.e2)
        top = band_top(opts.robot_height, camera, opts.robot_radius, cbf.margin)
        memory = RecordedFrames(run.dataset(), SeenSpace(floor, top))
    return make_barrier(opts.barrier_name, frame, shape, cbf.margin, memory), notes


class RecordedFrames:
    """The seen barrier's memory in a replay: `advance(t)` integrates the recorded frames up to
    replay time t; reads go to the memory."""

    def __init__(self, ds, memory):
        self.ds, self.memory, self.next = ds, memory, 0
        self.t = np.asarray(ds.timestamps, float) - float(ds.timestamps[0])

    def advance(self, t: float) -> None:
        while self.next < len(self.ds) and self.t[self.next] <= t + 1e-9:
            f = self.ds.frame(self.next, color=False)
            self.memory.integrate(f.depth, f.pose, f.intrinsics.K)
            self.next += 1

    def distance(self, xi):
        return self.memory.distance(xi)


@dataclass
class Reference:
    """The recorded trajectory of the robot's point, in the robot's plane."""

    t: np.ndarray  # (N,) seconds from the first frame
    xi: np.ndarray  # (N, 2)
    heading: np.ndarray  # (N,) the camera's forward axis projected on the plane
    frame: PlanarFrame

    def ticks(self, rate: float) -> int:
        """Controller ticks at `rate` Hz from the first frame to the last, both included."""
        return int(np.floor(self.t[-1] * rate + 1e-9)) + 1

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray, float]:
        """Position, velocity and heading at time t (linear between frames)."""
        k = int(np.clip(np.searchsorted(self.t, t, side="right") - 1, 0, len(self.t) - 2))
        dt = max(self.t[k + 1] - self.t[k], 1e-9)
        w = float(np.clip((t - self.t[k]) / dt, 0.0, 1.0))
        vel = (self.xi[k + 1] - self.xi[k]) / dt
        dh = np.angle(np.exp(1j * (self.heading[k + 1] - self.heading[k])))
        return self.xi[k] + w * (self.xi[k + 1] - self.xi[k]), vel, float(self.heading[k] + w * dh)


def recorded_reference(poses: np.ndarray, stamps: np.ndarray, offset, up) -> Reference:
    pts = poses[:, :3, 3] + np.asarray(offset, float)
    up = np.asarray(up, float) / np.linalg.norm(up)
    frame = PlanarFrame.from_up(up, pts.mean(0))  # the plane through the robot's mean height
    xi = frame.to_plane(pts)
    heading = np.array([frame.heading(p[:3, 2]) for p in poses])
    return Reference(np.asarray(stamps, float) - float(stamps[0]), xi, np.unwrap(heading), frame)


def run_check(field_at, ref: Reference, cfg: CBFConfig, truth, progress=None, barrier=None) -> dict:
    """Closed loop and recorded decisions at cfg.rate; `field_at(t)` gives the field to use at
    replay time t, `truth(points)` the true distance to judge by. Returns per-tick arrays.
    `barrier`: control/barrier.py's (default: the field at the robot's point minus the margin);
    with a body barrier the clearance is the truth over its cylinder minus its radius."""
    dt = 1.0 / cfg.rate
    n = ref.ticks(cfg.rate)
    x0, _, th0 = ref.at(0.0)
    state = np.array([x0[0], x0[1], th0])
    filt = SafetyFilter(None, ref.frame, cfg, barrier)
    keys = (
        "t",
        "x",
        "y",
        "theta",
        "ref_x",
        "ref_y",
        "v_nom",
        "w_nom",
        "v",
        "w",
        "h",
        "active",
        "feasible",
        "rec_h",
        "rec_active",
        "rec_violates",
        "solve_ms",
    )
    rec = {k: np.zeros(n) for k in keys}
    memory = getattr(barrier, "memory", None)
    for k in range(n):
        t = k * dt
        filt.field = field_at(t)
        if memory is not None:
            memory.advance(t)
        r, rv, rh = ref.at(t)
        u_nom = tracking_input(state, r, rv, cfg.a, cfg.gain)
        t0 = time.perf_counter()
        st = filt(state, u_nom)
        solve = time.perf_counter() - t0
        u_rec = np.linalg.solve(input_matrix(rh, cfg.a), rv)  # the recorded motion as an input
        rst = filt(np.array([r[0], r[1], rh]), u_rec)
        _record_tick(rec, k, t, state, r, u_nom, st, rst, u_rec, solve)
        state = step(state, st.u, dt, cfg.a)
        if progress:
            progress()
    rec["true"] = true_clearance(truth, ref.frame, np.stack([rec["x"], rec["y"]], 1), barrier)
    rec["rec_true"] = true_clearance(truth, ref.frame, np.stack([rec["ref_x"], rec["ref_y"]], 1), barrier)
    return rec


def true_clearance(truth, frame: PlanarFrame, xis: np.ndarray, barrier=None) -> np.ndarray:
    """The true distance from the robot at each planar point: from its point, or for a body
    barrier from its cylinder (the axis every CLEARANCE_STEP, less the radius)."""
    from rnbf_cli.control.barrier import BodyBarrier

    barrier = getattr(barrier, "body", barrier)  # the seen barrier's robot is a cylinder too
    if not isinstance(barrier, BodyBarrier):
        return np.asarray(truth(frame.to_world(xis)), float)
    lo, hi = float(barrier.heights[0]), float(barrier.heights[-1])
    fine = BodyBarrier.cylinder(frame, barrier.radius, hi - lo, 0.0, bottom=lo, spacing=CLEARANCE_STEP)
    pts = fine.points(xis)
    d = np.asarray(truth(pts.reshape(-1, 3)), float).reshape(pts.shape[:2])
    return d.min(axis=1) - barrier.radius


def _record_tick(rec: dict, k: int, t: float, state, r, u_nom, st, rst, u_rec, solve: float) -> None:
    """Tick k's row: the closed loop's state, inputs and barrier, and the recorded pose's decision."""
    c, d = rst.constraint
    row = {
        "t": t,
        "x": state[0],
        "y": state[1],
        "theta": state[2],
        "ref_x": r[0],
        "ref_y": r[1],
        "v_nom": u_nom[0],
        "w_nom": u_nom[1],
        "v": st.u[0],
        "w": st.u[1],
        "h": st.h,
        "active": st.active,
        "feasible": st.feasible,
        "rec_h": rst.h,
        "rec_active": rst.active,
        "rec_violates": float(c @ u_rec < d - 1e-9),
        "solve_ms": solve * 1e3,
    }
    for key, val in row.items():
        rec[key][k] = val


def summarise(rec: dict, cfg: CBFConfig, truth_name: str, fail_below: float) -> dict:
    """The figures of a check; it passes when the closed-loop robot's true clearance (from
    `truth`, see run_check) never drops below `fail_below`."""
    track = np.hypot(rec["x"] - rec["ref_x"], rec["y"] - rec["ref_y"])
    p99 = float(np.percentile(rec["solve_ms"], 99))
    clearance = float(rec["true"].min())
    return {
        "ticks": int(len(rec["t"])),
        "rate_hz": cfg.rate,
        "duration_s": float(rec["t"][-1]),
        "config": asdict(cfg),
        "truth": truth_name,
        "fail_below_m": fail_below,
        "passed": bool(clearance >= fail_below),
        "closed_loop": {
            "min_clearance_m": clearance,
            "inside_margin_ticks": int((rec["true"] < cfg.margin).sum()),
            "min_h": float(rec["h"].min()),
            "interventions": float(rec["active"].mean()),
            "infeasible_ticks": int((rec["feasible"] == 0).sum()),
            "tracking_error_mean_m": float(track.mean()),
            "tracking_error_max_m": float(track.max()),
            "final_error_m": float(track[-1]),
        },
        "recorded": {
            "min_clearance_m": float(rec["rec_true"].min()),
            "min_h": float(rec["rec_h"].min()),
            "would_intervene": float(rec["rec_active"].mean()),
            "violating_ticks": int(rec["rec_violates"].sum()),
        },
        "timing": {
            "filter_step_ms_median": float(np.median(rec["solve_ms"])),
            "filter_step_ms_p99": p99,
            "max_rate_hz": 1e3 / max(p99, 1e-6),
        },
    }


def plot(rec: dict, cfg: CBFConfig, ref: Reference, field, png_traj: Path, png_time: Path, barrier=None) -> None:
    """The paths over the final field's barrier on the robot's plane; h and inputs over time."""
    from rnbf_cli.control.barrier import PointBarrier
    from rnbf_cli.plots import save_png, subplots

    # drawn in the top-down frame of the slices and eval's error map: world points projected on
    # the plane's axes (for a z-up world, world x and y), not relative to the plane's origin
    f = ref.frame
    off = np.array([f.origin @ f.e1, f.origin @ f.e2])
    path, done = ref.xi + off, np.stack([rec["x"], rec["y"]], 1) + off
    xy = np.concatenate([done, path])
    lo, hi = xy.min(0) - 1.0, xy.max(0) + 1.0
    n = 160
    gx, gy = np.meshgrid(np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n))
    barrier = getattr(barrier, "point", barrier) if barrier is not None else PointBarrier(f, 0.0, cfg.margin)
    h = barrier.values(field, np.stack([gx.ravel(), gy.ravel()], 1) - off).reshape(n, n)
    fig, ax = subplots(figsize=(7, 6))
    m = ax.pcolormesh(gx, gy, h, cmap="RdBu", vmin=-1, vmax=1, shading="auto")
    fig.colorbar(m, ax=ax, label="barrier h (m), final field")
    ax.contour(gx, gy, h, levels=[0.0], colors="k", linewidths=1.2)
    ax.plot(path[:, 0], path[:, 1], "--", color="0.3", label="recorded")
    ax.plot(done[:, 0], done[:, 1], "-", color="tab:green", label="CBF-QP closed loop")
    act = rec["active"] > 0
    ax.plot(done[act, 0], done[act, 1], ".", color="tab:orange", ms=3, label="filter active")
    ax.set_aspect("equal")
    ax.set_xlabel("plane x (m)")
    ax.set_ylabel("plane y (m)")
    ax.legend(loc="best", fontsize=8)
    ax.set_title("cbf-check: paths on the robot's plane")
    save_png(fig, png_traj, dpi=110, bbox_inches="tight")
    fig, axs = subplots(3, 1, figsize=(8, 7), sharex=True)
    t = rec["t"]
    axs[0].plot(t, rec["h"], label="h closed loop (field at the time)")
    axs[0].plot(t, rec["rec_h"], "--", label="h at the recorded pose")
    axs[0].plot(t, rec["true"] - cfg.margin, label="true distance - margin (closed loop)")
    axs[0].axhline(0, color="k", lw=0.8)
    axs[0].set_ylabel("barrier (m)")
    axs[0].legend(fontsize=8)
    for i, (key, name) in enumerate((("v", "v (m/s)"), ("w", "omega (rad/s)"))):
        axs[i + 1].plot(t, rec[key + "_nom"], color="0.6", label="nominal")
        axs[i + 1].plot(t, rec[key], label="filtered")
        axs[i + 1].set_ylabel(name)
        axs[i + 1].legend(fontsize=8)
    axs[2].set_xlabel("replay time (s)")
    save_png(fig, png_time, dpi=110, bbox_inches="tight")
