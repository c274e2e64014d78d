"""The CBF-QP safety filter: the SDF and its gradient at the robot's point feed one barrier
constraint on the shifted unicycle's input.

    h(xi) = SDF(xi) - margin             (margin: at least the camera-to-robot-centre distance)
    h' = grad h . G(theta) u >= -gamma h  (a linear extended class-K function)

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
from rnbf_cli.control.unicycle import input_matrix

DEADLOCK_SPEED = 0.05  # m/s: below it, with the nominal asking for more, the filter holds the robot still
MAX_RATE_HZ = 1000.0  # past this a check of a recording is millions of QP solves, and no robot runs so fast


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


class SafetyFilter:
    """`barrier(field, xi)` -> (h, in-plane gradient); default: the SDF at the plane point minus
    cfg.margin (control/barrier.py has the robot-shaped ones)."""

    def __init__(self, field, frame: PlanarFrame, cfg: CBFConfig, barrier=None):
        self.field, self.frame, self.cfg = field, frame, cfg
        self._barrier = barrier if barrier is not None else PointBarrier(frame, 0.0, cfg.margin)
        self._side = 0.0  # the way a deadlock is being turned out of (+1 left, -1 right), 0 when none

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
        return FilterStep(u, h, grad, (c, d), sol.active, sol.feasible)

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
