"""The CBF-QP safety filter: the SDF and its gradient at the robot's point feed one barrier
constraint on the shifted unicycle's input.

    h(xi) = SDF(xi) - margin             (margin: at least the camera-to-robot-centre distance)
    h' = grad h . G(theta) u >= -gamma h  (a linear extended class-K function)

Where the barrier can also say, exactly and cheaply, how far the body is from what it must not
touch (`certified`: the seen barrier's memory), the filter checks each input one exact step
ahead (`_guard`): a linearised constraint on a barrier with kinks (a distance between two
obstacles) is met by turns that alternate and cancel while the body drifts in. When the QP has
no solution and that certified term binds, the nominal input goes to the guard in place of the
QP's box corner (full speed towards the gradient, whose turn flips with it at a kink).

The robot moves in a plane: `PlanarFrame` (plane.py) maps planar points and headings to the world frame
of the field, which need not be z-up (7-Scenes' world is its first camera's frame), and takes
the in-plane part of the 3-D SDF gradient.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rnbf_cli.control import qp
from rnbf_cli.control.barrier import PointBarrier
from rnbf_cli.control.plane import PlanarFrame
from rnbf_cli.control.unicycle import input_matrix, step

DEADLOCK_SPEED = 0.05  # m/s: below it, with the nominal asking for more, the filter holds the robot still
MAX_RATE_HZ = 1000.0  # past this a check of a recording is millions of QP solves, and no robot runs so fast
GUARD_REVERSE = 0.25  # m/s: the step guard's slowest way back out, over ground the memory certifies


@dataclass
class CBFConfig:
    a: float = 0.3  # look-ahead of the controlled point (the RNBF code's value)
    margin: float = 0.25  # metres subtracted from the SDF
    gamma: float = 1.0  # alpha(h) = gamma h
    v_min: float = -0.5  # input bounds of the RNBF code
    v_max: float = 1.0
    w_min: float = -1.5
    w_max: float = 1.5
    rate: float = 20.0  # controller rate (Hz)
    gain: float = 1.0  # nominal tracking gain (1/s)
    alpha: str = "linear"  # alpha(h): linear (gamma h) or quintic (gamma h^5, the RNBF code with gamma 15)
    w_weight: float = 1.0  # cost weight of omega against v (the RNBF code: 1e-4)
    w_weight_below: float | None = None  # the weight applies while h is below this, else 1; None: always (the RNBF code: 1 m)
    stop_infeasible: bool = False  # when no input satisfies the constraint: stop (the RNBF code)
    pass_zero_gradient: bool = False  # a zero barrier gradient passes the nominal input (the RNBF code)
    deadlock_turn: float = 0.0  # rad/s turned while the barrier holds the robot still (0: never; the trials: 0.75)

    def validate(self) -> "CBFConfig":
        """Refuse gains and bounds that make no controller (NaN included), naming the flag."""
        from rnbf_cli.errors import ConfigError

        vals = [self.a, self.margin, self.gamma, self.rate, self.gain, *self.lo, *self.hi]
        if not all(math.isfinite(v) for v in vals):
            raise ConfigError("--rate, --margin, --gamma, --lookahead, --gain and the input ranges must be finite")
        if not (self.rate > 0 and self.margin >= 0 and self.gamma > 0 and self.a > 0):
            raise ConfigError("--rate, --gamma and --lookahead must be positive and --margin not negative")
        if self.rate > MAX_RATE_HZ:
            raise ConfigError(
                f"--rate {self.rate:g}: at most {MAX_RATE_HZ:g} Hz (a controller tick per "
                f"{1000 / MAX_RATE_HZ:g} ms; the paper's runs at 20)"
            )
        if self.alpha not in ("linear", "quintic") or not self.w_weight > 0:
            raise ConfigError("the CBF's alpha must be linear or quintic and its omega weight positive")
        if not (self.v_min < self.v_max and self.w_min < self.w_max):
            raise ConfigError("--v-range and --w-range need min < max")
        return self

    def published_controller(self) -> "CBFConfig":
        """The RNBF authors' controller constants (../shared/METHOD.md): alpha(h) = 15 h^5, turning
        1e-4 as costly as braking while h < 1, stop when infeasible, a zero gradient passes."""
        self.gamma, self.alpha, self.w_weight, self.w_weight_below = 15.0, "quintic", 1e-4, 1.0
        self.stop_infeasible = self.pass_zero_gradient = True
        self.deadlock_turn = 0.0  # theirs has no way out of a head-on stop
        return self

    @property
    def lo(self) -> tuple[float, float]:
        return (self.v_min, self.w_min)

    @property
    def hi(self) -> tuple[float, float]:
        return (self.v_max, self.w_max)


@dataclass
class FilterStep:
    u: np.ndarray  # the filtered input (v, omega)
    h: float  # barrier value at the robot's point
    grad: np.ndarray  # in-plane barrier gradient
    constraint: tuple[np.ndarray, float]  # (c, d) of c . u >= d
    active: bool
    feasible: bool
    guarded: bool = False  # the step guard replaced the QP's input


class SafetyFilter:
    """`barrier(field, xi)` -> (h, in-plane gradient); default: the SDF at the plane point minus
    cfg.margin (control/barrier.py has the robot-shaped ones)."""

    def __init__(self, field, frame: PlanarFrame, cfg: CBFConfig, barrier=None):
        self.field, self.frame, self.cfg = field, frame, cfg
        self._barrier = barrier if barrier is not None else PointBarrier(frame, 0.0, cfg.margin)
        self._side = 0.0  # the way a deadlock is being turned out of (+1 left, -1 right), 0 when none
        self._certified = getattr(self._barrier, "certified", None)  # planar point -> the body's certified clearance

    def barrier(self, xi) -> tuple[float, np.ndarray]:
        """h and its in-plane gradient at the planar point xi."""
        return self._barrier(self.field, xi)

    def constraint(self, state, h: float, grad: np.ndarray) -> tuple[np.ndarray, float]:
        alpha = h if self.cfg.alpha == "linear" else h**5
        return input_matrix(float(state[2]), self.cfg.a).T @ grad, -self.cfg.gamma * alpha

    def __call__(self, state, u_nom, at=None) -> FilterStep:
        """The filtered input at `state`; `at`: the planar point to read the barrier at, when it
        is not the robot's (the RNBF code reads it at the last trained frame's pose)."""
        cfg = self.cfg
        h, grad = self.barrier(state[:2] if at is None else at)
        c, d = self.constraint(state, h, grad)
        if cfg.pass_zero_gradient and not np.any(grad):
            u = np.clip(np.asarray(u_nom, float), cfg.lo, cfg.hi)
            return FilterStep(u, h, grad, (c, d), False, True)
        w = cfg.w_weight if cfg.w_weight_below is None or h < cfg.w_weight_below else 1.0
        sol = qp.solve(u_nom, c, d, cfg.lo, cfg.hi, w_weight=w)
        if cfg.deadlock_turn > 0 and sol.feasible:
            sol = self._out_of_deadlock(state, u_nom, grad, sol, (c, d), w)
        u = sol.u if sol.feasible or not cfg.stop_infeasible else np.zeros(2)
        guarded = False
        if self._certified is not None and at is None:
            if not sol.feasible and getattr(self._barrier, "memory_binds", False):
                u = np.clip(np.asarray(u_nom, float), cfg.lo, cfg.hi)  # the guard, not a corner, keeps it
            u, guarded = self._guard(state, u)
        return FilterStep(u, h, grad, (c, d), sol.active, sol.feasible, guarded)

    def _guard(self, state, u) -> tuple[np.ndarray, bool]:
        """The input held for one tick, checked against the certified clearance c one exact step
        ahead (unicycle.step). The body sweeps a path of length L = |(v, a omega)| dt, and c is
        1-Lipschitz, so along it c >= (c0 + c1 - L) / 2: c0 + c1 >= L keeps every point of the
        path clear. Nor may a step end below one tick's turn in place at full rate unless it
        raises c: from there the robot can still turn away (at c near 0 no move certifies).
        Where `u` fails, the nearest input (in the point's velocity) that passes: u's speed, half
        or a quarter of it, each with u's turn, half of it or none; a turn in place either way; a
        slow move up c's gradient, or straight back, reversing at up to GUARD_REVERSE (the check
        certifies the space behind as it does the space ahead); else the stop, which from a
        clear pose always passes. From a pose already short of clear (space the memory no longer
        calls free), `u` if it raises c, else the input that raises c most, else the stop."""
        cfg = self.cfg
        dt, a = 1.0 / cfg.rate, cfg.a
        floor = a * max(abs(cfg.w_min), abs(cfg.w_max)) * dt
        c0, up = self._certified(state[:2])

        def passes(cand) -> tuple[bool, float]:
            c1 = self._certified(step(state, cand, dt, a)[:2])[0]
            if c0 < 0:
                return c1 > c0, c1
            return c0 + c1 >= math.hypot(cand[0], a * cand[1]) * dt and c1 >= min(c0, floor), c1

        if passes(u)[0]:
            return u, False
        lean = np.linalg.solve(input_matrix(float(state[2]), a), up)  # (v, omega) moving the point up c
        cands = [np.array([v, w]) for v in (u[0], u[0] / 2, u[0] / 4) for w in (u[1], u[1] / 2, 0.0)][1:]  # u itself failed
        cands += [np.array([0.0, cfg.w_max]), np.array([0.0, cfg.w_min]), lean * 0.25, lean * 0.1]
        cands += [np.array([-GUARD_REVERSE, 0.0]), np.array([-GUARD_REVERSE / 2, 0.0])]
        lo = (min(cfg.v_min, -GUARD_REVERSE), cfg.w_min)
        best, best_key = np.zeros(2), math.inf
        for cand in (np.clip(cand, lo, cfg.hi) for cand in cands):
            ok, c1 = passes(cand)
            key = math.hypot(cand[0] - u[0], a * (cand[1] - u[1])) if c0 >= 0 else -c1  # nearest; most recovered
            if ok and key < best_key:
                best, best_key = cand, key
        return best, True

    def _out_of_deadlock(self, state, u_nom, grad, sol, cd, w):
        """A robot driven straight at its barrier stops there for good: the barrier's gradient
        points back along its heading, so turning changes h only at second order and the QP
        keeps the nominal's zero turn. While the filter holds it (active, nearly still, the
        nominal asking to drive on), solve again with a turn of deadlock_turn towards the side the
        gradient leans to (left when it leans to neither), the same side until the robot moves
        on. The constraint stays in the QP, so the turn is as safe as any other input."""
        still = sol.active and sol.u[0] < DEADLOCK_SPEED and u_nom[0] > DEADLOCK_SPEED
        if not still:
            self._side = 0.0
            return sol
        if self._side == 0.0:
            th = float(state[2])
            lean = float(np.dot(grad, [-math.sin(th), math.cos(th)]))
            self._side = 1.0 if lean >= -1e-9 * max(float(np.linalg.norm(grad)), 1.0) else -1.0
        turned = np.array([u_nom[0], self._side * self.cfg.deadlock_turn])
        return qp.solve(turned, cd[0], cd[1], self.cfg.lo, self.cfg.hi, w_weight=w)
