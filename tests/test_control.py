"""The controller: the closed-form CBF-QP against a real QP solver, the shifted unicycle against
its differential equation, and the safety filter keeping a robot out of known obstacles."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from rnbf_cli.control import qp
from rnbf_cli.control.cbf import CBFConfig, SafetyFilter
from rnbf_cli.control.plane import PlanarFrame
from rnbf_cli.control.unicycle import input_matrix, step, tracking_input
from rnbf_cli.fields.analytic import PlaneField, SphereField

LO, HI = (-0.5, -1.5), (1.0, 1.5)


def test_closed_form_qp_equals_clarabel_on_random_problems():
    rng = np.random.default_rng(0)
    counts = {"free": 0, "active": 0, "infeasible": 0}
    for _ in range(400):
        u_nom, c, d = rng.normal(size=2) * 1.5, rng.normal(size=2), float(rng.normal() * 1.5)
        fast, ref = qp.solve(u_nom, c, d, LO, HI), qp.solve_reference(u_nom, c, d, LO, HI)
        assert fast.feasible == ref.feasible
        if not fast.feasible:
            counts["infeasible"] += 1
            continue
        counts["active" if fast.active else "free"] += 1
        np.testing.assert_allclose(fast.u, ref.u, atol=1e-6)
        assert c @ fast.u >= d - 1e-9
        assert np.all(fast.u >= np.array(LO) - 1e-12) and np.all(fast.u <= np.array(HI) + 1e-12)
    assert min(counts.values()) > 40, counts  # every branch was exercised


def test_weighted_qp_matches_clarabel():
    """The RNBF code's cost (v - v_nom)^2 + 1e-4 (omega - omega_nom)^2, solved by scaling omega."""
    rng = np.random.default_rng(3)
    active = 0
    for _ in range(200):
        u_nom, c, d = rng.normal(size=2) * 1.5, rng.normal(size=2), float(rng.normal())
        fast, ref = qp.solve(u_nom, c, d, LO, HI, w_weight=1e-4), qp.solve_reference(u_nom, c, d, LO, HI, 1e-4)
        assert fast.feasible == ref.feasible
        if fast.feasible:
            scale = np.array([1.0, 1e-2])  # compare in the scaled inputs (v, sqrt(w) omega) the cost sees
            np.testing.assert_allclose(fast.u * scale, ref.u * scale, atol=1e-6)
            active += fast.active
    assert active > 30
    # cheap turning: the filter changes omega, hardly v, where it can
    sol = qp.solve([0.5, 0.0], [1.0, 0.3], 0.6, LO, HI, w_weight=1e-4)
    assert abs(sol.u[0] - 0.5) < 0.01 and sol.u[1] > 0.3


def test_infeasible_qp_returns_the_input_that_raises_the_barrier_fastest():
    sol = qp.solve([0.5, 0.0], [1.0, -2.0], 10.0, LO, HI)
    assert not sol.feasible
    np.testing.assert_allclose(sol.u, [HI[0], LO[1]])


def test_exact_step_follows_the_shifted_unicycle_equations():
    a, u, dt = 0.3, np.array([0.7, 0.9]), 0.4
    x = np.array([1.0, -2.0, 0.3])
    fine = x.copy()
    for _ in range(20000):  # Euler on x' = cos v - a sin w, y' = sin v + a cos w, theta' = w
        th = fine[2]
        fine = fine + (dt / 20000) * np.array(
            [math.cos(th) * u[0] - a * math.sin(th) * u[1], math.sin(th) * u[0] + a * math.cos(th) * u[1], u[1]]
        )
    np.testing.assert_allclose(step(x, u, dt, a), fine, atol=1e-4)
    np.testing.assert_allclose(step(x, np.array([0.5, 0.0]), 2.0, a), [1 + math.cos(0.3), -2 + math.sin(0.3), 0.3])


def test_tracking_input_gives_the_requested_point_velocity():
    state, ref, vel = np.array([0.0, 0.0, 0.7]), np.array([1.0, 0.5]), np.array([0.2, -0.1])
    u = tracking_input(state, ref, vel, a=0.3, gain=2.0)
    np.testing.assert_allclose(input_matrix(0.7, 0.3) @ u, vel + 2.0 * (ref - state[:2]))


