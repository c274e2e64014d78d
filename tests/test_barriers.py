"""The barriers the CBF-QP keeps non-negative: sound with the true distance over random poses of
every scenario, safe and arriving in every scenario's closed loop with the true field, the
published controller's own loop, and the same choices in cbf-check."""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import FIXTURES, ROOT, error_line, shared_data

SCENARIOS = sorted((ROOT / "scenarios").glob("*.yaml"))


def test_the_default_barrier_allows_no_pose_whose_body_meets_an_obstacle():
    """10,000 random robot poses over every scene in scenarios/ (each state of a changing one),
    judged with the true distance at the margin 0: the default barrier has no counterexample (h
    >= 0 with an obstacle inside the robot's cylinder), where the paper's point barrier, read at
    the camera, has hundreds. The same body barrier without its half-spacing term, sampled as
    it once was (5 heights from 0.1 m), lets some through: the test sees a gap between heights."""
    from rnbf_cli.control.barrier import DEFAULT_BARRIER, BodyBarrier, resolve_barrier
    from rnbf_cli.sim.scenario import load_scenario
    from rnbf_cli.sim.scenes import load_scene
    from rnbf_cli.sim.soundness import check_world, random_poses, soundness
    from rnbf_cli.sim.world import World

    shared_data("replica-office0")  # scenarios/replica-office0.yaml reads its mesh
    res = soundness(SCENARIOS, 10000, seed=0)
    total = res["total"]
    assert res["poses"] >= 10000 and {w["scenario"] for w in res["worlds"]} == {p.stem for p in SCENARIOS}
    default = resolve_barrier(DEFAULT_BARRIER, true_distance=True)  # what the default is on the true SDF
    assert default == "body"
    assert total[default]["counterexamples"] == 0
    assert total[default]["collisions"] > 2000  # the poses do meet obstacles
    assert total["point"]["counterexamples"] > 300, total

    sc = load_scenario(ROOT / "scenarios" / "hospital-2-cart.yaml")
    world = World(load_scene(sc.scene, sc.up, sc.floor_height), sc)
    world.at(0.0)
    old = BodyBarrier(world.frame, np.linspace(0.1, sc.robot.height, 5), sc.robot.radius, 0.0)
    old.margin = -old.gap  # cancels the half-spacing term: min SDF - radius
    poses = random_poses(world, 3000, np.random.default_rng(1))
    assert check_world(world, {"old": old}, poses)["old"]["counterexamples"] > 0


def test_the_body_barrier_samples_both_ends_and_subtracts_half_its_spacing():
    from rnbf_cli.control.barrier import BodyBarrier
    from rnbf_cli.control.plane import PlanarFrame
    from rnbf_cli.fields.analytic import SphereField

    frame = PlanarFrame.from_up([0, 0, 1], [0, 0, 0])
    b = BodyBarrier.cylinder(frame, 0.3, 1.2, 0.1)
    assert b.heights[0] == 0.0 and b.heights[-1] == pytest.approx(1.2) and np.diff(b.heights).max() <= 0.1 + 1e-12
    # a 2 cm ball 0.5 m from the axis at 0.55 m, between two samples: h = nearest sample's distance - 0.3 - 0.05 - 0.1
    ball = SphereField(center=(0.5, 0.0, 0.55), radius=0.02)
    h, g = b(ball, np.zeros(2))
    assert h == pytest.approx(np.hypot(0.5, 0.05) - 0.02 - 0.45, abs=1e-5)
    assert h <= 0.5 - 0.02 - 0.3 - 0.1  # below what the axis point level with the ball allows
    np.testing.assert_allclose(g / np.linalg.norm(g), [-1.0, 0.0], atol=1e-3)  # away from the ball
    np.testing.assert_allclose(b.values(ball, np.zeros((1, 2))), [h], atol=1e-5)


