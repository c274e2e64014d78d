"""The shifted unicycle: a differential-drive robot seen through a point a metres ahead of its
wheel axis (the paper's robot model).

State (x, y, theta) is that point's position and the heading; the input is u = (v, omega):
    x' = cos(theta) v - a sin(theta) omega
    y' = sin(theta) v + a cos(theta) omega
    theta' = omega
so the point's velocity is G(theta) u with G invertible for a > 0: every planar velocity of the
point is reachable, and the CBF constraint involves both inputs (with a = 0 omega drops out).
"""

from __future__ import annotations

import math

import numpy as np


def input_matrix(theta: float, a: float) -> np.ndarray:
    """G(theta): the point's planar velocity per unit (v, omega)."""
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -a * s], [s, a * c]])


def step(state: np.ndarray, u: np.ndarray, dt: float, a: float) -> np.ndarray:
    """The state after holding u for dt, exactly: the wheel axis moves on an arc (or a line)
    and the shifted point follows it rigidly."""
    x, y, th = (float(v) for v in state)
    v, w = float(u[0]), float(u[1])
    ax, ay = x - a * math.cos(th), y - a * math.sin(th)  # the wheel-axis centre
    th2 = th + w * dt
    if abs(w) < 1e-9:
        ax, ay = ax + v * dt * math.cos(th), ay + v * dt * math.sin(th)
    else:
        r = v / w
        ax, ay = ax + r * (math.sin(th2) - math.sin(th)), ay - r * (math.cos(th2) - math.cos(th))
    return np.array([ax + a * math.cos(th2), ay + a * math.sin(th2), th2])


def tracking_input(state: np.ndarray, ref: np.ndarray, ref_vel: np.ndarray, a: float, gain: float) -> np.ndarray:
    """The nominal input that makes the point follow a reference: point velocity
    ref_vel + gain (ref - point), mapped back through G(theta)^-1 (exact for a > 0)."""
    want = np.asarray(ref_vel, float) + gain * (np.asarray(ref, float) - np.asarray(state[:2], float))
    return np.linalg.solve(input_matrix(float(state[2]), a), want)


def goal_input(state: np.ndarray, goal: np.ndarray, speed: float, dt: float) -> np.ndarray:
    """The paper's nominal controller: drive at `speed` and turn by the heading error psi
    within one control period (omega = psi / dt)."""
    d = np.asarray(goal, float) - np.asarray(state[:2], float)
    psi = math.atan2(d[1], d[0]) - float(state[2])
    psi = math.atan2(math.sin(psi), math.cos(psi))
    return np.array([speed, psi / dt])
