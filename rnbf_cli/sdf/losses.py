"""The RNBF loss terms, each a per-sample tensor, and their weighted sum (iSDF's weighting).

free space    max(relu(s - b), exp(-beta s) - 1)          where b > trunc_distance
near surface  huber(s - b, delta) or |s - b|, times trunc_weight, where b <= trunc_distance
              (with huber_per_delta the Huber is divided by delta: L1's slope past delta)
gradient      1 - cos(grad s, g)                          where a target direction exists
Eikonal       | |grad s| - 1 |                            where b >= eik_apply_dist
"""

from __future__ import annotations

import torch

from rnbf_cli.config import LossConfig


def free_space_loss(s: torch.Tensor, b: torch.Tensor, factor: float) -> torch.Tensor:
    return torch.maximum(torch.relu(s - b), torch.exp(-factor * s) - 1.0)


def huber(e: torch.Tensor, delta: float) -> torch.Tensor:
    """The paper's Huber: e^2 / 2 inside |e| <= delta, delta (|e| - delta / 2) outside."""
    a = e.abs()
    return torch.where(a <= delta, 0.5 * e * e, delta * (a - 0.5 * delta))


def near_surface_loss(s: torch.Tensor, b: torch.Tensor, kind: str, delta: float) -> torch.Tensor:
    e = s - b
    return huber(e, delta) if kind == "huber" else e.abs()


def gradient_loss(grad: torch.Tensor, target: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    cos = torch.nn.functional.cosine_similarity(grad, target, dim=-1, eps=1e-8)
    return torch.where(valid, 1.0 - cos, torch.zeros_like(cos))


def eikonal_loss(grad: torch.Tensor, b: torch.Tensor, apply_dist: float) -> torch.Tensor:
    e = (grad.norm(dim=-1) - 1.0).abs()
    return torch.where(b >= apply_dist, e, torch.zeros_like(e))


def _near_surface_weight(cfg: LossConfig) -> float:
    return cfg.trunc_weight / cfg.huber_delta if cfg.near_surface == "huber" and cfg.huber_per_delta else cfg.trunc_weight


def _per_and_terms(free, fs, ns, gl, el, cfg: LossConfig) -> tuple[torch.Tensor, dict]:
    """The per-sample loss and its logged terms, from the terms per sample."""
    per = torch.where(free, fs, ns) + cfg.grad_weight * gl + cfg.eik_weight * el
    n = per.numel()
    terms = {
        "free_space": torch.where(free, fs, 0).sum() / n,
        "near_surface": torch.where(free, 0, ns).sum() / n,
        "gradient": cfg.grad_weight * gl.mean(),
        "eikonal": cfg.eik_weight * el.mean(),
    }
    return per, terms


def total_loss(s, grad, b, grad_target, grad_valid, cfg: LossConfig) -> tuple[torch.Tensor, torch.Tensor, dict]:
    """Returns (scalar loss, per-sample loss, {term: mean}) with each term logged separately."""
    free = b > cfg.trunc_distance
    fs = free_space_loss(s, b, cfg.free_space_factor)
    ns = near_surface_loss(s, b, cfg.near_surface, cfg.huber_delta) * _near_surface_weight(cfg)
    gl = gradient_loss(grad, grad_target, grad_valid)
    el = eikonal_loss(grad, b, cfg.eik_apply_dist)
    per, terms = _per_and_terms(free, fs, ns, gl, el, cfg)
    return per.mean(), per, terms


@torch.no_grad()
def total_loss_grads(s, grad, b, grad_target, grad_valid, cfg: LossConfig):
    """(per-sample loss, {term: mean}, d(per)/ds, d(per)/d(grad)) of `total_loss`, the
    derivatives in closed form.

    Why: the fused pass (sdf/fused.py) takes the loss one chunk of ~1000 samples at a time, and
    there autograd's graph costs more than its arithmetic: 1.4 ms a chunk, 4 % of a paper-size
    update on two cores, against 0.2 ms here. Where autograd takes a subgradient, so does this:
    |e| and relu take 0 at 0; where the free-space maximum's two sides are equal (s = 0, a
    point of measure zero) this takes the exponential's slope, autograd the mean of both.
    tests/test_losses.py holds the two to float precision on a real batch."""
    f, delta = cfg.free_space_factor, cfg.huber_delta
    free = b > cfg.trunc_distance
    # the values from the loss's own terms, so that they are total_loss's to the bit
    fs = free_space_loss(s, b, f)
    w = _near_surface_weight(cfg)
    ns = near_surface_loss(s, b, cfg.near_surface, delta) * w
    # free space: max(relu(e), exp(-f s) - 1), e = s - b
    e = s - b
    ex = torch.exp(s * -f)
    d_fs = torch.where(torch.relu(e) > ex - 1.0, (e > 0).to(s.dtype), ex * -f)
    # near surface: the Huber's slope is e inside delta, delta sign(e) past it; L1's is sign(e)
    if cfg.near_surface == "huber":
        d_ns = torch.where(e.abs() <= delta, e, delta * torch.sign(e)) * w
    else:
        d_ns = torch.sign(e) * w
    # gradient: 1 - cos(grad, target); d cos/d grad = (t^ - cos grad^) / |grad|
    n_g = grad.norm(dim=-1, keepdim=True)
    n_t = grad_target.norm(dim=-1, keepdim=True)
    g_hat = grad / n_g.clamp_min(1e-8)
    t_hat = grad_target / n_t.clamp_min(1e-8)
    cos = (g_hat * t_hat).sum(-1)
    gl = torch.where(grad_valid, 1.0 - cos, 0.0)
    d_gl = torch.where(grad_valid[:, None], (cos[:, None] * g_hat - t_hat) / n_g.clamp_min(1e-8), 0.0)
    # Eikonal: | |grad| - 1 | beyond eik_apply_dist
    eik = b >= cfg.eik_apply_dist
    dev = n_g[:, 0] - 1.0
    el = torch.where(eik, dev.abs(), 0.0)
    d_el = torch.where(eik, torch.sign(dev), 0.0)[:, None] * g_hat
    per, terms = _per_and_terms(free, fs, ns, gl, el, cfg)
    s_bar = torch.where(free, d_fs, d_ns)
    grad_bar = d_gl.mul_(cfg.grad_weight).add_(d_el, alpha=cfg.eik_weight)
    return per, terms, s_bar, grad_bar
