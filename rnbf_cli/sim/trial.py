"""One closed-loop trial: a robot that knows nothing of the scene drives to its goal, its camera
feeds the online SDF, and the CBF-QP on that SDF filters every input.

One simulated timeline, ticked at the controller's rate (20 Hz):
- the camera renders the scene at the robot's pose at its own rate, with the noise model;
- the SDF updates at `sdf_rate`, each on the newest frame (added once), one optimiser step as
  `rnbf train`'s simulated clock does. Under `clock="wall"` an update's result reaches the
  controller only after its measured compute time, and the next update starts after that;
- the filter runs on the latest published field; the robot moves by the filtered input.
The robot holds still for `wait_s` while the first updates arrive (the nominal one too, so the
durations compare). Deterministic for a seed under the simulated clock.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from rnbf_cli.errors import ConfigError
from rnbf_cli.sim.scenario import Scenario
from rnbf_cli.sim.world import World

METHODS = ("rnbf", "isdf", "tsdf", "parametric", "nominal")
LEARNED = ("rnbf", "isdf", "tsdf")  # build their map from the robot's camera
CLOCKS = ("sim", "wall")
ERROR_RANGE_M = 2.0  # the field's error at the robot is scored where the truth is nearer than this
DEADLOCK_TURN = 0.75  # rad/s, half the turn rate's bound: what the trials turn while held at their barrier
PAD_SLACK_M = 0.25  # the start pad's width beyond the robot's radius: the 0.1 m margin, the column blocked beside it, slack
RNBF_CODE_PERIOD_S = 0.5  # the published controller's loop: it computes an input every 0.5 s and holds it


@dataclass
class TrialOptions:
    method: str = "rnbf"
    seed: int = 0
    barrier: str = "auto"  # control/barrier.py's DEFAULT_BARRIER; `barrier_name` is what it stands for
    noise: str = "d435"
    sdf_rate: float = 10.0
    clock: str = "sim"
    latency_ms: float = 0.0  # under the sim clock: each update reaches the controller this long after it began
    rate: float = 20.0  # controller
    margin: float = 0.1  # metres kept beyond the robot's radius (point, body)
    gamma: float = 1.0
    w_weight: float = 1e-4  # cost of turning against braking: the RNBF code's, so the filter steers round
    preset: str = "bare"  # the learned methods' starting config (presets.py); bare: the paper's settings
    sets: list[str] = field(default_factory=list)  # config overrides for the learned methods, over the preset
    device: str = "cpu"

    @property
    def barrier_name(self) -> str:
        """The barrier this trial runs: `auto` resolved for its method (control/barrier.resolve_barrier)."""
        from rnbf_cli.control.barrier import resolve_barrier

        return resolve_barrier(self.barrier, self.method == "parametric")

    def validate(self) -> "TrialOptions":
        from rnbf_cli.control.barrier import check_barrier_name

        if self.method not in METHODS:
            raise ConfigError(f"--method '{self.method}': unknown (known: {', '.join(METHODS)})")
        check_barrier_name(self.barrier)
        from rnbf_cli.presets import preset_values

        preset_values(self.preset)  # an unknown one: one line naming the known
        if self.clock not in CLOCKS:
            raise ConfigError(f"--clock '{self.clock}': expected sim or wall")
        ok = all(math.isfinite(v) for v in (self.sdf_rate, self.rate, self.margin, self.gamma, self.latency_ms))
        if not (ok and self.sdf_rate > 0 and self.rate > 0 and self.margin >= 0 and self.gamma > 0 and self.latency_ms >= 0):
            raise ConfigError("--sdf-rate, --rate and --gamma must be positive, --margin and --latency-ms not negative")
        if self.latency_ms > 0 and self.clock == "wall":
            raise ConfigError("--latency-ms models the delay on the sim clock; the wall clock measures its own")
        return self


# iSDF's published settings (../shared/METHOD.md): its embedding, learning rate, rays (its
# keyframes' and the newest frame's only: no replay from a frame cloud), loss, no floor
ISDF_SETTINGS = (
    "model.embed_freqs=5",
    "model.scale_input=0.0594",
    "optim.lr=0.0013",
    "sampling.rays_per_frame=200",
    "sampling.cloud_rays=0",
    "loss.near_surface=l1",
    "floor.method=none",
)


def learned_config(method: str, scenario: Scenario, opts: TrialOptions):
    """The paper's method (Huber, floor segmented), the iSDF baseline (iSDF's published settings:
    L1, no floor segmentation) or the TSDF baseline (the paper's floor segmentation, as make eval
    fuses it), from `opts.preset` with the user's overrides on top. The default preset `bare` is
    the paper's own settings (compare-losses and make eval train with them too): the trials
    replicate the paper's Table I."""
    from rnbf_cli.config import build_config

    up = " ".join(f"{v:g}" for v in scenario.up)
    base = [f"train.seed={opts.seed}", f"train.device={opts.device}", f"train.rate={opts.sdf_rate:g}", f"floor.up={up}"]
    base += list(ISDF_SETTINGS) if method == "isdf" else ["loss.near_surface=huber", "floor.method=geometric"]
    return build_config(None, base + list(opts.sets), {}, opts.preset)


