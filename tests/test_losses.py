"""Each loss term against values computed by hand."""

from __future__ import annotations

import math

import pytest
import torch

from rnbf_cli.config import LossConfig
from rnbf_cli.sdf.losses import (
    eikonal_loss,
    free_space_loss,
    gradient_loss,
    huber,
    near_surface_loss,
    total_loss,
    total_loss_grads,
)

T = lambda *v: torch.tensor(v, dtype=torch.float64)  # noqa: E731


def test_free_space_loss():
    s, b = T(0.2, 0.6, -0.1), T(0.5, 0.5, 0.5)
    out = free_space_loss(s, b, factor=5.0)
    # below the bound and positive: max(0, e^-1 - 1 < 0) = 0; above: 0.1; negative: e^0.5 - 1
    assert out.tolist() == pytest.approx([0.0, 0.1, math.exp(0.5) - 1])


def test_huber_inside_at_and_beyond_delta():
    d = 0.05
    e = T(0.02, -0.02, 0.05, 0.1, -0.3)
    assert huber(e, d).tolist() == pytest.approx([0.0002, 0.0002, 0.00125, 0.00375, 0.01375])
    # continuous at the boundary: both branches give delta^2 / 2
    eps = 1e-9
    assert huber(T(d - eps), d).item() == pytest.approx(huber(T(d + eps), d).item(), abs=1e-10)


def test_near_surface_l1_and_huber():
    s, b = T(0.13, 0.0), T(0.1, 0.2)
    assert near_surface_loss(s, b, "l1", 0.05).tolist() == pytest.approx([0.03, 0.2])
    assert near_surface_loss(s, b, "huber", 0.05).tolist() == pytest.approx([0.00045, 0.05 * (0.2 - 0.025)])


def test_gradient_cosine_loss():
    g = T(1, 0, 0, 1, 1, 0, 0, 2, 0).reshape(3, 3)
    t = T(0, 1, 0, 1, 0, 0, 0, 1, 0).reshape(3, 3)
    valid = torch.tensor([True, True, False])
    assert gradient_loss(g, t, valid).tolist() == pytest.approx([1.0, 1 - 1 / math.sqrt(2), 0.0])


def test_eikonal_threshold_on_the_bound():
    g = T(1.5, 0, 0, 0, 0.5, 0, 0, 0, 1.5).reshape(3, 3)
    b = T(0.2, 0.1, 0.05)  # applied where b >= 0.1, so at exactly 0.1 too
    assert eikonal_loss(g, b, 0.1).tolist() == pytest.approx([0.5, 0.5, 0.0])


def test_total_loss_weights_and_split():
    cfg = LossConfig(
        near_surface="huber",
        huber_delta=0.05,
        trunc_distance=0.3,
        trunc_weight=5.0,
        free_space_factor=5.0,
        grad_weight=0.1,
        eik_weight=0.2,
        eik_apply_dist=0.1,
    )
    s = T(0.0, 0.7)  # a surface sample (b = 0) off by 0, a free-space sample above its bound
    b = T(0.0, 0.5)
    g = T(0, 0, 2, 1, 0, 0).reshape(2, 3)
    target = T(0, 0, 1, 0, 1, 0).reshape(2, 3)
    valid = torch.tensor([True, True])
    loss, per, terms = total_loss(s, g, b, target, valid, cfg)
    # sample 0: near-surface huber(0) = 0; grad cos = 1 -> 0; eikonal not applied (b < 0.1)
    # sample 1: free space relu(0.2) = 0.2; grad 1 - 0 = 1 -> 0.1; eikonal |1 - 1| = 0
    assert per.tolist() == pytest.approx([0.0, 0.2 + 0.1])
    assert loss.item() == pytest.approx(0.15)
    assert terms["free_space"].item() == pytest.approx(0.1)
    assert terms["gradient"].item() == pytest.approx(0.1 * 0.5)
    assert terms["near_surface"].item() == 0.0 and terms["eikonal"].item() == 0.0


