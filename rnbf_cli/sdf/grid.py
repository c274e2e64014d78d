"""A multi-resolution hashed feature grid (Instant-NGP) as the model's input encoding.

Why: a feature grid stores the field locally, so a step changes the map only where it samples,
and a small MLP on top converges in far fewer updates than the positional embedding's large
network. The encoding of a point (relative to the model's origin) is, per level l, the feature
vector interpolated from the 8 corners of its cell (cell size `coarse / b**l`, from
`grid_coarse_cell` down to `grid_fine_cell`), all levels concatenated, then the point itself
times `scale_input` (3 columns that let the field extrapolate where no cell was trained).

- Bounded memory: every level is a hash table of 2**grid_log2_table rows of grid_features
  floats, however large the scene (coarse levels of a small scene use few rows, fine levels of a
  large one share rows by hash collision). `table_bytes` is the bound a user sets.
- A smooth, exact gradient: corners are weighted with the smoothstep 3t^2 - 2t^3 of the cell
  coordinate, so the field is C1 and its gradient continuous across cells (trilinear weights
  would make it jump at every cell face, and the CBF reads the gradient). The input gradient is
  the analytic derivative of the same weights, never a finite difference.

`GridEncoding.forward` is the autograd reference; `GridFused` (used by sdf/fused.py) computes
value, Jacobian and their backward directly.
"""

from __future__ import annotations

import numpy as np
import torch

from rnbf_cli.config import ModelConfig
from rnbf_cli.sdf import grid_kernels

_PRIMES = (1, 2654435761, 805459861)  # Instant-NGP's spatial hash
# Rows per chunk of the fused loss on a CPU with the grid (sdf/fused.py's CPU_CHUNK is 4096, for
# the paper's 256-wide layers). Over the grid's 64-wide MLP a 4096-row activation is 1 MB, and the
# few dozen small passes each chunk runs cost more than the cache saves: 16384 rows took the
# fast preset's 7-Scenes run from 41.7-42.5 s to 37.7-39.8 s (see D11).
CPU_CHUNK = 16384
_CORNERS = torch.tensor([[(c >> 2) & 1, (c >> 1) & 1, c & 1] for c in range(8)], dtype=torch.long)  # (8, 3)


def level_cells(coarse: float, fine: float, levels: int) -> list[float]:
    """Cell sizes, geometric from `coarse` to `fine`."""
    if levels == 1:
        return [float(fine)]
    b = (coarse / fine) ** (1.0 / (levels - 1))
    return [float(coarse / b**i) for i in range(levels)]


class GridEncoding(torch.nn.Module):
    @classmethod
    def from_config(cls, cfg: ModelConfig) -> "GridEncoding":
        return cls(
            cfg.grid_levels, cfg.grid_features, cfg.grid_log2_table, cfg.grid_coarse_cell, cfg.grid_fine_cell, cfg.scale_input
        )

    def __init__(self, levels: int, features: int, log2_table: int, coarse: float, fine: float, scale_input: float):
        super().__init__()
        self.levels, self.features, self.rows = levels, features, 2**log2_table
        self.scale = float(scale_input)
        self.register_buffer("inv_cell", torch.tensor([1.0 / c for c in level_cells(coarse, fine, levels)]))
        self.table = torch.nn.Parameter(torch.empty(levels, self.rows, features).uniform_(-1e-4, 1e-4))
        self.out_dim = levels * features + 3

    def fused(self) -> "GridFused":
        return GridFused(self)

    def numpy_form(self) -> "GridNumpy":
        return GridNumpy(self)

    @property
    def table_bytes(self) -> int:
        return self.table.numel() * self.table.element_size()

    def corners(self, xr: torch.Tensor):
        """Per point, level and corner: flat table row (N, L, 8), and per axis the smoothstep
        weight pieces. Returns (rows, t) with t (N, L, 3) the position inside the cell."""
        u = xr[:, None, :] * self.inv_cell[None, :, None]  # (N, L, 3)
        i0 = torch.floor(u)
        t = u - i0
        ic = i0.long()[:, :, None, :] + _CORNERS.to(xr.device)[None, None]  # (N, L, 8, 3)
        h = (ic[..., 0] * _PRIMES[0]) ^ (ic[..., 1] * _PRIMES[1]) ^ (ic[..., 2] * _PRIMES[2])
        rows = (h & (self.rows - 1)) + torch.arange(self.levels, device=xr.device)[None, :, None] * self.rows
        return rows, t

    def forward(self, xr: torch.Tensor) -> torch.Tensor:
        """Reference encoding (N, L*F + 3) of origin-relative points; differentiable twice."""
        rows, t = self.corners(xr)
        s = t * t * (3 - 2 * t)  # smoothstep, (N, L, 3)
        c = _CORNERS.to(xr.device).to(xr.dtype)  # (8, 3)
        w = (c * s[:, :, None, :] + (1 - c) * (1 - s[:, :, None, :])).prod(-1)  # (N, L, 8)
        f = self.table.reshape(-1, self.features)[rows]  # (N, L, 8, F)
        feat = (w[..., None] * f).sum(2).reshape(xr.shape[0], -1)
        return torch.cat([feat, xr * self.scale], dim=-1)