def test_planar_frame_of_a_y_down_world():
    frame = PlanarFrame.from_up([0.0, -1.0, 0.0], origin=[0.0, 1.2, 0.0])
    xi = np.array([[0.3, -0.4]])
    w = frame.to_world(xi)
    assert w[0, 1] == pytest.approx(1.2)  # stays at the robot's height
    np.testing.assert_allclose(frame.to_plane(w), xi, atol=1e-12)
    assert np.cross(frame.e1, frame.e2) @ np.array([0.0, -1.0, 0.0]) == pytest.approx(1.0)
    assert frame.heading(frame.e2) == pytest.approx(math.pi / 2)


def _drive(field, cfg, state, u_nom_fn, seconds, filtered=True):
    filt = SafetyFilter(field, PlanarFrame.from_up([0, 0, 1], [0, 0, 0]), cfg)
    hs, active = [], 0
    dt = 1.0 / cfg.rate
    for _ in range(int(seconds * cfg.rate)):
        u_nom = u_nom_fn(state)
        st = filt(state, u_nom)
        hs.append(st.h)
        active += st.active
        state = step(state, st.u if filtered else np.clip(u_nom, LO, HI), dt, cfg.a)
    return state, np.array(hs), active


def test_filter_stops_the_robot_before_a_wall():
    """Straight at a wall 2 m ahead at full speed: the filtered robot stops at the margin."""
    cfg = CBFConfig()
    wall = PlaneField(normal=(-1.0, 0.0, 0.0), offset=2.0)  # the wall x = 2, free side x < 2
    end, hs, active = _drive(wall, cfg, np.array([0.0, 0.0, 0.0]), lambda s: np.array([1.0, 0.0]), 8.0)
    assert active > 0
    assert hs.min() > -1e-3  # h = distance - margin never went negative
    assert 2.0 - end[0] == pytest.approx(cfg.margin, abs=0.02)
    unfiltered, _, _ = _drive(wall, cfg, np.array([0.0, 0.0, 0.0]), lambda s: np.array([1.0, 0.0]), 8.0, filtered=False)
    assert unfiltered[0] > 2.0  # without the filter it drives through


def test_filter_steers_around_a_pillar_to_the_goal():
    """A pillar 0.6 m beside the straight line to the goal, inside the 0.75 m it must keep
    (radius + margin): the filter bends the path around it and the robot still arrives. (Head-on,
    a CBF-QP stops in front of the obstacle instead: a known equilibrium of the method.)"""
    cfg = CBFConfig()
    pillar = SphereField(center=(2.0, 0.6, 0.0), radius=0.5)
    goal = np.array([4.0, 0.0])
    end, hs, active = _drive(
        pillar, cfg, np.array([0.0, 0.0, 0.0]), lambda s: tracking_input(s, goal, np.zeros(2), cfg.a, cfg.gain), 30.0
    )
    assert active > 0 and hs.min() > -1e-3
    assert np.linalg.norm(end[:2] - goal) < 0.05


def test_a_head_on_stop_at_the_barrier_is_turned_out_of():
    """The pillar on the straight line to the goal: the plain CBF-QP stops in front of it for
    good; with deadlock_turn the filter turns while it holds the robot still, goes round, keeps
    h >= 0 throughout and arrives."""
    pillar = SphereField(center=(2.0, 0.0, 0.0), radius=0.5)
    goal = np.array([4.0, 0.0])
    runs = {}
    for turn in (0.0, 0.75):
        cfg = CBFConfig(v_min=0.0, deadlock_turn=turn)
        nominal = lambda s, cfg=cfg: tracking_input(s, goal, np.zeros(2), cfg.a, cfg.gain)  # noqa: E731
        runs[turn] = _drive(pillar, cfg, np.array([0.0, 0.0, 0.0]), nominal, 40.0)
    (stuck, hs0, _), (end, hs, active) = runs[0.0], runs[0.75]
    assert abs(stuck[1]) < 1e-6 and stuck[0] < 2.0 - 0.5 - 0.2  # still on the line, in front of the pillar
    assert active > 0 and hs0.min() > -1e-3 and hs.min() > -1e-3
    assert np.linalg.norm(end[:2] - goal) < 0.05


