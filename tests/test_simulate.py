"""`rnbf simulate`: the closed loop on a generated scene with a known box, and its failure modes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import ROOT, error_line

# one xdist worker runs this whole module (make test's --dist loadgroup): box_sim, a module fixture of four trials, is built once
pytestmark = pytest.mark.xdist_group("test_simulate")

BOX = ROOT / "scenarios" / "box.yaml"
# What a trial of the box scene learns (D435 noise at 128 x 80 px, the small network below), checked
# against the scene itself: away from the surfaces its learnt slice has the scene's sign, and its
# error and the online TSDF's on the observed surfaces stay within these (measured on a 2-core AMD
# EPYC: 96.7 % of 58,891 cells, 12.7 cm and 8.2 cm).
SLICE_SIGN_AGREEMENT, LEARNT_L1_M, TSDF_L1_M = 0.9, 0.2, 0.12
# a small network and camera: the loop, not the accuracy, is under test
SMALL = [
    "--set",
    "model.hidden_layers=3",
    "--set",
    "model.hidden_dim=64",
    "--set",
    "model.concat_layer=1",
    "--set",
    "sampling.rays_per_frame=100",
    "--set",
    "optim.lr=0.0013",
]

POINT_SMALL = ["--barrier", "point", *SMALL]


@pytest.fixture(scope="module")
def box_sim(tmp_path_factory, cli):
    """The loop under test, on the paper's point barrier: with the default body barrier a learned
    field from this forward camera holds the robot at its start (D16)."""
    out = tmp_path_factory.mktemp("sim") / "box"
    methods = "parametric,rnbf,tsdf,nominal"
    res = cli("simulate", BOX, "--out", out, "--method", methods, "--trials", "1", *POINT_SMALL, "--json")
    return out, json.loads(res.stdout[res.stdout.index("{") :])


@pytest.mark.slow(minutes=5)
def test_box_scene_parametric_and_rnbf_reach_nominal_collides(box_sim):
    out, sim = box_sim
    by = {t["method"]: t for t in sim["trials"]}
    for m in ("parametric", "rnbf", "tsdf"):  # tsdf: the baseline fused online from the robot's frames
        assert by[m]["outcome"] == "reached" and by[m]["safe"], by[m]
    assert by["nominal"]["outcome"] == "collided" and not by["nominal"]["safe"], by["nominal"]
    # the filter kept its distance from the box: the true clearance stayed positive throughout
    for m in ("parametric", "rnbf", "tsdf"):
        z = np.load(by[m]["files"]["ticks"])
        assert z["clearance"].min() > 0 and np.hypot(z["x"][-1] - 4.5, z["y"][-1]) <= 0.3
    # the straight line from start to goal crosses the box: the nominal robot stopped at it
    z = np.load(by["nominal"]["files"]["ticks"])
    assert 1.3 < z["x"][-1] < 1.5 and z["clearance"][-1] < 0
    assert by["rnbf"]["sdf_updates"] >= 10 * (by["rnbf"]["duration_s"] + 2.0) - 1
    for name in ("report.md", "paths_box.png", "sim.json"):
        assert (out / name).stat().st_size > 0
    report = (out / "report.md").read_text()
    assert "| box | rnbf | 1 | 100 | 100 |" in report and "| box | tsdf | 1 | 100 | 100 |" in report
    # the animation of the rnbf trial: one frame per simulated second it kept a snapshot of
    from PIL import Image

    gif = Image.open(out / "movie_box.gif")
    from rnbf_cli.fields.run import Run

    assert gif.n_frames == len(Run(Path(by["rnbf"]["files"]["run"])).snapshots)
    assert gif.n_frames >= by["rnbf"]["duration_s"] + 2.0 - 1 and "movie_box.gif" in report


def test_the_trials_log_how_far_the_fields_gradient_at_the_camera_points_out_of_the_plane(box_sim):
    """Table I's mechanism, logged per tick: |g . up| / |g| of the learned field at the camera, 1 for
    a field whose nearest surface is the floor, 0 for a wall's; NaN where nothing is learned. The
    report sets the learned methods' shares over 45 degrees beside their outcomes."""
    from rnbf_cli.fields.analytic import PlaneField
    from rnbf_cli.sim.report import floor_pull_lines
    from rnbf_cli.sim.scenario import load_scenario
    from rnbf_cli.sim.scenes import load_scene
    from rnbf_cli.sim.trial import _gradient_up
    from rnbf_cli.sim.world import World

    sc = load_scenario(BOX)
    world = World(load_scene(sc.scene, sc.up, sc.floor_height), sc)
    state = np.array([0.5, 0.2, 0.3])
    up, side = world.frame.up, world.frame.e1
    assert _gradient_up(PlaneField(tuple(up)), world, state) == pytest.approx(1.0)
    assert _gradient_up(PlaneField(tuple(side)), world, state) == pytest.approx(0.0, abs=1e-6)
    assert _gradient_up(PlaneField(tuple(up + side)), world, state) == pytest.approx(np.sqrt(0.5), abs=1e-6)
    assert np.isnan(_gradient_up(None, world, state))
    _, sim = box_sim
    by = {t["method"]: t for t in sim["trials"]}
    z = np.load(by["rnbf"]["files"]["ticks"])
    assert np.isfinite(z["camera_up"]).all() and (0 <= z["camera_up"]).all() and (z["camera_up"] <= 1).all()
    assert np.isnan(np.load(by["parametric"]["files"]["ticks"])["camera_up"]).all()
    assert 0 <= by["rnbf"]["camera_gradient_up_share"] <= 1 and "camera_gradient_up_share" not in by["parametric"]
    row = {"scenario": "box", "trials": 2, "safe_pct": 100.0, "true_at_camera_m": 0.8}
    rows = [row | {"method": "rnbf", "reached_pct": 100.0, "gradient_up_pct": 10.0}]
    assert floor_pull_lines(rows) == []  # isdf did not run: nothing to set beside
    shown = floor_pull_lines(rows + [row | {"method": "isdf", "reached_pct": 0.0, "gradient_up_pct": 90.0}])
    hidden = floor_pull_lines(rows + [row | {"method": "isdf", "reached_pct": 100.0, "gradient_up_pct": 12.0}])
    assert "gap shows" in shown[0] and "isdf safe in 2 and reached in 0 of 2" in shown[0]
    assert "gap does not show" in hidden[0] and "12 % of its ticks against RNBF's 10 %" in hidden[0]
    own = [
        r | {"scenario": "hospital-1-column"}
        for r in rows + [row | {"method": "isdf", "reached_pct": 0.0, "gradient_up_pct": 40.0}]
    ]
    assert "On Table I's scenario (hospital-1-column): rnbf safe in 100 % and reached in 100 % of 2" in floor_pull_lines(own)[0]
    assert "isdf safe in 100 % and reached in 0 % of 2 (out of the plane at 40 %)" in floor_pull_lines(own)[0]