@pytest.mark.slow(minutes=1)
def test_the_true_field_with_the_default_barrier_is_safe_and_reaches_every_scenario(cli, tmp_path):
    """`parametric` (the scene's true SDF) with the default barrier: every scenario in scenarios/
    safe and reached, never reversing; the point barrier at the camera hits a bed in the bedside
    scenario."""
    shared_data("replica-office0")
    res = cli("simulate", *SCENARIOS, "--out", tmp_path / "s", "--method", "parametric", "--jobs", "2", "--json")
    trials = json.loads(res.stdout[res.stdout.index("{") :])["trials"]
    assert len(trials) == len(SCENARIOS)
    for t in trials:
        assert t["barrier"] == "body" and t["outcome"] == "reached" and t["safe"], t
        z = np.load(t["files"]["ticks"])
        assert z["v"].min() >= 0 and z["clearance"].min() > 0  # no reversing into what no frame has seen
    bedside = ROOT / "scenarios" / "hospital-4-bedside.yaml"
    res = cli("simulate", bedside, "--out", tmp_path / "p", "--method", "parametric", "--barrier", "point", "--json")
    (t,) = json.loads(res.stdout[res.stdout.index("{") :])["trials"]
    assert t["outcome"] == "collided" and t["closest"]["contact_heights_m"][1] < 1.1  # below the camera


