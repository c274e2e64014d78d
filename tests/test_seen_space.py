"""The seen-space memory behind the `seen` barrier: what one rendered frame of a scene carves and
marks, checked against the scene itself, and a closed loop that never takes the robot's body
into space no frame has shown."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import ROOT

BOX = ROOT / "scenarios" / "box.yaml"


def _world(path):
    from rnbf_cli.sim.scenario import load_scenario
    from rnbf_cli.sim.scenes import load_scene
    from rnbf_cli.sim.world import World

    sc = load_scenario(path)
    world = World(load_scene(sc.scene, sc.up, sc.floor_height), sc)
    world.at(0.0)
    return sc, world


@pytest.mark.parametrize("noise", ["none", "d435"])
def test_one_frame_clears_only_columns_the_scene_leaves_free(noise):
    """The box scene's first frame, rendered (and with a D435's noise): every column the memory
    calls clear is free of obstacles in the truth; the floor ahead of the camera's blind range is
    cleared out to the box, the box's columns are not, nor what lies behind the robot."""
    from rnbf_cli.control.seen import SeenSpace
    from rnbf_cli.render.noise import load_noise

    sc, world = _world(BOX)
    model = load_noise(noise)
    pose = world.camera_pose(sc.start)
    r = world.renderer.render(pose, sc.camera.intrinsics)
    depth = model.apply(r.depth, np.random.default_rng(0)) if noise != "none" else r.depth
    mem = SeenSpace(world.frame, sc.robot.height, noise=model if noise != "none" else None)
    mem.integrate(depth, pose, sc.camera.intrinsics.K)
    clear = mem.columns_clear()
    c = (np.arange(mem.n) + 0.5) * mem.cell
    gx, gy = np.meshgrid(mem.corner[0] + c, mem.corner[1] + c, indexing="ij")
    centres = np.stack([gx[clear], gy[clear]], 1)
    assert len(centres) > 150
    # nothing inside a clear column: the truth is at least half a column from its centre (a box's
    # face may bound it, as the grid and the boxes are both axis-aligned)
    assert world.axis_distances(world.frame.to_world(centres)).min() >= mem.cell / 2 - 1e-3

    def is_clear(x, y):
        return clear[int((x - mem.corner[0]) / mem.cell), int((y - mem.corner[1]) / mem.cell)]

    if noise == "none":  # one noisy frame leaves gaps among them; the next frames fill them
        assert is_clear(1.5, -0.5) and is_clear(2.0, -0.7)  # the floor beyond the blind range
    assert not is_clear(0.6, 0.0) and not is_clear(-0.5, 0.0)  # the blind range, and behind
    assert not is_clear(1.75, 0.5)  # the box (x 1.7-2.3, y 0.1-0.9)
    d, _ = mem.distance(np.array([1.5, -0.5]))
    assert d <= world.axis_distance((1.5, -0.5, 0.0))  # a lower bound on the distance to the box