def _slice_truth(out_json: dict, scenario) -> tuple[np.ndarray, np.ndarray]:
    """An export-slice's values, and the scene's true SDF at the same cells (its sidecar's geometry)."""
    from rnbf_cli.sim.scenario import load_scenario
    from rnbf_cli.sim.scenes import load_scene
    from rnbf_cli.sim.world import World

    sl = out_json["outputs"][0]
    arr = np.load(sl["npy"])
    side = json.loads(Path(sl["npy"]).with_suffix(".json").read_text())
    i, j = np.meshgrid(np.arange(arr.shape[0]), np.arange(arr.shape[1]), indexing="ij")
    o, u, v = (np.asarray(side[k]) for k in ("origin", "u", "v"))
    pts = o + (i * side["voxel"])[..., None] * u + (j * side["voxel"])[..., None] * v
    sc = load_scenario(scenario)
    world = World(load_scene(sc.scene, sc.up, sc.floor_height), sc)
    world.at(0.0)
    return arr, world.parametric.sdf(pts.reshape(-1, 3).astype(np.float32)).reshape(arr.shape)


def test_a_learned_trial_keeps_a_dataset_and_run_the_other_commands_read(box_sim, cli):
    """A learned trial's dataset and run folder serve the other commands, and what they report
    agrees with the scene the robot drove in (its true SDF, its mesh)."""
    out, sim = box_sim
    rnbf = next(t for t in sim["trials"] if t["method"] == "rnbf")
    run = Path(rnbf["files"]["run"])
    ds = json.loads((Path(rnbf["files"]["dataset"]) / "manifest.json").read_text())
    assert ds["frame_count"] == (rnbf["ticks"] + 1) // 2  # the camera at 10 Hz, the controller at 20
    res = cli("export-slice", run, "--out", out / "slice", "--axis", "z", "--at", "0.5", "--json", expect=0)
    learnt, truth = _slice_truth(json.loads(res.stdout[res.stdout.index("{") :]), BOX)
    clear = np.abs(truth) > 0.3  # away from the surfaces: the learnt field's sign is the scene's
    assert clear.sum() > 100 and (np.sign(learnt[clear]) == np.sign(truth[clear])).mean() > SLICE_SIGN_AGREEMENT
    res = cli("eval", run, "--out", out / "eval", "--no-mesh", "--json", expect=0)
    learnt_l1 = json.loads(res.stdout[res.stdout.index("{") :])["runs"][0]["visible"]["observed"]["l1"]
    res = cli("cbf-check", run, "--out", out / "cbf", "--json", expect=0)  # along the path the robot drove
    check = json.loads(res.stdout[res.stdout.index("{") :])
    assert (out / "cbf" / "cbf_check.json").exists() and check["field"] == "snapshots"
    # the tsdf trial's run folder is a TSDF baseline run: eval scores it against the scene's mesh
    tsdf = next(t for t in sim["trials"] if t["method"] == "tsdf")
    res = cli("eval", tsdf["files"]["run"], "--out", out / "eval_tsdf", "--no-mesh", "--json", expect=0)
    tsdf_l1 = json.loads(res.stdout[res.stdout.index("{") :])["runs"][0]["visible"]["observed"]["l1"]
    from rnbf_cli.fields.run import Run

    assert Run(Path(tsdf["files"]["run"])).is_tsdf
    assert tsdf_l1 < TSDF_L1_M and learnt_l1 < LEARNT_L1_M, (tsdf_l1, learnt_l1)