def online_map(method: str, scenario: Scenario, opts: TrialOptions):
    """The map a learned method builds from the robot's frames (sim/maps.py)."""
    from rnbf_cli.sim.maps import FusedTsdf, LearnedField

    kind = FusedTsdf if method == "tsdf" else LearnedField
    cfg = learned_config(method, scenario, opts)
    return kind(cfg, scenario.camera.intrinsics, scenario.up, wall=opts.clock == "wall", latency_s=opts.latency_ms / 1e3)


FLOOR_PULL = math.sqrt(0.5)  # a gradient over 45 degrees out of the plane: the floor nearer than any obstacle
TICK_KEYS = (
    "t",
    "x",
    "y",
    "theta",
    "v_nom",
    "w_nom",
    "v",
    "w",
    "h",
    "active",
    "feasible",
    "clearance",
    "est",
    "true",
    "true_camera",
    "updates",
    "filter_ms",
    "seen_clear",
    "camera_up",
    "guarded",
)
# beside them in ticks.npz: "axis_true" (ticks, heights), the true distance at each height of the
# robot's axis ("axis_heights", World.axis), from which the summary's `closest` is read


def cbf_config(opts: TrialOptions, scenario: Scenario):
    from rnbf_cli.control.cbf import CBFConfig

    cfg = CBFConfig(
        a=scenario.robot.a,
        margin=opts.margin,
        gamma=opts.gamma,
        rate=opts.rate,
        v_min=-0.5 if opts.barrier_name == "rnbf-code" else 0.0,  # no reversing into what no frame has seen
        v_max=1.0,
        w_min=-1.5,
        w_max=1.5,
        w_weight=opts.w_weight,
        deadlock_turn=DEADLOCK_TURN,  # out of a head-on stop at the barrier (control/cbf.py)
    )
    if opts.barrier_name == "rnbf-code":  # the published controller's own constants
        cfg.published_controller()
    return cfg.validate()


