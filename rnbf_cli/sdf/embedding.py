"""iSDF's positional embedding: project on 21 icosahedron directions, then sin/cos octaves.

Size 2 * 21 * (n + 1) + 3: 297 dims for n = 6. `PositionalEmbedding` is the reference; its
fused form `PEFused` applies the embedding's Jacobian analytically (sdf/fused.py's passes). The
encodings' common interface is described in sdf/encoding.py.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from rnbf_cli.config import ModelConfig
from rnbf_cli.sdf.fused import CPU_CHUNK


def icosahedron_directions() -> torch.Tensor:
    """The 21 directions of an icosahedron subdivided once (vertices and edge midpoints),
    one of each antipodal pair, as in Mip-NeRF 360's basis. (21, 3) float64 unit rows."""
    p = (1 + math.sqrt(5)) / 2
    verts = torch.tensor(
        [
            [-1, p, 0],
            [1, p, 0],
            [-1, -p, 0],
            [1, -p, 0],
            [0, -1, p],
            [0, 1, p],
            [0, -1, -p],
            [0, 1, -p],
            [p, 0, -1],
            [p, 0, 1],
            [-p, 0, -1],
            [-p, 0, 1],
        ],
        dtype=torch.float64,
    )
    verts = verts / verts.norm(dim=1, keepdim=True)
    d = torch.cdist(verts, verts)
    edge = d[d > 1e-6].min()
    mids = [(verts[i] + verts[j]) / 2 for i in range(12) for j in range(i + 1, 12) if abs(d[i, j] - edge) < 1e-6]
    allv = torch.cat([verts, torch.stack(mids)])
    allv = allv / allv.norm(dim=1, keepdim=True)
    keep = []
    for v in allv:  # drop antipodes; a fixed sign rule keeps the order deterministic
        if not any(torch.allclose(v, -k, atol=1e-9) or torch.allclose(v, k, atol=1e-9) for k in keep):
            keep.append(v)
    out = torch.stack(keep)
    assert out.shape == (21, 3)
    return out


class PositionalEmbedding(torch.nn.Module):
    @classmethod
    def from_config(cls, cfg: ModelConfig) -> "PositionalEmbedding":
        return cls(cfg.embed_freqs, cfg.scale_input)

    def __init__(self, n_freqs: int, scale_input: float):
        super().__init__()
        self.n_freqs = n_freqs
        self.scale = scale_input
        self.register_buffer("dirs", icosahedron_directions().float().T.contiguous())  # (3, 21)
        self.register_buffer("freqs", 2.0 ** torch.arange(n_freqs + 1, dtype=torch.float32))
        self.out_dim = 2 * 21 * (n_freqs + 1) + 3

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        xs = x * self.scale
        proj = xs @ self.dirs  # (N, 21)
        arg = (proj[:, None, :] * self.freqs[None, :, None]).reshape(x.shape[0], -1)  # (N, F*21)
        return torch.cat([torch.sin(arg), torch.cos(arg), xs], dim=-1)

    def fused(self) -> "PEFused":
        return PEFused(self)

    def numpy_form(self) -> "PENumpy":
        return PENumpy(self)