def test_a_trial_records_where_it_came_nearest_and_where_a_collision_touched(box_sim):
    """The nominal robot drives into the box's vertical edge (1.5 m high, above the robot's 1.2 m):
    it touches over the whole axis, and the camera on that axis is as near as the contact. The
    filtered robots never let the box inside their cylinder."""
    out, sim = box_sim
    by = {t["method"]: t for t in sim["trials"]}
    c = by["nominal"]["closest"]
    assert c["contact_heights_m"] == pytest.approx([0.05, 1.2]) and c["clearance_m"] < 0
    assert c["true_at_camera_m"] == pytest.approx(c["clearance_m"] + 0.3, abs=2e-3) and c["camera_height_m"] == 1.1
    for m in ("parametric", "rnbf"):
        assert by[m]["closest"]["contact_heights_m"] is None and by[m]["closest"]["clearance_m"] > 0
    z = np.load(by["rnbf"]["files"]["ticks"])  # every tick's profile by height; its minimum is the clearance's
    assert z["axis_true"].shape == (len(z["t"]), len(z["axis_heights"]))
    np.testing.assert_allclose(z["axis_true"].min(1), z["true"])
    assert (
        "- box, nominal (1 collided): the obstacle entered the robot between 0.05 and 1.20 m" in (out / "report.md").read_text()
    )