def test_the_carve_frees_each_unknown_voxel_in_front_of_its_pixels_free_depth():
    """The carve (a homography per layer, in the compiled loop) against the pinhole camera
    itself: a voxel turns free exactly when its centre lies in front of the camera, projects onto
    the image, and its depth along the optical axis is within its pixel's free depth; occupied and
    free voxels stay as they were. From the box scene's start and from a pose turned and pitched,
    so the layers' homographies are not axis-aligned."""
    from rnbf_cli.control.seen import FREE, OCCUPIED, UNKNOWN, SeenSpace

    sc, world = _world(BOX)
    K = sc.camera.intrinsics.K
    for turn, pitch in ((0.0, 0.0), (0.7, 0.25)):
        pose = world.camera_pose(np.array([sc.start[0], sc.start[1], sc.start[2] + turn]))
        c, s_ = np.cos(pitch), np.sin(pitch)
        pose[:3, :3] = pose[:3, :3] @ np.array([[1, 0, 0], [0, c, -s_], [0, s_, c]])  # about the camera's x
        depth = world.renderer.render(pose, sc.camera.intrinsics).depth.astype(np.float32)
        mem = SeenSpace(world.frame, sc.robot.height)
        mem._place(world.frame.to_plane(pose[:3, 3][None])[0])
        _, norm = mem._rays(depth.shape, K)
        limit = np.minimum(depth, np.float32(3.5) / norm)  # within the carve's reach (4 m) along every ray
        rng = np.random.default_rng(0)
        mem.state[:] = rng.choice([UNKNOWN, FREE, OCCUPIED], size=mem.state.shape, p=[0.8, 0.1, 0.1]).astype(np.uint8)
        before = mem.state.copy()
        mem._carve(limit, pose, K)
        # every voxel centre within 4 m of the camera, projected by the pinhole model
        ci = np.floor((world.frame.to_plane(pose[:3, 3][None])[0] - mem.corner) / mem.cell).astype(int)
        ii, jj = np.meshgrid(np.arange(ci[0] - 100, ci[0] + 100), np.arange(ci[1] - 100, ci[1] + 100), indexing="ij")
        xy = mem.corner + (np.stack([ii, jj], -1) + 0.5) * mem.cell
        f = world.frame
        centres = f.origin + xy[..., None, :1] * f.e1 + xy[..., None, 1:] * f.e2 + mem.heights[:, None] * f.up
        q = (centres - pose[:3, 3]) @ pose[:3, :3]  # camera frame
        z = q[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.rint(K[0, 0] * q[..., 0] / z + K[0, 2])
            v = np.rint(K[1, 1] * q[..., 1] / z + K[1, 2])
        h, w = depth.shape
        on = (z > 0) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
        seen = np.zeros(z.shape, np.float32)
        seen[on] = limit[v[on].astype(int), u[on].astype(int)]
        shown_free = on & (z <= seen)
        old, now = before[ii, jj], mem.state[ii, jj]
        want = np.where((old == UNKNOWN) & shown_free, FREE, old)
        assert shown_free.sum() > 20_000
        # the pinhole and the homography may round a centre on a pixel's edge apart: none here
        assert (now == want).all()
        outside = np.ones(mem.state.shape[:2], bool)
        outside[ii, jj] = False
        assert (mem.state[outside] == before[outside]).all()  # nothing beyond 4 m changed


def test_flying_pixels_are_left_out_and_a_grazing_floor_is_kept():
    """A depth step (a near box over a far wall) with a flying pixel between them: the memory takes
    neither the flying pixel nor the pixels along the step (a run of them fools the median, and
    a sensor shifts their depths onto their neighbours'); the pixels off the step, and a floor
    whose depth grows fast towards the horizon, keep theirs."""
    from rnbf_cli.control.seen import edges

    d = np.full((20, 20), 4.0, np.float32)
    d[:, :10] = 1.0
    d[5, 10] = 2.5  # between the box and the wall
    e = edges(d)
    assert e[5, 10] and e[:, 9:11].all()  # the flying pixel and both sides of the step
    assert not e[:, :9].any() and not e[:, 11:].any()
    run = d.copy()
    run[:, 10] = np.linspace(1.2, 3.8, 20)  # a run of flying pixels all along the step
    assert edges(run)[:, 10].all()
    floor = np.repeat((1.1 / np.tan(np.radians(np.linspace(44, 3, 40))))[:, None], 20, 1).astype(np.float32)
    assert not edges(floor)[1:-1].any()


LOW_STEP = "  - {at_s: 0.0, add_box: [[0.5, -0.3, 0.0], [0.7, 0.3, 0.1]]}\n"  # 10 cm high, 0.5 m ahead


def _low_step(tmp_path):
    """The box scenario with a 10 cm step 0.5 m ahead of the start, below the camera's view."""
    text = BOX.read_text().replace("name: box", "name: low-step")
    path = tmp_path / "low-step.yaml"
    path.write_text(text + "events:\n" + LOW_STEP)
    return path


def test_a_start_whose_blind_strip_holds_an_obstacle_is_refused(tmp_path, cli):
    """A step in the blind strip ahead of the start, which no start frame shows and nothing seen
    walls off from the robot: the seen barrier would take that ground as clear, so the trial
    refuses in one line (exit 2)."""
    from conftest import error_line

    r = cli(
        "simulate-trial", _low_step(tmp_path), "--method", "parametric", "--barrier", "seen",
        "--out", tmp_path / "t", expect=2,
    )  # fmt: skip
    assert "low-step.yaml" in error_line(r) and "holds an obstacle" in error_line(r)


def test_an_unseen_shelf_under_a_seen_rim_is_walled_off_from_the_robot():
    """hospital-3-door starts 0.7 m from a cart: its low shelf, in the blind strip, is never seen
    from the start, but the cart's seen rim and the unseen ground beyond wall it off, so the start
    is accepted and no column of the robot's clear region holds any of the cart."""
    from rnbf_cli.render.noise import load_noise
    from rnbf_cli.sim.trial import start_memory

    sc, world = _world(ROOT / "scenarios" / "hospital-3-door.yaml")
    mem = start_memory(sc, world, load_noise("none"), 0.1)  # the check in it did not refuse
    pose = world.camera_pose(sc.start)
    depth = world.renderer.render(pose, sc.camera.intrinsics).depth
    for _ in range(2):
        mem.integrate(depth, pose, sc.camera.intrinsics.K)
    centres = mem.column_centres()
    region = mem.region_of(sc.start[:2])
    assert region.sum() > 100
    assert world.axis_distances(world.frame.to_world(centres[region])).min() >= mem.cell / np.sqrt(2)
    clear = mem.columns_clear()
    shelf = (np.abs(centres[..., 0] - 6.6) < 0.18) & (np.abs(centres[..., 1] + 1.4) < 0.08)  # inside the cart
    assert clear[shelf].any() and not region[shelf].any()  # cleared by the pad, but out of reach


def test_a_refused_trial_counts_in_the_table_as_safe_and_not_reached(tmp_path, cli):
    """In a campaign the refused scenario is a row of its own (the others run): its trial never
    moved, so it is safe and not reached, and the report names why; the campaign exits 6."""
    import json

    step = _low_step(tmp_path)
    cli("simulate", BOX, step, "--out", tmp_path / "s", "--method", "parametric", "--barrier", "seen", expect=6)
    sim = json.loads((tmp_path / "s" / "sim.json").read_text())
    rows = {r["scenario"]: r for r in sim["table"]}
    assert rows["box"]["outcomes"]["reached"] == 1 and rows["box"]["reached_pct"] == 100
    step_row = rows["low-step"]
    assert step_row["outcomes"]["refused"] == 1 and step_row["safe_pct"] == 100 and step_row["reached_pct"] == 0
    report = (tmp_path / "s" / "report.md").read_text()
    assert "| low-step | parametric | 1 | 100 | 0 | – | 1 refused |" in report
    assert "low-step/parametric-s0" in report and "holds an obstacle" in report


def test_the_seen_barrier_never_takes_the_body_into_unseen_space(cli, tmp_path):
    """The box scene with the true field and the seen barrier: at every tick the robot's body lies
    in columns the memory had seen clear by then (its exact distance to any other is at least the
    radius: the filter's step guard certifies each tick's path), it arrives, and it never
    touches the box."""
    import json

    res = cli("simulate", BOX, "--out", tmp_path / "s", "--method", "parametric", "--barrier", "seen", "--json")
    (t,) = json.loads(res.stdout[res.stdout.index("{") :])["trials"]
    z = np.load(t["files"]["ticks"])
    assert t["outcome"] == "reached" and z["clearance"].min() > 0
    assert z["seen_clear"].min() >= 0.0, z["seen_clear"].min()
    assert np.all(z["h"] <= z["seen_clear"] - 0.1 + 1e-9)  # h is at most the memory's term


def test_the_memory_stops_below_the_slab_the_point_barrier_covers():
    """Every point of the robot's cylinder within the slab about the camera's height lies within
    radius + margin of the camera, which the point barrier keeps free: the memory covers the band
    below it (the robot's top, above the camera, is in the slab); a camera low on a tall robot
    leaves the top to the memory."""
    from rnbf_cli.control.seen import band_top

    r, m, cam, top = 0.3, 0.1, 1.1, 1.2
    low = band_top(top, cam, r, m)
    assert low == pytest.approx(cam - np.sqrt((r + m) ** 2 - r**2))
    z = np.linspace(low, top, 50)
    assert np.all(np.hypot(r, z - cam) <= r + m + 1e-9)  # the cylinder's rim at each slab height
    assert band_top(top, 0.6, r, m) == top


def test_the_memory_reads_the_exact_distance_to_every_column_not_clear():
    """Random blocked columns on a small grid, random points: the memory's reading is the exact
    distance from the point to the nearest square of a column not clear, the window's border
    included (brute force over every such square), and its gradient the unit vector away from
    that square; a point in a column not clear reads 0. Half the points lie on column corners,
    where the squares meet."""
    from rnbf_cli.control.plane import PlanarFrame
    from rnbf_cli.control.seen import FREE, SeenSpace

    rng = np.random.default_rng(0)
    mem = SeenSpace(PlanarFrame.from_up([0, 0, 1], [0, 0, 0]), height=0.5, half_size_m=1.6)
    mem._place(np.zeros(2))
    inside = 0
    for _ in range(6):
        mem.state[:] = FREE
        mem.state[rng.random((mem.n, mem.n)) < 0.004] = 0
        mem._update(np.zeros(2))
        clear = mem.columns_clear()
        clear[[0, -1], :] = clear[:, [0, -1]] = False  # the window's border: the whole grid here
        lo = mem.corner + np.argwhere(~clear) * mem.cell  # the squares not clear: lower corners
        pts = rng.uniform(-1.2, 1.2, (400, 2))
        pts[::2] = mem.corner + np.round((pts[::2] - mem.corner) / mem.cell) * mem.cell  # on corners
        for p in pts:
            away = p - np.clip(p, lo, lo + mem.cell)  # from the closest point of each square
            exact = np.min(np.linalg.norm(away, axis=1))
            d, g = mem.distance(p)
            assert d == pytest.approx(exact, abs=1e-12)
            i, j = np.floor((p - mem.corner) / mem.cell).astype(int)
            if not clear[i, j]:
                inside += 1
                assert d == 0.0 and not np.any(g)
            elif exact > 1e-9:  # away from one of the nearest squares (several tie on a corner)
                nearest = away[np.linalg.norm(away, axis=1) < exact + 1e-12]
                assert np.linalg.norm(g) == pytest.approx(1.0)
                assert np.max(nearest @ g) / exact == pytest.approx(1.0)
    assert inside > 0
