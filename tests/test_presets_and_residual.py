"""Presets, the first frame's warm-up, the tighter `pc` bound, and the surface residual on
held-out frames of a real recording (7-Scenes)."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest
import torch

from rnbf_cli.config import Config, build_config
from rnbf_cli.sdf.clock import SimulatedClock

from conftest import error_line, shared_data

# a small network on the paper's positional embedding: the mechanism tests below build it on the
# paper preset, with no margin on the cloud's distances (their exact-distance checks)
SMALL = ["train.device=cpu", "model.hidden_layers=2", "model.hidden_dim=32", "model.concat_layer=1", "sampling.bound_margin=0"]


def test_presets_lay_under_config_files_and_sets(tmp_path):
    fast = build_config(None, [], {}, "fast")
    assert fast.model.encoding == "grid" and fast.model.hidden_dim < Config().model.hidden_dim
    assert build_config(None, [], {}, "paper").to_dict() == build_config(None, [], {}).to_dict()  # the default
    assert build_config(None, [], {}, "paper").model == Config().model  # the paper's network
    assert build_config(None, [], {}, "bare").to_dict() == Config().to_dict()  # the paper's exact settings
    assert build_config(None, [], {}, "bare").to_dict() != build_config(None, [], {}).to_dict()
    # a config file's keys (even one at its default value) and --set win over the preset
    (tmp_path / "c.yaml").write_text("model:\n  hidden_dim: 256\n")
    cfg = build_config(tmp_path / "c.yaml", ["model.grid_levels=4"], {}, "fast")
    assert cfg.model.hidden_dim == 256 and cfg.model.grid_levels == 4 and cfg.model.encoding == "grid"


def test_an_unknown_preset_is_one_line_and_exit_2(cli, fixture_dataset, tmp_path):
    r = cli("train", fixture_dataset, "--out", tmp_path / "r", "--preset", "turbo", expect=2)
    line = error_line(r)
    assert "--preset turbo" in line and "paper" in line and "fast" in line
    assert not (tmp_path / "r").exists()


def test_warmup_updates_come_first_on_the_first_frame_and_resume_counts_them():
    stamps = np.array([0.0, 0.05, 0.1, 0.16])
    ticks = list(SimulatedClock(stamps, rate=10, warmup=3).ticks())
    assert [t.frame for t in ticks] == [0, None, None, None, 2, 3]
    assert [t.time for t in ticks[:4]] == [0.0] * 4 and ticks[4].time == pytest.approx(0.1)
    assert SimulatedClock(stamps, rate=10, warmup=3).n_updates == len(ticks)
    resumed = list(SimulatedClock(stamps, rate=10, warmup=3).ticks(start=2, last_frame=0))
    assert [(t.update, t.frame) for t in resumed] == [(t.update, t.frame) for t in ticks[2:]]


def test_bound_points_only_tighten_the_pc_bound(fixture_dataset):
    """Extra surface points can only move each sample's nearest surface point closer."""
    from rnbf_cli.dataset.store import Dataset
    from rnbf_cli.sdf.bounds import compute_bounds
    from rnbf_cli.sdf.online import OnlineSDF
    from rnbf_cli.sdf.sampling import sample_rays

    ds = Dataset(fixture_dataset)
    cfg = build_config(None, ["train.device=cpu", "sampling.bound_points=300"], {}, "paper")
    online = OnlineSDF(cfg, ds.intrinsics)
    for i in (0, 15, 30):
        online.add_frame(ds[i])
    batch = sample_rays(online.latest, online.rays, cfg.sampling, online.gen)
    assert batch.extra_surface.shape == (300 * len(online.latest), 3)
    tight, _, _ = compute_bounds(batch, "pc")
    batch.extra_surface = None
    loose, _, _ = compute_bounds(batch, "pc")
    assert bool((tight.abs() <= loose.abs() + 1e-6).all())
    assert float((loose.abs() - tight.abs()).max()) > 0.01  # and somewhere by more than a centimetre