def test_a_low_obstacle_touches_below_the_camera_and_shows_farther_at_its_height():
    """Beside a 0.6 m hospital bed, 0.2 m from its edge: the axis is 0.2 m from the bed up to its
    top and sqrt(0.2^2 + (h - 0.6)^2) above, so a 0.3 m robot overlaps it up to 0.82 m, and at the
    camera's 1.1 m the bed is 0.54 m away, beyond the radius a camera-height barrier keeps."""
    from rnbf_cli.sim.scenario import load_scenario
    from rnbf_cli.sim.scenes import load_scene
    from rnbf_cli.sim.trial import closest_approach
    from rnbf_cli.sim.world import World

    sc = load_scenario(ROOT / "scenarios" / "hospital-2-cart.yaml")
    world = World(load_scene(sc.scene, sc.up, sc.floor_height), sc)
    state = (3.2, 2.2, np.pi / 2)  # the bed at x 2.75..3.65 spans y 2.4..3.4
    prof, at_camera = world.axis_profile(state)
    expect = np.where(world.axis <= 0.6, 0.2, np.hypot(0.2, world.axis - 0.6))
    np.testing.assert_allclose(prof, expect, atol=1e-4)
    assert at_camera == pytest.approx(np.hypot(0.2, 0.5), abs=1e-4)
    assert prof.min() == pytest.approx(world.axis_distance(state))
    ticks = {
        "t": np.array([0.0]),
        "clearance": np.array([prof.min() - 0.3]),
        "axis_true": prof[None],
        "axis_heights": world.axis,
        "true_camera": np.array([at_camera]),
    }
    c = closest_approach(ticks, sc)
    assert c["contact_heights_m"] == pytest.approx([0.05, 0.8]) and c["nearest_height_m"] == pytest.approx(0.05)
    assert c["true_at_camera_m"] > sc.robot.radius


def test_rerun_skips_complete_trials(box_sim, cli):
    out, sim = box_sim
    res = cli(
        "simulate",
        BOX,
        "--out",
        out,
        "--method",
        "parametric,rnbf,tsdf,nominal",
        "--trials",
        "1",
        *POINT_SMALL,
        "--json",
        expect=0,
    )
    again = json.loads(res.stdout[res.stdout.index("{") :])
    assert again["run"]["ran"] == 0 and again["run"]["skipped"] == 4
    assert [t["outcome"] for t in again["trials"]] == [t["outcome"] for t in sim["trials"]]


def test_a_moved_simulation_folder_resumes_and_its_trials_still_read(box_sim, cli, tmp_path):
    """Moved elsewhere, the folder's trials stay complete, the report finds their files where they
    are now, and a learned trial's run finds its dataset and its scene (eval's ground truth)."""
    out, sim = box_sim
    moved = tmp_path / "moved"
    out.rename(moved)
    try:
        res = cli(
            "simulate",
            BOX,
            "--out",
            moved,
            "--method",
            "parametric,rnbf,tsdf,nominal",
            "--trials",
            "1",
            *POINT_SMALL,
            "--json",
            expect=0,
        )
        again = json.loads(res.stdout[res.stdout.index("{") :])
        assert again["run"]["ran"] == 0 and again["run"]["skipped"] == 4
        assert all(Path(f).is_relative_to(moved) for t in again["trials"] for f in t["files"].values())
        rnbf = next(t for t in again["trials"] if t["method"] == "rnbf")
        from rnbf_cli.fields.run import Run

        assert len(Run(Path(rnbf["files"]["run"])).dataset()) == (rnbf["ticks"] + 1) // 2
        res = cli("eval", rnbf["files"]["run"], "--out", tmp_path / "eval", "--no-mesh", "--every", "10", "--json", expect=0)
        scored = json.loads(res.stdout[res.stdout.index("{") :])["runs"][0]
        assert Path(scored["gt"]) == (moved / "trials" / rnbf["cell"] / "trial" / "scene.ply").resolve()
        assert np.isfinite(scored["visible"]["observed"]["l1"])
    finally:
        moved.rename(out)