class PEFused:
    """The positional embedding for the fused pass (no parameters): [sin(arg), cos(arg), xs]
    with arg = freqs (xs . dirs), xs = scale (x - origin), and its Jacobian applied directly."""

    params: list = []

    @staticmethod
    def loss_chunk() -> int:
        """Rows per chunk of the fused loss on a CPU: the fused passes' own CPU_CHUNK."""
        return CPU_CHUNK

    def __init__(self, emb):
        self.dirs, self.freqs, self.scale = emb.dirs, emb.freqs, float(emb.scale)
        self.FD = self.freqs.numel() * self.dirs.shape[1]  # sin (and cos) columns of the embedding
        self.E = 2 * self.FD + 3
        # d(arg)/d(xs) as one (FD, 3) matrix: arg[:, f * 21 + d] = freqs[f] * (xs . dirs[:, d])
        self.J_arg = (self.freqs[:, None, None] * self.dirs.T[None, :, :]).reshape(self.FD, 3)

    def embed(self, xr: torch.Tensor):
        """(emb, ctx) of origin-relative points, written into one buffer."""
        n = xr.shape[0]
        xs = xr.mul_(self.scale)
        arg = ((xs @ self.dirs)[:, None, :] * self.freqs[None, :, None]).reshape(n, -1)
        emb = torch.empty(n, self.E, dtype=xr.dtype, device=xr.device)
        torch.sin(arg, out=emb[:, : self.FD])
        torch.cos(arg, out=emb[:, self.FD : 2 * self.FD])
        emb[:, 2 * self.FD :] = xs
        return emb, emb

    def input_grad(self, emb, g_emb: torch.Tensor) -> torch.Tensor:
        FD = self.FD
        sn, cs = emb[:, :FD], emb[:, FD : 2 * FD]
        q = torch.mul(g_emb[:, :FD], cs).addcmul_(g_emb[:, FD : 2 * FD], sn, value=-1.0)  # ds/d(arg)
        return torch.addmm(g_emb[:, 2 * FD :], q, self.J_arg).mul_(self.scale)

    def grad_adjoint(self, emb, grad_bar: torch.Tensor) -> torch.Tensor:
        """d(grad . grad_bar)/d(g_emb)."""
        FD = self.FD
        sn, cs = emb[:, :FD], emb[:, FD : 2 * FD]
        q_bar = torch.mm(grad_bar, self.J_arg.T).mul_(self.scale)  # d/d(ds/d(arg))
        ge_bar = torch.empty(emb.shape[0], self.E, dtype=emb.dtype, device=emb.device)
        torch.mul(q_bar, cs, out=ge_bar[:, :FD])
        torch.mul(q_bar, sn, out=ge_bar[:, FD : 2 * FD]).neg_()
        torch.mul(grad_bar, self.scale, out=ge_bar[:, 2 * FD :])
        return ge_bar


class PENumpy:
    """The embedding for sdf/query.py's numpy path, on copies of its buffers: `embed` keeps the
    sines and cosines of its last call, which `input_grad` then reads."""

    def __init__(self, emb: PositionalEmbedding):
        self.dirs = emb.dirs.detach().cpu().numpy().astype(np.float32, copy=True)  # (3, 21)
        self.freqs = emb.freqs.detach().cpu().numpy().astype(np.float32, copy=True)
        self.scale = np.float32(emb.scale)
        self.FD = len(self.freqs) * self.dirs.shape[1]
        self.out_dim = 2 * self.FD + 3
        self._buffers: dict[int, dict] = {}
        self._last: dict | None = None  # the last call's buffers, which input_grad reads

    def _buf(self, n: int) -> dict:
        b = self._buffers.get(n)
        if b is None:
            FD = self.FD
            b = {"arg": np.empty((n, len(self.freqs), self.dirs.shape[1]), np.float32)}
            b |= {k: np.empty((n, FD), np.float32) for k in ("sn", "cs", "q")}
            b["emb"] = np.empty((n, self.out_dim), np.float32)
            self._buffers[n] = b
        self._last = b
        return b

    def embed(self, xr: np.ndarray) -> np.ndarray:
        """(n, E) of origin-relative points: [sin(arg), cos(arg), xs]."""
        n, FD = xr.shape[0], self.FD
        b = self._buf(n)
        xs = xr * self.scale
        np.multiply((xs @ self.dirs)[:, None, :], self.freqs[None, :, None], out=b["arg"])
        arg = b["arg"].reshape(n, FD)
        np.sin(arg, out=b["sn"])
        np.cos(arg, out=b["cs"])
        emb = b["emb"]
        emb[:, :FD], emb[:, FD : 2 * FD], emb[:, 2 * FD :] = b["sn"], b["cs"], xs
        return emb

    def input_grad(self, g_emb: np.ndarray) -> np.ndarray:
        """d(sdf)/d(point) from d(sdf)/d(emb) at the last call's points."""
        b, FD = self._last, self.FD
        n = g_emb.shape[0]
        q = b["q"]
        np.multiply(g_emb[:, :FD], b["cs"], out=q)
        q -= g_emb[:, FD : 2 * FD] * b["sn"]
        qf = (q.reshape(n, len(self.freqs), -1) * self.freqs[None, :, None]).sum(1)
        return self.scale * (qf @ self.dirs.T + g_emb[:, 2 * FD :])