def test_offline_check_stops_a_recorded_path_that_runs_through_a_wall():
    """run_check on a known field: the recorded path drives through the wall x = 2; the
    closed-loop robot stops at the margin, and the recorded motion is flagged as outside the
    CBF condition before the wall."""
    from rnbf_cli.control.check import Reference, run_check, summarise

    wall = PlaneField(normal=(-1.0, 0.0, 0.0), offset=2.0)
    t = np.linspace(0.0, 6.0, 61)
    ref = Reference(t, np.stack([0.5 * t, np.zeros_like(t)], 1), np.zeros_like(t), PlanarFrame.from_up([0, 0, 1], [0, 0, 0]))
    cfg = CBFConfig()
    truth = lambda p: 2.0 - p[:, 0]  # noqa: E731  signed distance to the wall
    rec = run_check(lambda _t: wall, ref, cfg, truth)
    summary = summarise(rec, cfg, "wall", fail_below=0.05)
    assert summary["ticks"] == 121 and summary["passed"]
    assert summary["closed_loop"]["min_clearance_m"] == pytest.approx(cfg.margin, abs=0.02)
    assert summary["recorded"]["min_clearance_m"] < 0  # the recording went through
    assert summary["recorded"]["violating_ticks"] > 0
    # at 0.5 m/s toward the wall, h' = -0.5 >= -gamma h fails exactly where h < 0.5 / gamma
    h_rec = 2.0 - rec["ref_x"] - cfg.margin
    clear = np.abs(h_rec - 0.5 / cfg.gamma) > 0.03
    np.testing.assert_array_equal(rec["rec_violates"][clear], (h_rec < 0.5 / cfg.gamma)[clear])


def test_cbf_check_cli_on_a_trained_fixture_run(cli, trained_fixture_run, tmp_path):
    import json

    from rnbf_cli.render.raycast import MeshRenderer

    from conftest import FIXTURES

    args = (
        "cbf-check",
        trained_fixture_run,
        "--gt",
        FIXTURES / "scene_mesh.ply",
        "--v-range",
        "-0.5 4",
        "--w-range",
        "-10 10",
        "--json",
    )
    r = cli(*args, "--out", tmp_path / "a")
    s = json.loads(r.stdout)
    assert s["ticks"] == int(np.floor(s["duration_s"] * 20)) + 1 and s["field"] == "snapshots"
    for f in ("trajectory_png", "barrier_png", "summary", "ticks"):
        assert (tmp_path / "a" / Path(s["files"][f]).name).stat().st_size > 1000
    ticks = np.load(tmp_path / "a" / "ticks.npz")
    plane = PlanarFrame(*(np.asarray(s["plane"][k]) for k in ("origin", "e1", "e2")))
    world = plane.to_world(np.stack([ticks["x"], ticks["y"]], 1))
    true = MeshRenderer(FIXTURES / "scene_mesh.ply").unsigned_distance(world)
    np.testing.assert_allclose(ticks["true"], true, atol=1e-5)  # the clearance is the mesh's
    assert s["closed_loop"]["min_clearance_m"] == pytest.approx(float(true.min()))
    assert s["passed"] == (true.min() >= 0.05)
    assert 0 < s["closed_loop"]["interventions"] < 1
    # deterministic: a second report has the same numbers (timings aside)
    s2 = json.loads(cli(*args, "--out", tmp_path / "b").stdout)
    assert s2["closed_loop"] == s["closed_loop"] and s2["recorded"] == s["recorded"]
    # never overwrites without --force; a failed check exits 5 and still writes its report
    from conftest import error_line

    assert "already exists" in error_line(cli(*args, "--out", tmp_path / "a", expect=4))
    bad = cli(*args, "--out", tmp_path / "a", "--force", "--fail-below", "5", expect=5)
    assert json.loads(bad.stdout)["passed"] is False and (tmp_path / "a" / "cbf_check.json").exists()
    assert "--field" in error_line(cli("cbf-check", trained_fixture_run, "--field", "latest", expect=2))