def test_wall_clock_charges_each_update_its_compute_time(tmp_path, cli):
    """Updates asked for at every controller tick (20 Hz): the simulated clock does all of them;
    the wall clock fits only as many as their measured compute times allow in the 3 s."""
    import yaml

    f = tmp_path / "short.yaml"
    f.write_text(yaml.safe_dump(yaml.safe_load(BOX.read_text()) | {"timeout_s": 3.0, "wait_s": 1.0}))
    got = {}
    for clock in ("sim", "wall"):
        res = cli(
            "simulate-trial",
            f,
            "--method",
            "rnbf",
            "--sdf-rate",
            "20",
            "--clock",
            clock,
            "--out",
            tmp_path / clock,
            *SMALL,
            "--json",
            expect=0,
        )
        got[clock] = json.loads(res.stdout[res.stdout.index("{") :])
    sim, wall = got["sim"], got["wall"]
    assert sim["clock"] == "sim" and wall["clock"] == "wall" and sim["outcome"] == wall["outcome"] == "timeout"
    assert sim["sdf_updates"] == sim["ticks"] == 61  # one per tick, t = 0 .. 3 s
    step = wall["sdf_step_ms_median"] / 1e3
    # back to back, each update waiting for the tick after the previous one landed
    assert wall["sdf_updates"] * step <= 1.25 * 3.0 + 0.3, wall
    assert wall["sdf_updates"] >= 0.6 * min(61, 3.0 / (step + 0.05)), wall


