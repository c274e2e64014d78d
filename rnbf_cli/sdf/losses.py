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


def total_loss(s, grad, b, grad_target, grad_valid, cfg: LossConfig) -> tuple[torch.Tensor, torch.Tensor, dict]:
    """Returns (scalar loss, per-sample loss, {term: mean}) with each term logged separately."""
    free = b > cfg.trunc_distance
    fs = free_space_loss(s, b, cfg.free_space_factor)
    weight = cfg.trunc_weight / cfg.huber_delta if cfg.near_surface == "huber" and cfg.huber_per_delta \
        else cfg.trunc_weight
    ns = near_surface_loss(s, b, cfg.near_surface, cfg.huber_delta) * weight
    sdf = torch.where(free, fs, ns)
    gl = gradient_loss(grad, grad_target, grad_valid)
    el = eikonal_loss(grad, b, cfg.eik_apply_dist)
    per = sdf + cfg.grad_weight * gl + cfg.eik_weight * el
    n = per.numel()
    terms = {"free_space": torch.where(free, fs, 0).sum() / n, "near_surface": torch.where(free, 0, ns).sum() / n,
             "gradient": cfg.grad_weight * gl.mean(), "eikonal": cfg.eik_weight * el.mean()}
    return per.mean(), per, terms