def test_the_published_controller_holds_its_input_for_half_a_second(cli, tmp_path):
    """--barrier rnbf-code runs the RNBF code's loop: an input every 0.5 s, held for the ten
    controller ticks between, with its own bounds (reversing allowed) and constants."""
    from rnbf_cli.sim.scenario import load_scenario
    from rnbf_cli.sim.trial import TrialOptions, cbf_config

    box = ROOT / "scenarios" / "box.yaml"
    res = cli("simulate", box, "--out", tmp_path / "s", "--method", "parametric", "--barrier", "rnbf-code", "--json")
    (t,) = json.loads(res.stdout[res.stdout.index("{") :])["trials"]
    z = np.load(t["files"]["ticks"])
    moving = z["t"] >= 2.0
    u = np.stack([z["v"], z["w"]], 1)[moving]
    blocks = u[: len(u) // 10 * 10].reshape(-1, 10, 2)
    assert np.all(blocks == blocks[:, :1]) and len(np.unique(blocks[:, 0], axis=0)) > 3
    cfg = cbf_config(TrialOptions(barrier="rnbf-code"), load_scenario(box))
    assert (cfg.gamma, cfg.alpha, cfg.w_weight, cfg.w_weight_below, cfg.v_min) == (15.0, "quintic", 1e-4, 1.0, -0.5)
    assert cfg.stop_infeasible and cfg.pass_zero_gradient
    assert cbf_config(TrialOptions(), load_scenario(box)).v_min == 0.0


def test_a_zero_gradient_passes_the_command_in_the_published_controller():
    """The RNBF code passes the nominal input through where the in-plane gradient vanishes (a
    field that is the height above a floor: an unsegmented floor), rather than stopping."""
    from rnbf_cli.control.barrier import ElevationBarrier
    from rnbf_cli.control.cbf import CBFConfig, SafetyFilter
    from rnbf_cli.control.plane import PlanarFrame
    from rnbf_cli.fields.analytic import PlaneField

    frame = PlanarFrame.from_up([0, 0, 1], [0, 0, 0])
    floor = PlaneField(normal=(0.0, 0.0, 1.0), offset=0.0)
    cfg = CBFConfig().published_controller()
    filt = SafetyFilter(floor, frame, cfg, ElevationBarrier(frame, 1.1))
    st = filt(np.zeros(3), np.array([0.5, 0.2]))
    assert st.h == pytest.approx(-0.46, abs=1e-6) and not np.any(st.grad)
    np.testing.assert_allclose(st.u, [0.5, 0.2])
    # with the gradient's pass-through off the same step stops (infeasible: 0 >= 15 * 0.46^5 fails)
    cfg.pass_zero_gradient = False
    np.testing.assert_allclose(SafetyFilter(floor, frame, cfg, ElevationBarrier(frame, 1.1))(np.zeros(3), [0.5, 0.2]).u, 0)


def test_the_latency_model_publishes_each_update_its_latency_after_it_began():
    """A simulated delay: the result of an update begun at t reaches the controller at t +
    latency, the next update waits for it, and the frame it trained on comes with it."""
    from rnbf_cli.sim.maps import OnlineMap

    class Counter(OnlineMap):
        def _step(self):
            return self.updates + 1

    class F:
        def __init__(self, i):
            self.index, self.pose = i, np.eye(4) * (i + 1)

    m = Counter(wall=False, latency_s=0.25)
    m.update(0.0, F(0))
    assert m.published is None and m.busy(0.2) and m.busy(0.2499)
    assert not m.busy(0.25) and m.published == 1 and m.published_pose[0, 0] == 1
    m.update(0.3, F(1))
    assert m.busy(0.5) and m.published == 1 and not m.busy(0.55) and m.published == 2
    now = Counter(wall=False)
    now.update(0.0, F(0))
    assert now.published == 1 and not now.busy(0.0)


@pytest.mark.parametrize("barrier", ["point", "body", "seen", "rnbf-code"])
def test_cbf_check_runs_every_barrier_on_the_fixture(cli, trained_fixture_run, tmp_path, barrier):
    """The same --barrier choices as the simulator. With the body barrier the clearance is the
    mesh's distance from the robot's cylinder, below its point, less its radius."""
    from rnbf_cli.control.plane import PlanarFrame
    from rnbf_cli.render.raycast import MeshRenderer

    args = ("cbf-check", trained_fixture_run, "--gt", FIXTURES / "scene_mesh.ply", "--barrier", barrier, "--json")
    r = cli(*args, "--robot-radius", "0.1", "--out", tmp_path / "c", expect=None)
    assert r.exit_code in (0, 5), r.output
    s = json.loads(r.stdout)
    assert s["barrier"] == barrier and (tmp_path / "c" / "barrier.png").stat().st_size > 1000
    ticks = np.load(tmp_path / "c" / "ticks.npz")
    plane = PlanarFrame(*(np.asarray(s["plane"][k]) for k in ("origin", "e1", "e2")))
    at_point = MeshRenderer(FIXTURES / "scene_mesh.ply").unsigned_distance(plane.to_world(np.stack([ticks["x"], ticks["y"]], 1)))
    if barrier in ("body", "seen"):
        assert np.all(ticks["true"] <= at_point - 0.1 + 1e-6)  # the cylinder's axis holds the point
    else:
        np.testing.assert_allclose(ticks["true"], at_point, atol=1e-5)
    if barrier == "rnbf-code":
        assert s["config"]["gamma"] == 15.0 and s["config"]["alpha"] == "quintic"


def test_cbf_check_runs_every_barrier_on_a_7scenes_run(cli, tmp_path):
    """On a real recording without a ground-truth mesh or a fitted floor: the final field judges,
    and the body barrier says where it stood the robot."""
    src = shared_data("7scenes-redkitchen")
    cli("ingest", src, tmp_path / "ds", "--max-frames", "12")
    small = ("--set", "model.hidden_layers=2", "--set", "model.hidden_dim=16", "--set", "model.concat_layer=1")
    cli("train", tmp_path / "ds", "--out", tmp_path / "run", "--floor", "none", "--max-updates", "4", "--preset", "bare", *small)
    for barrier in ("point", "body", "seen", "rnbf-code"):
        r = cli("cbf-check", tmp_path / "run", "--barrier", barrier, "--out", tmp_path / barrier, "--json", expect=None)
        assert r.exit_code in (0, 5), r.output
        s = json.loads(r.stdout)
        assert s["barrier"] == barrier and s["truth"] == "final field" and s["ticks"] > 1
        assert any("no fitted floor" in w for w in s["warnings"]) == (barrier in ("body", "seen"))
    r = cli("cbf-check", tmp_path / "run", "--barrier", "wall", "--out", tmp_path / "w", expect=2)
    assert "--barrier 'wall'" in error_line(r)