def test_keyframe_surface_points_tighten_the_pc_bound_by_their_margin_and_come_back_on_resume(fixture_dataset):
    """Every keyframe's fixed depth points join the `pc` bound: each bound becomes the distance to
    the nearest of the batch's and the keyframes' surface points (never looser), and a resumed
    trainer redraws the same points from its keyframes."""
    from rnbf_cli.dataset.store import Dataset
    from rnbf_cli.sdf.bounds import compute_bounds
    from rnbf_cli.sdf.online import OnlineSDF
    from rnbf_cli.sdf.sampling import sample_rays

    ds = Dataset(fixture_dataset)
    sets = [*SMALL, "sampling.bound_keyframe_points=200", "keyframes.force_every_s=0.01"]  # every frame a keyframe
    online = OnlineSDF(build_config(None, sets, {}, "paper"), ds.intrinsics)
    for i in (0, 8, 16, 24, 32):
        online.add_frame(ds[i])
    online.cloud.sync(online.keyframes.frames)
    assert sorted(online.cloud.points) == [0, 8, 16, 24, 32]
    batch = sample_rays(online.latest, online.rays, online.cfg.sampling, online.gen)
    loose, _, _ = compute_bounds(batch, "pc")
    tight, direction, _ = compute_bounds(batch, "pc", online.cloud)
    assert bool((tight.abs() <= loose.abs() + 1e-6).all()) and float((loose.abs() - tight.abs()).max()) > 0.05
    every = torch.cat([batch.points[:, 0]] + list(online.cloud.points.values()))
    pts = batch.points.reshape(-1, 3)
    brute = torch.cdist(pts, every, compute_mode="donot_use_mm_for_euclid_dist").min(dim=1).values.reshape(tight.shape)
    assert torch.allclose(tight.abs(), brute, atol=1e-4)
    assert torch.allclose(direction[:, 1:].norm(dim=-1), tight[:, 1:].abs(), atol=1e-6)  # 0: the normal
    # with a margin, a keyframe point counts at its distance plus the margin, the batch's at theirs
    online.cloud.margin = 0.03
    padded, _, _ = compute_bounds(batch, "pc", online.cloud)
    exact = "donot_use_mm_for_euclid_dist"
    own = torch.cdist(pts, batch.points[:, 0], compute_mode=exact).min(dim=1).values
    kept = torch.cat(list(online.cloud.points.values()))
    theirs = torch.cdist(pts, kept, compute_mode=exact).min(dim=1).values + 0.03
    assert torch.allclose(padded.abs(), torch.minimum(own, theirs).reshape(tight.shape), atol=1e-4)
    assert bool((padded.abs() >= tight.abs() - 1e-6).all()) and bool((padded.abs() <= loose.abs() + 1e-6).all())
    again = OnlineSDF(build_config(None, sets, {}, "paper"), ds.intrinsics)
    again.restore(online.state(), lambda i: ds[i])
    again.cloud.sync(again.keyframes.frames)
    assert all(torch.equal(again.cloud.points[i], online.cloud.points[i]) for i in online.cloud.points)


def test_the_isdf_window_always_holds_the_newest_keyframe(fixture_dataset):
    from rnbf_cli.dataset.store import Dataset
    from rnbf_cli.sdf.keyframes import window
    from rnbf_cli.sdf.online import OnlineSDF

    ds = Dataset(fixture_dataset)
    sets = [
        *SMALL,
        "keyframes.force_every_s=0.01",
        "sampling.window_latest=1",
        "sampling.window_recent_keyframe=true",
        "sampling.window_keyframes=1",
    ]
    online = OnlineSDF(build_config(None, sets, {}, "paper"), ds.intrinsics)
    for i in range(0, 40, 4):
        online.add_frame(ds[i])  # every one a keyframe: the newest keyframe besides the latest is frame 32
    for _ in range(10):
        frames, _ = window(online.latest, online.keyframes, online.cfg.sampling, online.cpu_gen)
        assert [f.index for f in frames[:2]] == [36, 32] and len(frames) == 3 and frames[2].index < 32