class Trial:
    """The timeline of one trial; `run()` ticks it to the goal, a collision or the timeout."""

    def __init__(self, scenario: Scenario, world: World, opts: TrialOptions, observer=None):
        from rnbf_cli.control.cbf import SafetyFilter
        from rnbf_cli.render.noise import load_noise

        self.sc, self.world, self.opts = scenario, world, opts.validate()
        self.cfg = cbf_config(opts, scenario)
        self.learned = online_map(opts.method, scenario, opts) if opts.method in LEARNED else None
        world.at(0.0)
        self.noise = load_noise(opts.noise)
        seen = opts.barrier_name == "seen" and opts.method != "nominal"  # nominal runs no filter
        self.memory = start_memory(scenario, world, self.noise, opts.margin) if seen else None
        self.filt = (
            None
            if opts.method == "nominal"
            else SafetyFilter(
                self.learned or world.parametric, world.frame, self.cfg, trial_barrier(opts, scenario, world, self.memory)
            )
        )
        self.rng = np.random.default_rng(opts.seed)
        self.state = np.array(scenario.start, float)
        self.frames: list = []  # what a learned method saw, for its dataset
        self.newest = None
        self.next_cam = self.next_sdf = 0.0
        self.rec = {k: [] for k in TICK_KEYS}
        self.profiles: list[np.ndarray] = []  # per tick, World.axis_profile's distances by height
        self.held = None  # rnbf-code: the last step of its 0.5 s loop, and when the next is due
        self.next_control = 0.0
        self.observer = observer  # e.g. viz/sim_live.SimRecorder: told of every frame and tick

    def run(self, progress=None) -> tuple[dict, dict]:
        from rnbf_cli.control.unicycle import step

        dt = 1.0 / self.opts.rate
        n = int(math.floor(self.sc.timeout_s * self.opts.rate + 1e-9)) + 1
        goal = np.asarray(self.sc.goal, float)
        outcome, t_end = "timeout", None
        for k in range(n):
            t = k * dt
            if self.world.at(t) and self.filt is not None and self.learned is None:
                self.filt.field = self.world.parametric  # the parametric method knows the change at once
            self._camera(t)
            self._sdf(t)
            u = self._control(t, dt, goal)
            if progress:
                progress()
            if self.rec["clearance"][-1] < 0:
                outcome, t_end = "collided", t
                break
            if np.hypot(*(goal - self.state[:2])) <= self.sc.goal_tolerance:
                outcome, t_end = "reached", t
                break
            if not self.world.inside_bounds(self.state[:2]):
                outcome, t_end = "left the scene", t
                break
            self.state = step(self.state, u, dt, self.sc.robot.a)
        ticks = {k: np.asarray(v) for k, v in self.rec.items()}
        ticks |= {"axis_true": np.asarray(self.profiles), "axis_heights": self.world.axis}
        return summarise(ticks, self.sc, self.opts, outcome, t_end, self.learned, self.cfg), ticks

    def _camera(self, t: float) -> None:
        from rnbf_cli.readers.base import Frame

        if t + 1e-9 < self.next_cam:
            return
        cam = self.sc.camera
        pose = self.world.camera_pose(self.state)
        r = self.world.renderer.render(pose, cam.intrinsics)
        depth = self.noise.apply(r.depth, self.rng) if self.noise.name != "none" else r.depth
        self.newest = Frame(len(self.frames), t, depth, pose, cam.intrinsics, r.rgb, name=f"sim@{t:.2f}s")
        if self.learned is not None:
            self.frames.append(self.newest)
        if self.memory is not None:
            self.memory.integrate(depth, pose, cam.intrinsics.K)
        if self.observer is not None:
            self.observer.frame(t, self.newest)
        self.next_cam += 1.0 / cam.rate

    def _sdf(self, t: float) -> None:
        lf = self.learned
        if lf is None or t + 1e-9 < self.next_sdf or lf.busy(t):
            return
        lf.update(t, self.newest)
        period = 1.0 / self.opts.sdf_rate
        self.next_sdf += period
        while self.next_sdf <= t + 1e-9:  # a slow update (wall clock) skips the slots it overran
            self.next_sdf += period

    def _control(self, t: float, dt: float, goal: np.ndarray) -> np.ndarray:
        from rnbf_cli.control.unicycle import goal_input

        moving = t + 1e-9 >= self.sc.wait_s
        u_nom = goal_input(self.state, goal, self.sc.robot.speed, dt) if moving else np.zeros(2)
        u_nom = np.clip(u_nom, self.cfg.lo, self.cfg.hi)
        t0 = time.perf_counter()
        if self.filt is not None:
            st = self._filter_step(t, u_nom)
            u, h, active, feasible = (st.u if moving else np.zeros(2)), st.h, st.active and moving, st.feasible
            guarded = st.guarded and moving
        else:
            u, h, active, feasible, guarded = u_nom, math.nan, False, True, False
        fms = (time.perf_counter() - t0) * 1e3
        profile, true_camera = self.world.axis_profile(self.state)
        true = float(profile.min())
        self.profiles.append(profile)
        est = _learned_distance(self.learned, self.world, self.state)
        # the seen barrier's memory: how far the robot's body is from space not seen free (NaN without one)
        seen = self.memory.distance(self.state[:2])[0] - self.sc.robot.radius if self.memory is not None else math.nan
        camera_up = _gradient_up(self.learned, self.world, self.state)
        vals = (
            t,
            *self.state,
            *u_nom,
            *u,
            h,
            active,
            feasible,
            true - self.sc.robot.radius,
            est,
            true,
            true_camera,
            self.learned.updates if self.learned else 0,
            fms,
            seen,
            camera_up,
            guarded,
        )
        for key, val in zip(TICK_KEYS, vals):
            self.rec[key].append(float(val))
        if self.observer is not None:
            self._tell(t, u, u_nom, h, active, feasible)
        return u

    def _filter_step(self, t: float, u_nom: np.ndarray):
        """The filter's step at this tick. `rnbf-code` runs the published loop: a new step every
        RNBF_CODE_PERIOD_S, held in between, with the field read at the pose of the last frame
        the map trained on (the parametric field: the newest frame)."""
        if self.opts.barrier_name != "rnbf-code":
            return self.filt(self.state, u_nom)
        if self.held is not None and t + 1e-9 < self.next_control:
            return self.held
        pose = self.learned.published_pose if self.learned is not None else self.newest.pose
        at = self.world.frame.to_plane(pose[:3, 3][None])[0] if pose is not None else None
        self.held = self.filt(self.state, u_nom, at=at)
        self.next_control = t + RNBF_CODE_PERIOD_S
        return self.held

    def _tell(self, t: float, u, u_nom, h: float, active: bool, feasible: bool) -> None:
        xyz = self.world.base(self.state) + 0.05 * self.world.frame.up
        values = {"h": h, "v": u[0], "w": u[1], "v_nom": u_nom[0], "w_nom": u_nom[1], "clearance": self.rec["clearance"][-1]}
        self.observer.tick(t, xyz, self.world.forward(self.state), values, bool(active), bool(feasible))