class _Pieces:
    """One chunk's encoding state, shared by GridFused's methods: the corners' flat indices and
    weights, the features read at them, the axis pieces (a, da, ayz) of `_pieces`, and the
    weights' gradient and the Jacobian, each made when first asked for."""

    __slots__ = ("idx", "w", "f", "axes", "dw", "J")

    def __init__(self, idx, w, f, axes):
        self.idx, self.w, self.f, self.axes = idx, w, f, axes
        self.dw = self.J = None


class GridFused:
    """The grid for the fused pass: encoding, its Jacobian, and the hand-derived backward.

    The corner weights are separable: per axis k a pair a_k = (1 - s_k, s_k) of the smoothstep
    s_k, and w_c = a_0[c_0] a_1[c_1] a_2[c_2]; dw_c/dx_k replaces a_k by (-s'_k, s'_k) / cell.
    Then feature f_l = sum_c w_c T[row_c] and its Jacobian J_l = sum_c T[row_c] dw_c^T. The loss
    reads s and grad = J^T g_emb[:LF] + scale g_emb[LF:], so the table's gradient at row_c is
    w_c emb_bar_l + (dw_c . grad_bar) g_emb_l.

    Every tensor is laid out point-last, (..., L, n), so that each elementwise pass runs along
    the n points of the chunk: laid out (n, L, 8) the innermost dimensions hold 2-8 values, torch
    cannot vectorise them, and the encoding of a 4,096-point chunk with its Jacobian took 35-53 ms
    against 17 here (one thread of a 2-core AMD EPYC). The
    table is read and written one feature at a time through 1-d index_select / index_add_ on its
    flat view, rows * F + f.
    """

    INT32_INDEX_MAX = 2**31 - 1  # flat table indices up to this stay int32

    @staticmethod
    def loss_chunk() -> int:
        """Rows per chunk of the fused loss on a CPU: the module's CPU_CHUNK."""
        return CPU_CHUNK

    def __init__(self, enc: GridEncoding):
        self.enc = enc
        self.params = [enc.table]
        self.LF = enc.levels * enc.features
        self.E = enc.out_dim
        self.scale = enc.scale
        # the hash's primes as int32, wrapped (2654435761 - 2**32): see _pieces
        self.primes = torch.tensor([p - 2**32 if p >= 2**31 else p for p in _PRIMES], dtype=torch.int32)[None, :, None]
        self.wide = enc.table.numel() > self.INT32_INDEX_MAX

    def _pieces(self, xr: torch.Tensor):
        """Per corner c = 4 bx + 2 by + bz: the flat table index of its feature 0 (8, L, n; int32,
        or int64 for a table past int32's range), its weight w (8, L, n), and per axis the weight
        pairs a, their derivatives da (2 bits, L, 3, n) and the y-z weight products (2, 2, L, n),
        from which `_dw` makes the weights' gradient when it is asked for.

        Each product runs over all eight corners at once, broadcast over the corner bits (so a
        chunk takes ~20 tensor ops, not 8 times a dozen), and the hash runs in int32: the table
        reads only its low log2_table bits, and those of a product wrapped to 32 bits are those
        of the exact one. The same indices and weights, bit for bit, as one corner at a time in
        int64, at a third of the time."""
        enc = self.enc
        n, L = xr.shape[0], enc.levels
        inv = enc.inv_cell[:, None, None]
        u = xr.T[None, :, :] * inv  # (L, 3, n)
        i0 = torch.floor(u)
        t = u - i0
        s = t * t * (3 - 2 * t)
        ds = (6 * t * (1 - t)) * inv
        a, da = torch.stack((1 - s, s)), torch.stack((-ds, ds))  # [bit] (2, L, 3, n)
        primes = self.primes.to(xr.device)
        h0 = i0.int() * primes
        h = torch.stack((h0, h0 + primes))  # [bit] (2, L, 3, n), wrapped to 32 bits
        ayz = a[:, None, :, 1] * a[None, :, :, 2]  # [by, bz] (2, 2, L, n)
        w = torch.mul(a[:, None, None, :, 0], ayz[None]).view(8, L, n)
        hc = (h[:, None, :, 0] ^ h[None, :, :, 1])[:, :, None] ^ h[None, None, :, :, 2]  # (2, 2, 2, L, n)
        rows = hc.bitwise_and_(enc.rows - 1)
        if self.wide:  # flat indices past int32 (a table of 2**31 floats or more): int64 from here
            rows = rows.long()
        offset = (torch.arange(L, dtype=rows.dtype, device=xr.device) * (enc.rows * enc.features))[:, None]
        idx = rows.mul_(enc.features).add_(offset).view(8, L, n)
        return idx, w, (a, da, ayz)

    @staticmethod
    def _dw(ctx: _Pieces) -> torch.Tensor:
        """dw_c/dx (3, 8, L, n), made once, when the Jacobian or the table's gradient needs it
        (a value-only pass, such as the keyframe test's render, does without)."""
        if ctx.dw is None:
            a, da, ayz = ctx.axes
            L, n = a.shape[1], a.shape[3]
            ax, ay, az = a[:, :, 0], a[:, :, 1], a[:, :, 2]
            dw = torch.empty(3, 2, 2, 2, L, n, dtype=a.dtype, device=a.device)
            torch.mul(da[:, None, None, :, 0], ayz[None], out=dw[0])
            torch.mul(da[None, :, None, :, 1], (ax[:, None] * az[None, :])[:, None], out=dw[1])
            torch.mul(da[None, None, :, :, 2], (ax[:, None] * ay[None, :])[:, :, None], out=dw[2])
            ctx.dw = dw.view(3, 8, L, n)
        return ctx.dw

    def embed(self, xr: torch.Tensor):
        """(emb (n, E), ctx for the other methods: the Jacobian is made there, when first asked
        for, so a value-only pass does without it)."""
        enc, n, F = self.enc, xr.shape[0], self.enc.features
        idx, w, parts = self._pieces(xr)
        flat = enc.table.detach().reshape(-1)
        f = torch.empty((F,) + idx.shape, dtype=flat.dtype, device=flat.device)
        _read_features(flat, idx, f)
        feat = w[0] * f[:, 0]  # (F, L, n), summed over the corners in place (no (F, 8, L, n) products)
        for c in range(1, 8):
            feat.addcmul_(w[c], f[:, c])
        emb = torch.empty(n, self.E, dtype=xr.dtype, device=xr.device)
        emb[:, : self.LF] = feat.permute(2, 1, 0).reshape(n, self.LF)
        emb[:, self.LF :] = xr * self.scale
        return emb, _Pieces(idx, w, f, parts)

    def _jacobian(self, ctx: _Pieces) -> torch.Tensor:
        """d(features)/dx, (n, LF, 3), kept in ctx."""
        if ctx.J is None:
            dw, f = self._dw(ctx), ctx.f
            J = dw[:, 0, None] * f[None, :, 0]  # (3, F, L, n)
            for c in range(1, 8):
                J.addcmul_(dw[:, c, None], f[None, :, c])
            n = f.shape[-1]
            ctx.J = J.permute(3, 2, 1, 0).reshape(n, -1, 3)
        return ctx.J

    def input_grad(self, ctx: _Pieces, g_emb: torch.Tensor) -> torch.Tensor:
        """d(sdf)/dx from d(sdf)/d(emb)."""
        J = self._jacobian(ctx)
        return torch.bmm(g_emb[:, None, : self.LF], J)[:, 0].add_(g_emb[:, self.LF :], alpha=self.scale)

    def grad_adjoint(self, ctx: _Pieces, grad_bar: torch.Tensor) -> torch.Tensor:
        """d(grad . grad_bar)/d(g_emb): (n, E)."""
        J = self._jacobian(ctx)
        out = torch.empty(grad_bar.shape[0], self.E, dtype=grad_bar.dtype, device=grad_bar.device)
        out[:, : self.LF] = torch.bmm(J, grad_bar[:, :, None])[:, :, 0]
        torch.mul(grad_bar, self.scale, out=out[:, self.LF :])
        return out

    def param_backward(
        self, ctx: _Pieces, emb_bar: torch.Tensor, g_emb: torch.Tensor, grad_bar: torch.Tensor, acc: list[torch.Tensor]
    ) -> None:
        """Add the table's gradient to acc[0]."""
        idx, w, dw = ctx.idx, ctx.w, self._dw(ctx)
        n, L, F = idx.shape[2], self.enc.levels, self.enc.features
        eb = emb_bar[:, : self.LF].T.reshape(L, F, n)
        ge = g_emb[:, : self.LF].T.reshape(L, F, n)
        dwg = (dw * grad_bar.T[:, None, None, :]).sum(0)  # (8, L, n)
        coef = torch.empty((F,) + idx.shape, dtype=dwg.dtype, device=dwg.device)  # (F, 8, L, n)
        for k in range(F):
            torch.addcmul(w * eb[:, k], dwg, ge[:, k], out=coef[k])
        _add_features(acc[0].view(-1), idx, coef)