def test_the_keyframe_test_renders_with_the_model_frozen_after_the_last_keyframe(fixture_dataset):
    """iSDF's keyframe test: the model is copied when the frame after a keyframe arrives (after
    the keyframe's updates) and that copy, not the training model, judges the frames until the
    next keyframe; a resumed trainer gets the same copy back."""
    from rnbf_cli.dataset.store import Dataset
    from rnbf_cli.sdf.online import OnlineSDF

    ds = Dataset(fixture_dataset)
    sets = [
        *SMALL,
        "keyframes.test_rays=50",
        "keyframes.min_good_fraction=0",
        "keyframes.force_every_s=1000",  # keyframe 0 only
        "keyframes.test_model=frozen",
    ]
    online = OnlineSDF(build_config(None, sets, {}, "paper"), ds.intrinsics)
    assert online.add_frame(ds[0])["keyframe"]
    for _ in range(3):
        online.step()
    trained = {k: v.clone() for k, v in online.model.state_dict().items()}
    assert not online.add_frame(ds[1])["keyframe"]
    for k, v in online.frozen.state_dict().items():  # frozen on this arrival, after frame 0's updates
        assert torch.equal(v, trained[k]), k
    for _ in range(3):
        online.step()
    online.add_frame(ds[2])
    assert all(torch.equal(v, trained[k]) for k, v in online.frozen.state_dict().items())  # kept
    assert not all(torch.equal(v, trained[k]) for k, v in online.model.state_dict().items())  # trained on
    again = OnlineSDF(build_config(None, sets, {}, "paper"), ds.intrinsics)
    again.restore(online.state(), lambda i: ds[i])
    assert all(torch.equal(v, trained[k]) for k, v in again.frozen.state_dict().items())
    current = OnlineSDF(build_config(None, sets[:-1], {}, "paper"), ds.intrinsics)  # the default: the training model
    assert current._test_model() is current.model


def test_with_freeze_after_the_training_model_tests_until_the_keyframe_has_its_updates(fixture_dataset):
    from rnbf_cli.dataset.store import Dataset
    from rnbf_cli.sdf.online import OnlineSDF

    ds = Dataset(fixture_dataset)
    sets = [
        *SMALL,
        "keyframes.test_rays=50",
        "keyframes.min_good_fraction=0",
        "keyframes.force_every_s=1000",
        "keyframes.test_model=frozen",
        "keyframes.freeze_after=5",
    ]
    online = OnlineSDF(build_config(None, sets, {}, "paper"), ds.intrinsics)
    online.add_frame(ds[0])
    for _ in range(3):
        online.step()
    assert online._test_model() is online.model  # 3 of 5 updates: not yet
    online.add_frame(ds[1])
    for _ in range(2):
        online.step()
    trained = {k: v.clone() for k, v in online.model.state_dict().items()}
    online.add_frame(ds[2])  # 5 updates: the copy is taken now
    online.step()
    assert online.frozen is not online.model
    assert all(torch.equal(v, trained[k]) for k, v in online.frozen.state_dict().items())


def test_surface_residual_on_held_out_7scenes_frames(cli, tmp_path):
    """Train on the even frames of a slice of the real 7-Scenes recording, score the odd ones:
    the TSDF (a good surface) sits within a few centimetres of the held-out depth, a network
    trained for a handful of updates is farther, and each held-out frame is one the run never
    trained on. The network is the paper preset's: the fast preset's grid starts near zero
    everywhere, and a field of zeros scores well here (this score sees only the surface)."""
    src = shared_data("7scenes-redkitchen")
    full, even = tmp_path / "all", tmp_path / "even"
    cli("ingest", src, full, "--max-frames", "20")
    cli("ingest", src, even, "--max-frames", "20", "--every", "2")
    cli("train", even, "--out", tmp_path / "tsdf", "--method", "tsdf", "--floor", "none")
    cli(
        "train",
        even,
        "--out",
        tmp_path / "nn",
        "--floor",
        "none",
        "--max-updates",
        "3",
        "--preset",
        "paper",
        "--set",
        "model.hidden_layers=2",
        "--set",
        "model.hidden_dim=16",
        "--set",
        "model.concat_layer=1",
    )
    rep = json.loads(
        cli("eval", tmp_path / "tsdf", tmp_path / "nn", "--holdout", full, "--out", tmp_path / "rep", "--json").stdout
    )
    tsdf, nn = rep["runs"]
    assert tsdf["frames"] == nn["frames"] == 10  # the odd ones
    for r in (tsdf, nn):  # the residual by thirds of the held-out frames, in time: the whole's mean lies among them
        assert len(r["by_third"]) == 3 and min(r["by_third"]) <= r["mean_abs"] <= max(r["by_third"])
    assert tsdf["mean_abs"] < 0.03 and nn["mean_abs"] > tsdf["mean_abs"]
    assert (tmp_path / "rep" / "residual.png").stat().st_size > 0 and (tmp_path / "rep" / "residual.md").exists()
    r = cli("eval", tmp_path / "tsdf", "--holdout", even, "--out", tmp_path / "rep2", expect=3)
    assert "nothing is held out" in error_line(r)