def run_trial(scenario: Scenario, world: World, opts: TrialOptions, progress=None, observer=None):
    """(summary, per-tick arrays, frames kept for a learned method's dataset, its LearnedField)."""
    trial = Trial(scenario, world, opts, observer)
    summary, ticks = trial.run(progress)
    return summary, ticks, trial.frames, trial.learned


def trial_barrier(opts: TrialOptions, scenario: Scenario, world: World, memory=None):
    from rnbf_cli.control.barrier import RobotShape, make_barrier

    rob = scenario.robot
    shape = RobotShape(rob.radius, rob.height, 0.0, scenario.camera.height)
    return make_barrier(opts.barrier_name, world.frame, shape, opts.margin, memory)


def start_pad(scenario: Scenario) -> tuple[float, float, float]:
    """(half-width, length ahead of the axis, disc radius) of the ground a `seen` robot takes as
    clear at its start: a strip as wide as its body with PAD_SLACK_M to spare (for the margin and
    the column the memory blocks beside anything not seen), from its axis to where its camera
    first sees the floor, and a disc about its axis, its body with 2 + sqrt 2 columns to spare: a
    column beside one not free is not clear (up to sqrt 2 columns in, diagonally), and a square
    reaches half a diagonal nearer than its centre, so the memory reads the body at least 1.3
    columns (5 cm) clear at its start, room for the filter's step guard to move it. Nothing more
    behind the body: h starts below zero there, and the filter first drives the robot forward,
    onto the strip. The trial holds the scenario to it (world.check_start_pad)."""
    from rnbf_cli.control.seen import CELL_M

    disc = scenario.robot.radius + (2 + math.sqrt(2)) * CELL_M
    return scenario.robot.radius + PAD_SLACK_M, scenario.camera.blind_range, disc


def start_memory(scenario: Scenario, world: World, noise, margin: float):
    """The `seen` barrier's memory, with the start pad (start_pad) taken as seen free."""
    from rnbf_cli.control.seen import SeenSpace, band_top

    rob = scenario.robot
    top = band_top(rob.height, scenario.camera.height, rob.radius, margin)
    mem = SeenSpace(world.frame, top, noise=noise if noise.name != "none" else None)
    half, ahead, disc = start_pad(scenario)
    x, y, th = (float(v) for v in scenario.start)
    mem.clear_pad((x, y), (math.cos(th), math.sin(th)), half, ahead, disc)
    world.check_start_pad(mem, half, ahead, disc)
    return mem


def _learned_distance(learned, world: World, state) -> float:
    """The learned field's distance from the robot's axis (min over its heights), beside the
    truth's `World.axis_distance`; NaN for the methods that learn nothing."""
    if learned is None:
        return math.nan
    s, _ = learned.query(world.axis_points(state).astype(np.float32))
    return float(np.min(s))


