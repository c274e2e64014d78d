"""The CBF-QP, solved exactly in closed form, and the same QP through a general solver.

    minimise  1/2 |u - u_nom|^2   subject to   c . u >= d,   lo <= u <= hi      (u in R^2)

With two inputs and one half-plane the solution needs no iterations: if the box projection of
u_nom satisfies the half-plane, it is optimal; otherwise the half-plane is active, and the
optimum is the projection of u_nom onto the line c . u = d, clipped to the segment of that line
inside the box. If the line misses the box no admissible input satisfies the constraint; the
filter then returns the box corner that increases the barrier fastest and says so.
`solve_reference` hands the same problem to Clarabel (an interior-point solver) for tests and
for the benchmark's ratio.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass
class QPSolution:
    u: np.ndarray
    active: bool  # the barrier constraint changed the nominal input
    feasible: bool  # some admissible input satisfies the constraint


def solve(u_nom, c, d: float, lo, hi, w_weight: float = 1.0) -> QPSolution:
    """`w_weight` weighs omega's deviation against v's: the cost (v - v_nom)^2 + w (w - w_nom)^2,
    solved as the unweighted problem in (v, sqrt(w) omega)."""
    if w_weight != 1.0:
        r = math.sqrt(w_weight)
        sol = solve((u_nom[0], r * u_nom[1]), (c[0], c[1] / r), d, (lo[0], r * lo[1]), (hi[0], r * hi[1]))
        return QPSolution(np.array([sol.u[0], sol.u[1] / r]), sol.active, sol.feasible)
    u0, v0 = float(u_nom[0]), float(u_nom[1])
    c0, c1 = float(c[0]), float(c[1])
    lo0, lo1, hi0, hi1 = float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])
    p0, p1 = min(max(u0, lo0), hi0), min(max(v0, lo1), hi1)
    if c0 * p0 + c1 * p1 >= d:
        return QPSolution(np.array([p0, p1]), False, True)
    nn = c0 * c0 + c1 * c1
    if nn < 1e-24:  # no gradient: the constraint is 0 >= d, and it failed
        return QPSolution(np.array([p0, p1]), False, False)
    # the line c . u = d: the point closest to the origin plus t times the unit direction e
    b0, b1 = d * c0 / nn, d * c1 / nn
    n = math.sqrt(nn)
    e0, e1 = -c1 / n, c0 / n
    t_lo, t_hi = -math.inf, math.inf
    for b, e, lo_i, hi_i in ((b0, e0, lo0, hi0), (b1, e1, lo1, hi1)):
        if abs(e) < 1e-15:
            if not lo_i - 1e-12 <= b <= hi_i + 1e-12:
                t_lo, t_hi = math.inf, -math.inf
        else:
            ta, tb = (lo_i - b) / e, (hi_i - b) / e
            t_lo, t_hi = max(t_lo, min(ta, tb)), min(t_hi, max(ta, tb))
    if t_lo > t_hi:  # the line misses the box: the best admissible input for the barrier
        return QPSolution(np.array([hi0 if c0 > 0 else lo0, hi1 if c1 > 0 else lo1]), True, False)
    t = min(max(e0 * (u0 - b0) + e1 * (v0 - b1), t_lo), t_hi)
    return QPSolution(np.array([b0 + t * e0, b1 + t * e1]), True, True)


def solve_reference(u_nom, c, d: float, lo, hi, w_weight: float = 1.0) -> QPSolution:
    """The same QP through Clarabel: A u <= b with rows -c, I, -I; cost diag(1, w_weight)."""
    import clarabel
    from scipy import sparse

    u_nom, c = np.asarray(u_nom, float), np.asarray(c, float)
    P = sparse.diags([1.0, w_weight], format="csc")
    A = sparse.csc_matrix(np.vstack([-c[None, :], np.eye(2), -np.eye(2)]))
    b = np.concatenate([[-d], np.asarray(hi, float), -np.asarray(lo, float)])
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = 1e-10
    sol = clarabel.DefaultSolver(P, -(P @ u_nom), A, b, [clarabel.NonnegativeConeT(5)], settings).solve()
    ok = str(sol.status) in ("Solved", "AlmostSolved")
    u = np.asarray(sol.x, float)
    return QPSolution(u, bool(ok and np.linalg.norm(u - np.clip(u_nom, lo, hi)) > 1e-7), ok)