def test_interrupted_trial_leaves_nothing_that_looks_complete(tmp_path):
    out = tmp_path / "trial"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    long = ROOT / "scenarios" / "hospital-1-column.yaml"  # a trial of a minute or more: still running at 8 s
    # a background job of a non-interactive shell (a CI runner) inherits SIGINT ignored; Ctrl-C is the default
    p = subprocess.Popen(
        [sys.executable, "-m", "rnbf_cli.cli.main", "simulate-trial", str(long), "--method", "rnbf", "--out", str(out), *SMALL],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    time.sleep(8)
    assert p.poll() is None, p.communicate()[0].decode()
    p.send_signal(signal.SIGINT)
    text = p.communicate(timeout=60)[0].decode()
    assert p.returncode == 130, text
    assert not out.exists() and not list(tmp_path.glob(".trial*")), list(tmp_path.iterdir())


BAD = {
    "start in collision": ({"start": [2.0, 0.5, 0.0]}, "in collision"),
    "goal in an obstacle": ({"goal": [2.0, 0.5]}, "inside an obstacle"),
    "goal outside": ({"goal": [40.0, 0.0]}, "outside the scene"),
    "unknown key": ({"speed": 3}, "unknown key 'speed'"),
    "bad start": ({"start": [0, 0]}, "start: expected a list of 3 numbers"),
    "bad scene": ({"scene": "nowhere.ply"}, "neither a generated scene"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_scenarios_give_one_line_and_exit_2(case, tmp_path, cli):
    import yaml

    d = yaml.safe_load(BOX.read_text()) | BAD[case][0]
    f = tmp_path / "s.yaml"
    f.write_text(yaml.safe_dump(d))
    res = cli("simulate", f, "--out", tmp_path / "sim", "--method", "parametric", expect=2)
    assert BAD[case][1] in error_line(res) and str(f) in error_line(res)
    assert not (tmp_path / "sim").exists()


def test_malformed_file_and_unknown_method(tmp_path, cli):
    f = tmp_path / "broken.yaml"
    f.write_text("name: [unclosed\n")
    assert "not valid YAML" in error_line(cli("simulate", f, "--out", tmp_path / "a", expect=2))
    res = cli("simulate", BOX, "--out", tmp_path / "b", "--method", "parametric,magic", expect=2)
    assert "--method 'magic'" in error_line(res)
    res = cli("simulate", BOX, "--out", tmp_path / "c", "--barrier", "wall", expect=2)
    assert "--barrier 'wall'" in error_line(res)
    res = cli("simulate", BOX, "--out", tmp_path / "d", "--preset", "quick", expect=2)
    assert "--preset quick: unknown preset; known: paper, fast, bare" in error_line(res) and not (tmp_path / "d").exists()


def test_floor_free_space_samples_lie_above_the_floor_with_obstacle_bounds():
    """floor_free_rays: rays to floor pixels give free-space samples whose bound is the distance to
    the nearest non-floor surface point, never to the floor."""
    import torch

    from rnbf_cli.config import SamplingConfig
    from rnbf_cli.geometry.camera import Intrinsics
    from rnbf_cli.sdf.frames import PixelRays, make_train_frame
    from rnbf_cli.sdf.sampling import FLOOR_GUARD, floor_free_space
    from rnbf_cli.sim.scenario import load_scenario
    from rnbf_cli.sim.scenes import load_scene
    from rnbf_cli.sim.world import World

    sc = load_scenario(BOX)
    world = World(load_scene(sc.scene), sc)
    pose = world.camera_pose(np.array([0.0, 0.0, 0.0]))
    intr = Intrinsics(64, 40, 40.0, 40.0, 31.5, 19.5)
    r = world.renderer.render(pose, intr)
    floor = r.normals[..., 2] > 0.99  # the floor's top faces (the box's top is out of view)
    tf = make_train_frame(0, 0.0, r.depth, r.normals, pose, floor, 0.07, 8.0, "cpu", keep_floor=True)
    assert tf.floor_idx.numel() == int((floor & (r.depth > 0.07)).sum()) > 100
    cfg = SamplingConfig(floor_free_rays=64, n_strat=8)
    surface = torch.tensor([[1.7, 0.5, 0.7], [2.3, 0.1, 1.0]], dtype=torch.float32)
    pts, bounds, direction = floor_free_space([tf], PixelRays(intr, "cpu"), cfg, torch.Generator().manual_seed(0), surface)
    assert pts.shape == (64 * 8, 3)
    assert float(pts[:, 2].min()) > 0.0  # above the floor: at least FLOOR_GUARD short of its reading
    near = torch.cdist(pts, surface).min(dim=1).values
    torch.testing.assert_close(bounds, near, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(direction.norm(dim=1), bounds)
    assert FLOOR_GUARD > 0
    # and in the trainer: the extra samples join the batch, the keyframe losses stay per ray
    from rnbf_cli.config import build_config
    from rnbf_cli.readers.base import Frame
    from rnbf_cli.sdf.online import OnlineSDF

    cfg = build_config(
        None,
        [
            "sampling.floor_free_rays=32",
            "model.hidden_layers=2",
            "model.hidden_dim=32",
            "model.concat_layer=1",
            "sampling.rays_per_frame=32",
            "floor.up=z",
        ],
        {},
    )
    sdf = OnlineSDF(cfg, intr, up=np.array([0.0, 0.0, 1.0]))
    added = sdf.add_frame(Frame(0, 0.0, r.depth, pose, intr, r.rgb))
    assert added["used"] and sdf.latest[0].floor_idx.numel() > 100
    terms = [sdf.step() for _ in range(3)]
    assert all(torch.isfinite(t["total"]) for t in terms)


def test_range_tolerance_widens_the_floor_band_with_depth():
    from rnbf_cli.config import FloorConfig
    from rnbf_cli.geometry.camera import Intrinsics
    from rnbf_cli.perception.floor import FloorPlane, GeometricFloor

    intr = Intrinsics(3, 1, 10.0, 10.0, 1.0, 0.0)
    pose = np.eye(4)
    pose[:3, :3] = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]  # looking along +y, optical y down = world -z
    pose[2, 3] = 1.0
    depth = np.array([[1.0, 4.0, 4.0]], np.float32)
    normals = np.zeros((1, 3, 3), np.float32)  # unknown normals, as at noisy far pixels
    plane = FloorPlane(np.array([0.0, 0.0, 1.0]), -0.9)  # z = 0.9: 10 cm below the points (all at z = 1)
    for k, want in ((0.0, [False, False, False]), (0.011, [False, True, True])):
        seg = GeometricFloor(FloorConfig(range_tolerance=k), np.array([0.0, 0.0, 1.0]))
        seg.plane = plane
        assert seg.mask(None, depth, pose, intr, normals).ravel().tolist() == want


def test_the_trials_learn_with_the_papers_settings_and_the_users_overrides():
    """The closed-loop trials replicate Table I: the paper's settings (the bare defaults), not a
    preset tuned on recorded data, whose frame cloud timed out or collided in hospital-1-column;
    the method's loss and floor, then the user's --set, on top."""
    from rnbf_cli.config import Config
    from rnbf_cli.sim.scenario import load_scenario
    from rnbf_cli.sim.trial import TrialOptions, learned_config

    sc = load_scenario(BOX)
    bare = Config()
    rnbf = learned_config("rnbf", sc, TrialOptions(seed=3, sets=["optim.lr=0.0013"]))
    isdf = learned_config("isdf", sc, TrialOptions())
    assert rnbf.sampling.bound_frame_points == bare.sampling.bound_frame_points == 0
    assert rnbf.loss.trunc_distance == bare.loss.trunc_distance and rnbf.train.warmup_iters == bare.train.warmup_iters
    assert (rnbf.loss.near_surface, rnbf.floor.method, rnbf.train.seed, rnbf.optim.lr) == ("huber", "geometric", 3, 0.0013)
    assert (isdf.loss.near_surface, isdf.floor.method) == ("l1", "none")
    # --preset fast: the grid under the method's loss and floor and the user's --set
    fast = learned_config("rnbf", sc, TrialOptions(preset="fast", sets=["optim.lr=0.003"]))
    assert (fast.model.encoding, fast.sampling.bound_frame_points, fast.loss.near_surface) == ("grid", 400, "huber")
    assert fast.optim.lr == 0.003 and learned_config("isdf", sc, TrialOptions(preset="fast")).loss.near_surface == "l1"
    from rnbf_cli.sim.campaign import trial_args

    assert "--preset" not in trial_args(BOX, "rnbf", 0, Path("t"), TrialOptions())  # earlier folders stay complete
    assert trial_args(BOX, "rnbf", 0, Path("t"), TrialOptions(preset="fast"))[-2:] == ("--preset", "fast")


def test_a_learned_trial_takes_the_configs_warm_up_on_its_first_update(fixture_dataset):
    """`rnbf simulate --preset paper|fast` trains as `rnbf train` does: the preset's warm-up steps
    come with the first update, on the first frame, and later updates take one step each."""
    from rnbf_cli.config import Config
    from rnbf_cli.dataset.store import Dataset
    from rnbf_cli.sim.maps import LearnedField

    from conftest import TEST_CONFIG

    ds = Dataset(fixture_dataset)
    for warmup in (0, 3):
        cfg = Config.from_dict(TEST_CONFIG)
        cfg.train.warmup_iters = warmup
        lf = LearnedField(cfg, ds.intrinsics, [0.0, 0.0, 1.0], wall=False)
        lf.update(0.0, ds[0])
        assert (lf.updates, lf.sdf.steps) == (1, 1 + warmup)
        lf.update(0.1, ds[1])
        assert (lf.updates, lf.sdf.steps) == (2, 2 + warmup)
