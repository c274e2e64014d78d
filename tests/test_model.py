"""The fast path computes the reference's function, gradient, loss and parameter
gradients; the embedding has the paper's size."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from rnbf_cli.config import Config, ModelConfig
from rnbf_cli.sdf.embedding import icosahedron_directions
from rnbf_cli.sdf.model import SDFModel


def test_icosahedron_has_21_unit_directions_without_antipodes():
    d = icosahedron_directions()
    assert d.shape == (21, 3)
    assert torch.allclose(d.norm(dim=1), torch.ones(21, dtype=d.dtype))
    cos = d @ d.T
    assert (cos.abs() - torch.eye(21, dtype=d.dtype)).max() < 1 - 1e-6


def _param_grads(model, x, fast, target):
    model.zero_grad()
    s, g = model.sdf_and_grad(x, fast=fast)
    loss = (
        ((s - target) ** 2).mean()
        + ((g.norm(dim=1) - 1).abs()).mean()
        + (1 - torch.nn.functional.cosine_similarity(g, torch.ones_like(g))).mean()
    )
    loss.backward()
    return loss.detach(), [p.grad.clone() for p in model.parameters()]


def _rel(a, b):
    a, b = a.detach(), b.detach()
    return float((a - b).norm() / max(float(b.norm()), 1e-12))


@pytest.mark.parametrize("cfg", [ModelConfig(), ModelConfig(hidden_layers=3, hidden_dim=64, concat_layer=1)])
def test_fast_equals_reference_on_random_points(cfg):
    torch.manual_seed(0)
    model = SDFModel(cfg)
    x = torch.randn(2000, 3) * 2
    s_ref, g_ref = model.sdf_and_grad_reference(x)
    s_fast, g_fast = model.sdf_and_grad_fast(x)
    assert _rel(s_fast, s_ref) < 1e-5 and _rel(g_fast, g_ref) < 1e-4
    target = torch.rand(2000)
    l_ref, gr_ref = _param_grads(model, x, False, target)
    l_fast, gr_fast = _param_grads(model, x, True, target)
    assert abs(float(l_fast - l_ref)) / float(l_ref) < 1e-4
    for a, b in zip(gr_fast, gr_ref):
        assert _rel(a, b) < 1e-4


def _fixture_batch(fixture_dataset):
    """(trainer, config, batch, pc bounds): the default config's trainer three updates into the
    fixture (past the init, so activations are not trivially linear) and a batch it samples."""
    from rnbf_cli.dataset.store import Dataset
    from rnbf_cli.sdf.bounds import compute_bounds
    from rnbf_cli.sdf.online import OnlineSDF
    from rnbf_cli.sdf.sampling import sample_rays

    ds = Dataset(fixture_dataset)
    cfg = Config()
    cfg.train.device = "cpu"
    online = OnlineSDF(cfg, ds.intrinsics)
    for i in (0, 10, 20):
        online.add_frame(ds[i])
    for _ in range(3):
        online.step()
    batch = sample_rays(online.latest, online.rays, cfg.sampling, online.gen)
    return online, cfg, batch, compute_bounds(batch, "pc")


@pytest.mark.parametrize("chunk,workers", [(None, 1), (1000, 1), (1000, 2), (None, 3)])
def test_fast_equals_reference_on_a_real_fixture_batch(fixture_dataset, monkeypatch, chunk, workers):
    """The full RNBF loss on a real batch from the fixture, at the paper's size: same loss, same
    per-sample losses and terms, same parameter gradients; also when the batch is cut in chunks
    that do not divide it, and with the chunks shared by worker threads (whatever this
    machine's thread count)."""
    from rnbf_cli.sdf import fused
    from rnbf_cli.sdf.online import batch_loss

    monkeypatch.setattr(fused, "_chunk_workers", lambda net, x: workers)
    if chunk:
        monkeypatch.setattr(fused, "CPU_CHUNK" if workers == 1 else "WORKER_CHUNK", chunk)
    online, cfg, batch, (b, gt, gv) = _fixture_batch(fixture_dataset)
    out = {}
    for fast in (False, True):
        cfg.train.fast = fast
        online.model.zero_grad()
        loss, per, terms = batch_loss(
            online.model, batch.points.reshape(-1, 3), b.reshape(-1), gt.reshape(-1, 3), gv.reshape(-1), cfg
        )
        loss.backward()
        out[fast] = (loss.item(), per.detach(), terms, [p.grad.clone() for p in online.model.parameters()])
    assert out[True][0] == pytest.approx(out[False][0], rel=1e-4)
    assert _rel(out[True][1], out[False][1]) < 1e-4
    for k, v in out[False][2].items():
        assert float(out[True][2][k]) == pytest.approx(float(v.detach()), rel=1e-4, abs=1e-7), k
    for a, c in zip(out[True][3], out[False][3]):
        assert _rel(a, c) < 1e-4


def test_worker_threads_give_the_same_update_every_time(fixture_dataset, monkeypatch):
    """The chunks on two worker threads: bit for bit the same loss and gradients on every call
    (each worker sums a fixed set of chunks, and the workers' sums are added in order), and
    torch's thread count as it was. With one torch thread, the chunks stay on the caller's."""
    from rnbf_cli.sdf import fused
    from rnbf_cli.sdf.online import batch_loss

    online, cfg, batch, (b, gt, gv) = _fixture_batch(fixture_dataset)
    threads = torch.get_num_threads()
    net = fused.FusedNet(online.model)
    x = batch.points.reshape(-1, 3)
    assert fused._chunk_workers(net, x) == threads
    monkeypatch.setattr(fused, "_chunk_workers", lambda net, x: 2)
    runs = []
    for _ in range(2):
        online.model.zero_grad()
        loss, per, terms = batch_loss(online.model, x, b.reshape(-1), gt.reshape(-1, 3), gv.reshape(-1), cfg)
        loss.backward()
        runs.append(
            (
                loss.item(),
                per.clone(),
                {k: float(v) for k, v in terms.items()},
                [p.grad.clone() for p in online.model.parameters()],
            )
        )
        assert torch.get_num_threads() == threads
    assert runs[0][0] == runs[1][0] and torch.equal(runs[0][1], runs[1][1]) and runs[0][2] == runs[1][2]
    assert all(torch.equal(a, c) for a, c in zip(runs[0][3], runs[1][3]))


def test_bfloat16_operands_stay_near_float32_on_a_real_fixture_batch(fixture_dataset, monkeypatch):
    """The fused passes on bfloat16 operands (what `matmul_precision: medium` runs on an
    AVX512-BF16 CPU without AMX), forced on here so that every CPU runs them: the same loss and
    parameter gradients as float32 to bfloat16's precision, and visibly not float32's own."""
    from rnbf_cli.sdf import fused
    from rnbf_cli.sdf.online import batch_loss

    online, cfg, batch, (b, gt, gv) = _fixture_batch(fixture_dataset)
    x = batch.points.reshape(-1, 3)
    out = {}
    for bf16 in (False, True):
        monkeypatch.setattr(fused, "bf16_operands", lambda device, width, on=bf16: on)
        online.model.zero_grad()
        loss, per, _ = batch_loss(online.model, x, b.reshape(-1), gt.reshape(-1, 3), gv.reshape(-1), cfg)
        loss.backward()
        with torch.no_grad():
            s, g, _ = fused.FusedNet(online.model).forward(x, keep=False)
        out[bf16] = (loss.item(), per.detach(), [p.grad.clone() for p in online.model.parameters()], s, g)
    assert out[True][0] == pytest.approx(out[False][0], rel=1e-2)
    assert _rel(out[True][1], out[False][1]) < 2e-2
    rels = [_rel(a, c) for a, c in zip(out[True][2], out[False][2])]
    assert max(rels) < 5e-2 and min(rels) > 1e-4  # bfloat16's error, not float32's
    assert float((out[True][3] - out[False][3]).abs().max()) < 5e-3  # metres
    assert _rel(out[True][4], out[False][4]) < 3e-2  # the input gradient (|grad| ~0.1 this early)


def test_bfloat16_operands_only_where_medium_asks_and_onednn_would_not(monkeypatch):
    from rnbf_cli.sdf import fused

    cpu = torch.device("cpu")
    flags = {"_is_avx512_bf16_supported": True, "_is_amx_tile_supported": False}
    monkeypatch.setattr(fused, "_cpu_has", lambda check: flags[check])
    old = torch.get_float32_matmul_precision()
    try:
        torch.set_float32_matmul_precision("medium")
        assert fused.bf16_operands(cpu, 256)
        assert not fused.bf16_operands(cpu, 64)  # the grid's narrow layers
        assert not fused.bf16_operands(torch.device("cuda"), 256)  # tensor cores take medium as it is
        flags["_is_amx_tile_supported"] = True  # oneDNN runs medium in bfloat16 itself
        assert not fused.bf16_operands(cpu, 256)
        flags.update(_is_amx_tile_supported=False, _is_avx512_bf16_supported=False)  # no fast bfloat16
        assert not fused.bf16_operands(cpu, 256)
        flags["_is_avx512_bf16_supported"] = True
        torch.set_float32_matmul_precision("highest")
        assert not fused.bf16_operands(cpu, 256)
    finally:
        torch.set_float32_matmul_precision(old)


def test_query_matches_autograd_and_keeps_no_graph():
    from rnbf_cli.sdf.online import query_model

    torch.manual_seed(1)
    model = SDFModel(ModelConfig(hidden_dim=64))
    pts = np.random.default_rng(0).normal(size=(100, 3)).astype(np.float32)
    s, g = query_model(model, pts)
    s_ref, g_ref = model.sdf_and_grad_reference(torch.from_numpy(pts), create_graph=False)
    np.testing.assert_allclose(s, s_ref.detach().numpy(), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(g, g_ref.numpy(), rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("encoding", ["pe", "grid"])
def test_a_loaded_field_answers_small_batches_like_large_ones(encoding):
    """NeuralField sends a controller's few points through the numpy path: the same answers as
    torch's fused pass and as autograd. The grid's table is drawn at full scale (its init is
    1e-4, which would hide a wrong corner, hash or weight) and the points straddle the origin,
    so negative cells hash too."""
    from rnbf_cli.fields.neural import NeuralField
    from rnbf_cli.sdf.online import query_model
    from rnbf_cli.sdf.query import SMALL

    torch.manual_seed(2)
    model = SDFModel(ModelConfig(encoding=encoding, grid_log2_table=12, hidden_dim=64, hidden_layers=3))
    if encoding == "grid":
        with torch.no_grad():
            model.embed.table.uniform_(-1.0, 1.0)
    field = NeuralField(model)
    pts = np.random.default_rng(3).normal(size=(SMALL, 3)).astype(np.float32)
    for n in (1, 7, SMALL):
        s_small, g_small = field.query(pts[:n])
        s_big, g_big = query_model(model, pts[:n])
        s_ref, g_ref = model.sdf_and_grad_reference(torch.from_numpy(pts[:n]), create_graph=False)
        for s, g in ((s_big, g_big), (s_ref.detach().numpy(), g_ref.numpy())):
            np.testing.assert_allclose(s_small, s, rtol=1e-5, atol=1e-5)
            np.testing.assert_allclose(g_small, g, rtol=1e-4, atol=1e-4)
    assert np.abs(g_small).max() > 0.1  # a gradient the grid's features really shape
    assert field._small is not None  # the small path really served it


def _fast_preset_config():
    from rnbf_cli.config import build_config

    cfg = build_config(None, ["model.grid_log2_table=14", "train.matmul_precision=highest"], {}, "fast")
    cfg.train.device = "cpu"
    return cfg


@pytest.mark.parametrize("chunk", [None, 1000, 10**9])
def test_grid_encoding_fast_equals_autograd_on_a_real_fixture_batch(fixture_dataset, monkeypatch, chunk):
    """The feature grid's fused pass (sdf/grid.GridFused) against plain autograd through the
    reference encoding, on a real batch after a few steps (so the table is no longer its init):
    the same SDF, input gradient, loss, per-sample losses and parameter gradients (the table's
    included), to 1e-4. In the grid's CPU chunks, in 1000-row chunks (several, the last one
    short) and as one chunk (what a GPU runs)."""
    from rnbf_cli.sdf import grid

    if chunk:
        monkeypatch.setattr(grid, "CPU_CHUNK", chunk)
    from rnbf_cli.dataset.store import Dataset
    from rnbf_cli.sdf.bounds import compute_bounds
    from rnbf_cli.sdf.online import OnlineSDF, batch_loss
    from rnbf_cli.sdf.sampling import sample_rays

    ds = Dataset(fixture_dataset)
    cfg = _fast_preset_config()
    online = OnlineSDF(cfg, ds.intrinsics)
    for i in (0, 10, 20):
        online.add_frame(ds[i])
    for _ in range(5):
        online.step()
    assert float(online.model.embed.table.detach().abs().max()) > 1e-3  # trained away from the init
    batch = sample_rays(online.latest, online.rays, cfg.sampling, online.gen)
    x = batch.points.reshape(-1, 3)
    s_ref, g_ref = online.model.sdf_and_grad_reference(x, create_graph=False)
    s_fast, g_fast = online.model.sdf_and_grad_fast(x)
    assert _rel(s_fast, s_ref) < 1e-4 and _rel(g_fast, g_ref) < 1e-4
    b, gt, gv = compute_bounds(batch, "pc")
    out = {}
    for fast in (False, True):
        cfg.train.fast = fast
        online.model.zero_grad()
        loss, per, _ = batch_loss(online.model, x, b.reshape(-1), gt.reshape(-1, 3), gv.reshape(-1), cfg)
        loss.backward()
        out[fast] = (loss.item(), per.detach(), [p.grad.clone() for p in online.model.parameters()])
    assert out[True][0] == pytest.approx(out[False][0], rel=1e-4)
    assert _rel(out[True][1], out[False][1]) < 1e-4
    assert len(out[True][2]) == len(list(online.model.parameters()))
    for a, c in zip(out[True][2], out[False][2]):
        assert _rel(a, c) < 1e-4


def test_grid_gradient_is_continuous_across_cell_faces():
    """Smoothstep weights: the SDF gradient does not jump where a point crosses a cell face
    (the CBF reads it); trilinear weights would make it jump there."""
    from rnbf_cli.config import ModelConfig

    torch.manual_seed(3)
    model = SDFModel(
        ModelConfig(
            encoding="grid",
            hidden_layers=2,
            hidden_dim=32,
            concat_layer=0,
            grid_levels=1,
            grid_coarse_cell=0.1,
            grid_fine_cell=0.1,
            grid_log2_table=10,
        )
    )
    with torch.no_grad():
        model.embed.table.normal_(0, 1.0)
    face = 0.3  # a cell face of the 0.1 m grid along x
    x = torch.tensor([[face - 1e-5, 0.04, 0.07], [face + 1e-5, 0.04, 0.07]])
    with torch.no_grad():
        _, g = model.sdf_and_grad_fast(x)
    assert float((g[0] - g[1]).norm()) < 1e-2 * float(g.norm(dim=1).max())
    assert float(g.norm(dim=1).max()) > 1e-3  # not trivially flat


@pytest.mark.parametrize("wide", [False, True])
def test_grid_fused_corners_are_the_references_bit_for_bit(wide):
    """The fused pass hashes in int32 (a product wrapped to 32 bits keeps the low bits the table
    reads) and forms all eight corners at once: the same rows and weights as the reference's
    int64 hash and per-corner products, here on points up to 3 km out on every side, where the
    products wrap many times. A table past int32's range (`wide`, forced here) indexes in int64."""
    from rnbf_cli.sdf.grid import _CORNERS, GridEncoding, GridFused

    enc = GridEncoding(levels=6, features=2, log2_table=14, coarse=0.5, fine=0.01, scale_input=1.0)
    gen = torch.Generator().manual_seed(5)
    x = torch.cat([torch.rand(3000, 3, generator=gen) * 20 - 10, torch.rand(1000, 3, generator=gen) * 6000 - 3000])
    rows, t = enc.corners(x)  # (N, L, 8), (N, L, 3)
    fused = GridFused(enc)
    fused.wide = wide
    idx, w, _ = fused._pieces(x)  # (8, L, N)
    assert idx.dtype == (torch.int64 if wide else torch.int32)
    assert torch.equal(idx.long().permute(2, 1, 0), rows * enc.features)
    s = t * t * (3 - 2 * t)
    a = torch.stack((1 - s, s))  # [bit] (2, N, L, 3)
    bits = _CORNERS
    ref = torch.stack([a[bits[c, 0], :, :, 0] * (a[bits[c, 1], :, :, 1] * a[bits[c, 2], :, :, 2]) for c in range(8)])
    assert torch.equal(w, ref.permute(0, 2, 1))


@pytest.mark.parametrize("wide", [False, True])
def test_grid_table_reads_and_gradient_writes_are_torchs_bit_for_bit(wide):
    """On a CPU the grid reads its corners' features and adds the table's gradient back through
    compiled loops (sdf/grid_kernels.py): the same features as torch's index_select, and the
    same sums, bit for bit, as torch's index_add_ adding one feature at a time. Points along
    rays through a room, so coarse rows take thousands of terms, whose order shows in the sums;
    with int32 indices and with the int64 ones of a table past int32's range (forced)."""
    from rnbf_cli.sdf.grid import GridEncoding, GridFused

    enc = GridEncoding(levels=8, features=4, log2_table=14, coarse=0.5, fine=0.02, scale_input=1.0)
    gen = torch.Generator().manual_seed(3)
    with torch.no_grad():
        enc.table.uniform_(-1.0, 1.0, generator=gen)
    dirs = torch.nn.functional.normalize(torch.randn(300, 3, generator=gen), dim=1)
    x = (dirs[:, None] * (torch.rand(300, 27, generator=gen) * 3)[..., None]).reshape(-1, 3)
    fused = GridFused(enc)
    fused.wide = wide
    emb, ctx = fused.embed(x)
    flat, idx, F = enc.table.detach().reshape(-1), ctx.idx, enc.features
    assert idx.dtype == (torch.int64 if wide else torch.int32)
    ref_f = torch.stack([flat[(idx + k).long()] for k in range(F)])
    assert torch.equal(ctx.f, ref_f)

    n, LF = x.shape[0], enc.levels * F
    emb_bar, g_emb = torch.randn(n, enc.out_dim, generator=gen), torch.randn(n, enc.out_dim, generator=gen)
    grad_bar = torch.randn(n, 3, generator=gen)
    acc = [torch.zeros_like(enc.table)]
    fused.param_backward(ctx, emb_bar, g_emb, grad_bar, acc)
    eb = emb_bar[:, :LF].T.reshape(enc.levels, F, n)
    ge = g_emb[:, :LF].T.reshape(enc.levels, F, n)
    dwg = (fused._dw(ctx) * grad_bar.T[:, None, None, :]).sum(0)
    ref = torch.zeros_like(enc.table).view(-1)
    for k in range(F):
        ref.index_add_(0, (idx + k).view(-1).long(), torch.addcmul(ctx.w * eb[:, k], dwg, ge[:, k]).view(-1))
    assert torch.equal(acc[0].view(-1), ref)
    assert int((torch.bincount(idx[:, 0].reshape(-1).long()) > 1000).sum()) > 0  # rows with many terms


def test_grid_memory_is_the_configured_bound():
    """The table's bound (grid_memory_mb, what config validation and the README quote) is what the
    model allocates: counted from its parameters' storage, and the README's 8 MB for the fast
    preset's 8 levels x 4 features x 2^16 rows."""
    from rnbf_cli.config import ModelConfig
    from rnbf_cli.sdf.grid import grid_memory_mb

    for levels, features, log2 in ((4, 2, 12), (8, 4, 16)):
        model = SDFModel(ModelConfig(encoding="grid", grid_levels=levels, grid_features=features, grid_log2_table=log2))
        allocated = sum(p.untyped_storage().nbytes() for p in model.embed.parameters())
        assert grid_memory_mb(levels, features, log2) * 2**20 == allocated
    assert grid_memory_mb(8, 4, 16) == 8.0


@pytest.mark.parametrize("preset", ["paper", "fast"])
def test_value_pass_equals_the_plain_forward_across_chunks(preset):
    """SDFModel.values (the fused value pass the keyframe test renders with) is the plain
    forward's function, also over a batch that spans several CPU chunks without dividing them."""
    from rnbf_cli.config import build_config
    from rnbf_cli.sdf.fused import CPU_CHUNK

    torch.manual_seed(0)
    cfg = build_config(None, ["model.grid_log2_table=14"], {}, preset)
    model = SDFModel(cfg.model)
    if preset == "fast":  # a table away from its init, so the grid's features matter
        with torch.no_grad():
            model.embed.table.normal_(0.0, 0.1)
    x = torch.randn(2 * CPU_CHUNK + 123, 3) * 2
    with torch.no_grad():
        ref = model(x)
    got = model.values(x)
    assert not got.requires_grad and got.shape == ref.shape
    assert _rel(got, ref) < 1e-5 and float((got - ref).abs().max()) < 1e-5 * max(1.0, float(ref.abs().max()))


def test_a_large_query_is_the_same_at_any_thread_count_and_matches_autograd():
    """query_model sends a large batch's row chunks to single-threaded workers when torch has two
    threads: the answers are the one-thread answers bit for bit, and autograd's to float rounding."""
    from rnbf_cli.sdf.online import query_model

    model = SDFModel(ModelConfig(), seed=5)
    threads = torch.get_num_threads()
    for n in (1000, 9000):  # one chunk a thread; chunks of 4096 rows
        pts = np.random.default_rng(6).normal(size=(n, 3)).astype(np.float32)
        try:
            torch.set_num_threads(1)
            one = query_model(model, pts)
            torch.set_num_threads(2)
            two = query_model(model, pts)
        finally:
            torch.set_num_threads(threads)
        assert np.array_equal(one[0], two[0]) and np.array_equal(one[1], two[1])
    s_ref, g_ref = model.sdf_and_grad_reference(torch.from_numpy(pts), create_graph=False)
    np.testing.assert_allclose(two[0], s_ref.detach().numpy(), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(two[1], g_ref.numpy(), rtol=1e-4, atol=1e-5)
    # no point at all: empty answers, as a crop that keeps nothing asks
    s, g = query_model(model, np.zeros((0, 3), np.float32))
    assert s.shape == (0,) and g.shape == (0, 3)
    from rnbf_cli.fields.neural import NeuralField

    assert NeuralField(model).sdf(np.zeros((0, 3), np.float32)).shape == (0,)