def test_goal_input_drives_the_point_to_the_goal():
    """The paper's nominal controller: full speed toward the goal, omega = psi / dt (saturated)."""
    from rnbf_cli.control.unicycle import goal_input

    a, dt, goal = 0.3, 0.05, np.array([3.0, 2.0])
    state = np.array([0.0, 0.0, math.pi / 2 + 1.0])  # facing away from the goal
    u = goal_input(state, goal, 0.5, dt)
    psi = math.atan2(2.0, 3.0) - state[2]
    assert u[0] == 0.5 and u[1] == pytest.approx(math.atan2(math.sin(psi), math.cos(psi)) / dt)
    ticks = 0
    while np.linalg.norm(state[:2] - goal) >= 0.1 and ticks < 400:
        u = goal_input(state, goal, 0.5, dt)
        u[1] = np.clip(u[1], -1.5, 1.5)
        state = step(state, u, dt, a)
        ticks += 1
    assert np.linalg.norm(state[:2] - goal) < 0.1
    assert ticks * dt < 1.3 * np.linalg.norm(goal) / 0.5 + 3.0  # a straight run plus the turn


def test_the_step_guard_keeps_the_body_out_of_a_funnel_that_the_linearised_qp_drives_into():
    """A memory whose free space is a funnel narrowing below the body's width, the goal at its
    closed end. The distance to its walls has a ridge along the funnel's axis, where the
    gradient flips: the QP's turns (nearly free at the trials' 1e-4 turning weight) alternate
    across it, and the linearised constraint, met at every tick, takes the body into the walls.
    With the barrier's certificate the filter checks each input one exact step ahead: the
    certified clearance never goes below 0, nor does its bound along each tick's swept path."""
    from rnbf_cli.control.barrier import BodyBarrier, PointBarrier
    from rnbf_cli.control.seen import FREE, SeenBarrier, SeenSpace
    from rnbf_cli.control.unicycle import goal_input

    frame = PlanarFrame.from_up([0, 0, 1], [0, 0, 0])
    mem = SeenSpace(frame, height=0.5, half_size_m=3.0)
    mem._place(np.zeros(2))
    c = mem.column_centres()
    mem.state[:] = FREE
    mem.state[(np.abs(c[..., 1]) > np.maximum(0.32, 1.2 - 0.4 * c[..., 0])) | (c[..., 0] > 2.5)] = 0
    mem._update(np.zeros(2))
    seen = SeenBarrier(mem, PointBarrier(frame, 1.0, 0.4), BodyBarrier.cylinder(frame, 0.3, 1.0, 0.1))
    uncertified = lambda field, xi: seen(field, xi)  # noqa: E731  the same barrier, no certificate
    cfg = CBFConfig(margin=0.1, v_min=0.0, w_weight=1e-4, deadlock_turn=0.75)
    far = PlaneField(normal=(-1.0, 0.0, 0.0), offset=50.0)  # the field at the camera: nothing near
    dt, goal, worst = 1.0 / cfg.rate, np.array([2.4, 0.0]), {}
    for name, barrier in (("plain", uncertified), ("guarded", seen)):
        filt, state, worst[name], guarded = SafetyFilter(far, frame, cfg, barrier), np.array([-1.5, 0.05, 0.0]), np.inf, 0
        for _ in range(400):
            st = filt(state, np.clip(goal_input(state, goal, 0.5, dt), cfg.lo, cfg.hi))
            nxt = step(state, st.u, dt, cfg.a)
            c0, c1 = seen.certified(state[:2])[0], seen.certified(nxt[:2])[0]
            worst[name] = min(worst[name], c1, (c0 + c1 - math.hypot(st.u[0], cfg.a * st.u[1]) * dt) / 2)
            state, guarded = nxt, guarded + st.guarded
        assert (guarded > 0) == (name == "guarded")
    assert worst["plain"] < -0.1  # the body well inside the walls
    assert worst["guarded"] >= 0.0