def _gradient_up(learned, world: World, state) -> float:
    """How far out of the plane the learned field's gradient at the camera points: |g . up| / |g|,
    1 where the floor is the nearest surface it knows (what binds iSDF under `rnbf-code`, Table I's
    finding); NaN for the methods that learn nothing."""
    if learned is None:
        return math.nan
    _, g = learned.query(world.camera_pose(state)[:3, 3][None].astype(np.float32))
    norm = float(np.linalg.norm(g[0]))
    return abs(float(g[0] @ world.frame.up)) / norm if norm > 0 else math.nan


def closest_approach(ticks: dict, scenario: Scenario) -> dict:
    """Where the robot came nearest an obstacle (its contact, when it collided): the tick, the
    clearance, the heights above the floor at which the obstacle lay inside the robot's cylinder
    (None when it never did), the height of the nearest point (the lowest, on a tie) and the true
    distance at the camera's height, where the `point` barrier reads the field: a contact far below
    the camera shows there as a larger distance."""
    k = int(np.argmin(ticks["clearance"]))
    prof, heights = ticks["axis_true"][k], ticks["axis_heights"]
    inside = heights[prof < scenario.robot.radius]
    return {
        "t_s": float(ticks["t"][k]),
        "clearance_m": float(ticks["clearance"][k]),
        # heights to the millimetre: the axis samples are multiples of 5 cm up to float error
        "contact_heights_m": [round(float(inside.min()), 3), round(float(inside.max()), 3)] if inside.size else None,
        "nearest_height_m": round(float(heights[int(np.argmin(prof))]), 3),
        "camera_height_m": scenario.camera.height,
        "true_at_camera_m": float(ticks["true_camera"][k]),
    }


def summarise(ticks: dict, scenario: Scenario, opts: TrialOptions, outcome: str, t_end, learned, cfg) -> dict:
    xy = np.stack([ticks["x"], ticks["y"]], 1)
    moving = ticks["t"] + 1e-9 >= scenario.wait_s
    near = ticks["true"] < ERROR_RANGE_M  # where the barrier matters; far off, both are just "far"
    err = np.abs(ticks["est"] - ticks["true"])[near]
    out = {
        "scenario": scenario.name,
        "method": opts.method,
        "seed": opts.seed,
        "barrier": opts.barrier_name,
        "clock": opts.clock,
        "noise": opts.noise,
        "preset": opts.preset,
        "sdf_rate_hz": opts.sdf_rate,
        "controller_hz": opts.rate,
        "outcome": outcome,
        "safe": outcome != "collided",
        "reached": outcome == "reached",
        "duration_s": None if outcome != "reached" else round(float(t_end) - scenario.wait_s, 3),
        "min_clearance_m": float(ticks["clearance"].min()),
        "path_length_m": float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum()),
        "interventions": float(ticks["active"][moving].mean()) if moving.any() else 0.0,
        "infeasible_ticks": int((ticks["feasible"] == 0).sum()),
        "guarded_ticks": int((ticks["guarded"] > 0).sum()),  # the step guard replaced the QP's input (seen)
        "final_goal_distance_m": float(np.hypot(*(np.asarray(scenario.goal) - xy[-1]))),
        "ticks": int(len(ticks["t"])),
        "closest": closest_approach(ticks, scenario),
        "filter_ms_median": float(np.median(ticks["filter_ms"])),
        "cbf": {"margin": cfg.margin, "gamma": cfg.gamma, "alpha": cfg.alpha, "a": cfg.a},
    }
    if learned is not None:
        out |= {
            "sdf_updates": learned.updates,
            "sdf_step_ms_median": float(np.median(learned.step_ms or [0.0])),
            "sdf_error_mean_m": float(np.mean(err)) if err.size else None,
            "sdf_error_max_m": float(np.max(err)) if err.size else None,
            "sdf_signed_error_mean_m": float(np.mean((ticks["est"] - ticks["true"])[near])) if err.size else None,
            # the moving ticks where the field's gradient at the camera pointed over 45 degrees out of the plane
            "camera_gradient_up_share": float(np.mean(ticks["camera_up"][moving] > FLOOR_PULL)) if moving.any() else None,
            "true_at_camera_median_m": float(np.median(ticks["true_camera"][moving])) if moving.any() else None,
        }
    return out