def test_the_fast_preset_trains_and_answers_small_batches(fixture_dataset, tmp_path):
    """A grid run end to end: trains, saves, loads as a field; its answers to a controller's few
    points and to a large batch are plain autograd's (the reference path) at the same points."""
    import torch

    from rnbf_cli.fields.run import Run
    from rnbf_cli.sdf.run import train_run

    cfg = build_config(
        None, ["model.grid_log2_table=12", "floor.method=none", "train.max_updates=20", "sampling.bound_points=50"], {}, "fast"
    )
    train_run(fixture_dataset, tmp_path / "g", cfg)
    field = Run(tmp_path / "g").field()
    pts = np.random.default_rng(0).normal(size=(200, 3)).astype(np.float32)
    for batch in (pts[:5], pts):
        s, g = field.query(batch)
        s_ref, g_ref = field.model.sdf_and_grad_reference(torch.from_numpy(batch), create_graph=False)
        np.testing.assert_allclose(s, s_ref.detach().numpy(), rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(g, g_ref.numpy(), rtol=1e-4, atol=1e-6)
    assert float(field.model.embed.table.detach().abs().max()) > 1e-3


def test_every_frames_points_bound_the_field_one_averaged_point_per_voxel(fixture_dataset):
    """`sampling.bound_frame_points`: a draw of every frame's depth points, averaged per voxel,
    tightens each `pc` bound to the nearest of the batch's and the cloud's points (brute force);
    the cloud's size follows the surface, not the number of frames; a resumed trainer has the same."""
    from rnbf_cli.dataset.store import Dataset
    from rnbf_cli.sdf.bounds import compute_bounds
    from rnbf_cli.sdf.online import OnlineSDF
    from rnbf_cli.sdf.sampling import sample_rays

    ds = Dataset(fixture_dataset)
    sets = [*SMALL, "sampling.bound_frame_points=300", "sampling.bound_frame_voxel=0.05"]
    online = OnlineSDF(build_config(None, sets, {}, "paper"), ds.intrinsics)
    for i in range(0, 32, 4):
        online.add_frame(ds[i])
    cloud = online.frame_cloud
    points = (cloud.sums / cloud.counts[:, None]).float()
    assert cloud.points == len(points) and int(cloud.counts.sum()) == 8 * 300
    assert 96 * cloud.points < cloud.nbytes <= 140 * cloud.points  # sums, views, key, count; mean, index
    cells = torch.floor(points / 0.05)  # each average lies in its own voxel, one per voxel
    assert len(torch.unique(cells, dim=0)) == cloud.points
    again_pts = cloud.points
    online.frame_cloud.add(online.latest[-1])  # the same frame again: the same voxels, more readings
    assert cloud.points == again_pts and int(cloud.counts.sum()) == 9 * 300
    batch = sample_rays(online.latest, online.rays, online.cfg.sampling, online.gen)
    loose, _, _ = compute_bounds(batch, "pc")
    tight, _, _ = compute_bounds(batch, "pc", cloud)
    exact = "donot_use_mm_for_euclid_dist"
    pts = batch.points.reshape(-1, 3)
    every = torch.cat([batch.points[:, 0], (cloud.sums / cloud.counts[:, None]).float()])
    brute = torch.cdist(pts, every, compute_mode=exact).min(dim=1).values.reshape(tight.shape)
    assert torch.allclose(tight.abs(), brute, atol=1e-4) and float((loose.abs() - tight.abs()).max()) > 0.05
    state = copy.deepcopy(online.state())
    again = OnlineSDF(build_config(None, sets, {}, "paper"), ds.intrinsics)
    again.restore(state, lambda i: ds[i])
    assert torch.equal(again.frame_cloud.keys, cloud.keys) and torch.equal(again.frame_cloud.sums, cloud.sums)
    assert torch.equal(again.frame_cloud.views, cloud.views)


def test_a_voxels_own_margin_grows_with_its_range_squared_and_shrinks_with_its_readings(fixture_dataset):
    """`sampling.bound_range_margin`: each cloud distance gets the nearest voxel's margin, c r^2 /
    sqrt(n) (r its readings' mean range from the camera, n its readings), beside the constant
    margin; a voxel read again gets less, a restored trainer has the same."""
    from rnbf_cli.dataset.store import Dataset
    from rnbf_cli.sdf.online import OnlineSDF

    ds = Dataset(fixture_dataset)
    c, flat = 0.004, 0.01
    sets = [
        *SMALL,
        "sampling.bound_frame_points=300",
        "sampling.bound_frame_voxel=0.05",
        f"sampling.bound_range_margin={c}",
        f"sampling.bound_margin={flat}",
    ]
    online = OnlineSDF(build_config(None, sets, {}, "paper"), ds.intrinsics)
    for i in range(0, 32, 4):
        online.add_frame(ds[i])
    cloud = online.frame_cloud
    means = (cloud.sums / cloud.counts[:, None]).float()
    pts = means[::7] + torch.tensor([0.03, -0.02, 0.04])  # near the surface, off it
    dist, near, rows = cloud.nearest(pts, rows=True)
    bound, near_b = cloud.bound(pts)
    assert torch.equal(near_b, near) and torch.equal(means[rows], near)
    # the range of each reading from its own camera: the views' range column, averaged
    r = cloud.views[rows, 3] / cloud.counts[rows]
    own = c * r * r / cloud.counts[rows].double().sqrt()
    assert torch.allclose(bound - dist, (flat + own).float(), atol=1e-6)
    assert float(own.min()) > 0 and float(own.max() - own.min()) > 1e-4  # not one constant
    # without the option, the bound is the constant margin's alone
    plain = OnlineSDF(build_config(None, [*sets[:-2], f"sampling.bound_margin={flat}"], {}, "paper"), ds.intrinsics)
    for i in range(0, 32, 4):
        plain.add_frame(ds[i])
    assert torch.allclose(plain.frame_cloud.bound(pts)[0], dist + flat, atol=1e-6)
    # the last frame again: a voxel only it read has its readings doubled at the same range, so
    # its margin shrinks by sqrt(2)
    before = cloud.counts[rows].clone()
    online.frame_cloud.add(online.latest[-1])
    dist2, _, rows2 = cloud.nearest(pts, rows=True)
    doubled = (cloud.counts[rows] == 2 * before) & (rows2 == rows)  # and still the nearest voxel
    assert int(doubled.sum()) > 5
    after = cloud.bound(pts)[0] - dist2 - flat
    assert torch.allclose(after[doubled], (own[doubled] / 2**0.5).float(), atol=1e-6)
    state = copy.deepcopy(online.state())
    again = OnlineSDF(build_config(None, sets, {}, "paper"), ds.intrinsics)
    again.restore(state, lambda i: ds[i])
    assert torch.equal(again.frame_cloud.bound(pts)[0], cloud.bound(pts)[0])


def test_the_frame_cloud_replays_its_voxels_as_rays_from_where_they_were_seen(fixture_dataset):
    """`sampling.cloud_rays`: each replayed ray ends at a voxel's mean point and starts where the
    camera saw it from (exactly the camera for a voxel read once); its normal faces the camera;
    a step trains on the window's rays and these, whose samples short of the surface are free space."""
    from rnbf_cli.dataset.store import Dataset
    from rnbf_cli.sdf.bounds import compute_bounds
    from rnbf_cli.sdf.online import OnlineSDF
    from rnbf_cli.sdf.sampling import sample_rays

    ds = Dataset(fixture_dataset)
    sets = [*SMALL, "sampling.bound_frame_points=300", "sampling.bound_frame_voxel=0.05", "sampling.cloud_rays=64"]
    online = OnlineSDF(build_config(None, sets, {}, "paper"), ds.intrinsics)
    for i in range(0, 32, 4):
        online.add_frame(ds[i])
    cloud = online.frame_cloud
    origins, dirs, rng, nrm = cloud.replay_rays(2000, torch.Generator().manual_seed(0), "cpu")
    assert torch.allclose(dirs.norm(dim=1), torch.ones(2000), atol=1e-5)
    ends = origins + dirs * rng[:, None]
    means = (cloud.sums / cloud.counts[:, None]).float()
    d, voxel = torch.cdist(ends, means, compute_mode="donot_use_mm_for_euclid_dist").min(dim=1)
    assert float(d.max()) < 1e-4
    cams = torch.stack([torch.as_tensor(ds[i].pose[:3, 3], dtype=torch.float32) for i in range(0, 32, 4)])
    once = cloud.counts[voxel] == 1
    assert once.sum() > 100
    # exact distances: the matmul form loses ~1e-3 m to cancellation at a few metres from the origin
    exact = "donot_use_mm_for_euclid_dist"
    assert float(torch.cdist(origins[once], cams, compute_mode=exact).min(dim=1).values.max()) < 1e-4
    has = nrm.norm(dim=1) > 0
    assert has.float().mean() > 0.8 and bool(((nrm[has] * dirs[has]).sum(1) < 0).all())
    frames = online.latest
    replay = cloud.replay_rays(64, online.gen, "cpu")
    batch = sample_rays(frames, online.rays, online.cfg.sampling, online.gen, replay)
    n_win = len(frames) * online.cfg.sampling.rays_per_frame
    assert batch.depth.numel() == n_win + 64 and bool((batch.frame_ids[n_win:] == len(frames)).all())
    bounds, _, _ = compute_bounds(batch, "pc", cloud)
    short = batch.z[n_win:] < batch.depth[n_win:, None] - 0.01
    assert bool((bounds[n_win:][short] > 0).all())
    before = [p.detach().clone() for p in online.model.parameters()]
    online.step()
    assert any(not torch.equal(a, b) for a, b in zip(before, online.model.parameters()))


def test_skipped_frames_join_the_frame_cloud_at_a_low_update_rate(cli, fixture_dataset, tmp_path):
    """`sampling.bound_skipped_frames`: frames that come between two updates (the simulated clock
    skips them) still add their draw to the frame cloud, so the cloud holds every frame's points
    at any rate; the training schedule (frames used, updates) is the same as without."""
    sets = [*SMALL, "sampling.bound_frame_points=100", "sampling.bound_frame_voxel=0.05", "train.warmup_iters=0"]
    runs = {}
    for name, extra in (("without", ["sampling.bound_skipped_frames=false"]), ("with", ["sampling.bound_skipped_frames=true"])):
        args = [a for kv in sets + extra for a in ("--set", kv)]
        cli("train", fixture_dataset, "--out", tmp_path / name, "--floor", "none", "--rate", "2", "--seed", "0", *args)
        meta = json.loads((tmp_path / name / "run.json").read_text())
        cloud = torch.load(tmp_path / name / "checkpoints" / "latest.pt", weights_only=False)["frame_cloud"]
        runs[name] = (meta, int(cloud["counts"].sum()))
    (m0, n0), (m1, n1) = runs["without"], runs["with"]
    assert m0["frames_skipped"] == m1["frames_skipped"] > 10 and m0["skipped_frames_in_cloud"] == 0
    assert (m1["updates"], m1["frames_used"]) == (m0["updates"], m0["frames_used"])
    assert m1["skipped_frames_in_cloud"] == m1["frames_skipped"]  # every fixture frame has depth
    assert n0 == 100 * m0["frames_used"] and n1 == 100 * (m1["frames_used"] + m1["frames_skipped"])
    assert m1["bound_cloud_points"] > m0["bound_cloud_points"]


def test_an_observed_frame_adds_to_the_cloud_what_a_used_frame_adds(fixture_dataset):
    """OnlineSDF.observe_frame without a floor test forms normals at the drawn pixels only
    (geometry.normals_at); the cloud gets the same voxels, points and views as from the frame's
    full normal map. Before the first frame (no origin yet) nothing is observed."""
    from rnbf_cli.dataset.store import Dataset
    from rnbf_cli.sdf.online import OnlineSDF

    ds = Dataset(fixture_dataset)
    sets = [*SMALL, "sampling.bound_frame_points=300", "sampling.bound_frame_voxel=0.05", "floor.method=none"]
    a, b = (OnlineSDF(build_config(None, sets, {}, "paper"), ds.intrinsics) for _ in range(2))
    assert not a.observe_frame(ds[3]) and a.frame_cloud.points == 0
    for online in (a, b):
        online.add_frame(ds[0])
    assert a.observe_frame(ds[5])
    b.frame_cloud.add(b._train_frame(ds[5], None)[0])
    assert int(a.frame_cloud.counts.sum()) == 2 * 300
    assert torch.equal(a.frame_cloud.keys, b.frame_cloud.keys) and torch.equal(a.frame_cloud.sums, b.frame_cloud.sums)
    assert torch.allclose(a.frame_cloud.views, b.frame_cloud.views, atol=1e-6)
    assert float(a.frame_cloud.views[:, 4:].norm(dim=1).max()) > 0.99  # the normals are there