def _read_features(flat: torch.Tensor, idx: torch.Tensor, out: torch.Tensor) -> None:
    """out[k] = flat[idx + k] for each feature k (out: (F, *idx.shape)): on a CPU through the
    compiled loop (sdf/grid_kernels.py, D25), elsewhere through index_select."""
    F = out.shape[0]
    if flat.device.type == "cpu":
        grid_kernels.gather(flat.numpy(), idx.view(-1).numpy(), out.view(F, -1).numpy())
        return
    for k in range(F):
        torch.index_select(flat, 0, (idx + k if k else idx).view(-1), out=out[k].view(-1))


def _add_features(flat: torch.Tensor, idx: torch.Tensor, coef: torch.Tensor) -> None:
    """flat[idx + k] += coef[k] for each feature k: on a CPU through the compiled loop, each
    entry's terms in index order as index_add_ adds them there (sdf/grid_kernels.py, D25),
    elsewhere through index_add_."""
    F = coef.shape[0]
    if flat.device.type == "cpu":
        grid_kernels.scatter_add(flat.numpy(), idx.view(-1).numpy(), coef.view(F, -1).numpy())
        return
    for k in range(F):
        flat.index_add_(0, (idx + k if k else idx).view(-1), coef[k].view(-1))


class GridNumpy:
    """The grid for sdf/query.py's numpy path, on a copy of the table: the same corners, hash
    and smoothstep weights as `GridEncoding.forward`, point-first (a controller asks for a few
    points, where torch's per-operation cost is most of a call). `embed` keeps its corners'
    features and weight pieces, which `input_grad` then reads."""

    _BITS = _CORNERS.numpy()  # (8, 3)
    _AXES = np.arange(3)[None, :]

    def __init__(self, enc: GridEncoding):
        self.levels, self.features, self.rows = enc.levels, enc.features, enc.rows
        self.table = enc.table.detach().cpu().numpy().reshape(-1, enc.features).astype(np.float32, copy=True)
        self.inv_cell = enc.inv_cell.detach().cpu().numpy().astype(np.float32, copy=True)
        self.scale = np.float32(enc.scale)
        self.LF = enc.levels * enc.features
        self.out_dim = enc.out_dim
        self.primes = np.array(_PRIMES, np.int64)
        self.offset = (np.arange(enc.levels, dtype=np.int64) * enc.rows)[None, :, None]
        self._last = None

    def embed(self, xr: np.ndarray) -> np.ndarray:
        """(n, L*F + 3) of origin-relative points."""
        n = xr.shape[0]
        u = xr[:, None, :] * self.inv_cell[None, :, None]  # (n, L, 3)
        i0 = np.floor(u)
        t = u - i0
        s = t * t * (3 - 2 * t)
        ds = (6 * t * (1 - t)) * self.inv_cell[None, :, None]
        a = np.stack((1 - s, s), -1)[:, :, self._AXES, self._BITS]  # per corner and axis (n, L, 8, 3)
        da = np.stack((-ds, ds), -1)[:, :, self._AXES, self._BITS]
        ic = i0.astype(np.int64)[:, :, None, :] + self._BITS  # (n, L, 8, 3)
        h = (ic[..., 0] * self.primes[0]) ^ (ic[..., 1] * self.primes[1]) ^ (ic[..., 2] * self.primes[2])
        f = self.table[(h & (self.rows - 1)) + self.offset]  # (n, L, 8, F)
        w = a[..., 0] * a[..., 1] * a[..., 2]
        emb = np.empty((n, self.out_dim), np.float32)
        emb[:, : self.LF] = np.einsum("nlc,nlcf->nlf", w, f).reshape(n, self.LF)
        emb[:, self.LF :] = xr * self.scale
        self._last = (f, a, da)
        return emb

    def input_grad(self, g_emb: np.ndarray) -> np.ndarray:
        """d(sdf)/d(point) from d(sdf)/d(emb) at the last call's points."""
        f, a, da = self._last
        n = g_emb.shape[0]
        gc = np.einsum("nlcf,nlf->nlc", f, g_emb[:, : self.LF].reshape(n, self.levels, self.features))
        dw = np.stack(
            (da[..., 0] * a[..., 1] * a[..., 2], a[..., 0] * da[..., 1] * a[..., 2], a[..., 0] * a[..., 1] * da[..., 2]), -1
        )
        return np.einsum("nlc,nlck->nk", gc, dw) + self.scale * g_emb[:, self.LF :]


def grid_memory_mb(levels: int, features: int, log2_table: int) -> float:
    """The table's size in MiB: the memory bound of the grid encoding."""
    return levels * features * 2**log2_table * 4 / 2**20