def test_the_huber_per_delta_pulls_with_l1s_slope_past_delta():
    """loss.huber_per_delta: torch's smooth L1 (the Huber over delta) times trunc_weight, so that
    past delta the near-surface pull is trunc_weight, as L1's; the paper's Huber pulls with delta."""
    e = torch.tensor([-0.4, -0.02, 0.0, 0.03, 0.25], requires_grad=True)
    b = torch.zeros(5)
    g, valid = torch.zeros(5, 3), torch.zeros(5, dtype=torch.bool)
    slopes = {}
    for per_delta in (False, True):
        cfg = LossConfig(
            near_surface="huber", huber_delta=0.05, trunc_weight=5.0, eik_weight=0.0, grad_weight=0.0, huber_per_delta=per_delta
        )
        _, per, _ = total_loss(e, g, b, g, valid, cfg)
        if per_delta:
            ref = torch.nn.functional.smooth_l1_loss(e, b, beta=0.05, reduction="none") * 5.0
            assert torch.allclose(per, ref, atol=1e-7)
        slopes[per_delta] = torch.autograd.grad(per.sum(), e)[0]
    assert slopes[True][[0, 4]].tolist() == pytest.approx([-5.0, 5.0])  # L1's slope, times the weight
    assert slopes[False][[0, 4]].tolist() == pytest.approx([-0.25, 0.25])  # delta times the weight
    assert slopes[True][1].item() == pytest.approx(slopes[False][1].item() / 0.05)  # inside: the same shape
    l1 = LossConfig(near_surface="l1", huber_delta=0.05, trunc_weight=5.0, huber_per_delta=True)
    assert total_loss(e, g, b, g, valid, l1)[1].tolist() == pytest.approx((e.abs() * 5.0).tolist())  # L1 untouched


@pytest.mark.parametrize("kind,per_delta", [("huber", False), ("huber", True), ("l1", False)])
def test_closed_form_loss_derivatives_equal_autograds(fixture_dataset, kind, per_delta):
    """total_loss_grads (the fused path's loss) against autograd through total_loss, in float64
    on a real batch of the fixture: its points, pc bounds and target normals, with SDF values and
    gradients around them so that every branch is taken (free space above and below the bound,
    Huber inside and past delta, gradient targets present and absent (a third dropped), Eikonal on and off)."""
    from rnbf_cli.config import Config
    from rnbf_cli.dataset.store import Dataset
    from rnbf_cli.sdf.bounds import compute_bounds
    from rnbf_cli.sdf.online import OnlineSDF
    from rnbf_cli.sdf.sampling import sample_rays

    cfg = Config()
    cfg.train.device = "cpu"
    cfg.loss.near_surface, cfg.loss.huber_per_delta = kind, per_delta
    online = OnlineSDF(cfg, Dataset(fixture_dataset).intrinsics)
    online.add_frame(Dataset(fixture_dataset)[0])
    batch = sample_rays(online.latest, online.rays, cfg.sampling, online.gen)
    b, gt, gv = (
        t.reshape(-1, *t.shape[2:]).double() if t.dtype != torch.bool else t.reshape(-1) for t in compute_bounds(batch, "pc")
    )
    gen = torch.Generator().manual_seed(0)
    gv = gv & (torch.rand(gv.shape, generator=gen) < 0.7)  # targets missing, as where no normal is known
    s = (b + 0.3 * torch.randn(b.shape, generator=gen, dtype=torch.float64)).requires_grad_(True)
    g = (gt + 0.5 * torch.randn(gt.shape, generator=gen, dtype=torch.float64)).requires_grad_(True)
    e = (s - b).abs()
    free = b > cfg.loss.trunc_distance
    for mask in (
        free & (s > b),
        free & (s < b),
        ~free & (e < cfg.loss.huber_delta),
        ~free & (e > cfg.loss.huber_delta),
        gv,
        ~gv,
        b >= cfg.loss.eik_apply_dist,
        b < cfg.loss.eik_apply_dist,
    ):
        assert int(mask.sum()) > 20  # each branch is exercised
    _, per_ref, terms_ref = total_loss(s, g, b, gt, gv, cfg.loss)
    ds_ref, dg_ref = torch.autograd.grad(per_ref.sum(), (s, g))
    per, terms, ds, dg = total_loss_grads(s.detach(), g.detach(), b, gt, gv, cfg.loss)
    assert torch.allclose(per, per_ref.detach(), rtol=1e-12, atol=1e-14)
    assert torch.allclose(ds, ds_ref, rtol=1e-10, atol=1e-12)
    assert torch.allclose(dg, dg_ref, rtol=1e-10, atol=1e-12)
    for k, v in terms_ref.items():
        assert float(terms[k]) == pytest.approx(float(v.detach()), rel=1e-12, abs=1e-15), k
