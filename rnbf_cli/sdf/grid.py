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

import torch

_PRIMES = (1, 2654435761, 805459861)  # Instant-NGP's spatial hash
_CORNERS = torch.tensor([[(c >> 2) & 1, (c >> 1) & 1, c & 1] for c in range(8)], dtype=torch.long)  # (8, 3)


def level_cells(coarse: float, fine: float, levels: int) -> list[float]:
    """Cell sizes, geometric from `coarse` to `fine`."""
    if levels == 1:
        return [float(fine)]
    b = (coarse / fine) ** (1.0 / (levels - 1))
    return [float(coarse / b**i) for i in range(levels)]


class GridEncoding(torch.nn.Module):
    def __init__(self, levels: int, features: int, log2_table: int, coarse: float, fine: float, scale_input: float):
        super().__init__()
        self.levels, self.features, self.rows = levels, features, 2**log2_table
        self.scale = float(scale_input)
        self.register_buffer("inv_cell", torch.tensor([1.0 / c for c in level_cells(coarse, fine, levels)]))
        self.table = torch.nn.Parameter(torch.empty(levels, self.rows, features).uniform_(-1e-4, 1e-4))
        self.out_dim = levels * features + 3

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
    against 17 here (one thread of a 2-core AMD EPYC; BENCHMARKS.md, "The fast preset"). The
    table is read and written one feature at a time through 1-d index_select / index_add_ on its
    flat view, rows * F + f.
    """

    def __init__(self, enc: GridEncoding):
        self.enc = enc
        self.params = [enc.table]
        self.LF = enc.levels * enc.features
        self.E = enc.out_dim
        self.scale = enc.scale

    def _pieces(self, xr: torch.Tensor):
        """Flat table index of feature 0 per corner (8, L, n), w (8, L, n), dw (3, 8, L, n)."""
        enc = self.enc
        n, L = xr.shape[0], enc.levels
        inv = enc.inv_cell[:, None, None]
        u = xr.T[None, :, :] * inv  # (L, 3, n)
        i0 = torch.floor(u)
        t = u - i0
        s = t * t * (3 - 2 * t)
        ds = (6 * t * (1 - t)) * inv
        a, da = (1 - s, s), (-ds, ds)  # per corner bit: (L, 3, n)
        i = i0.long()
        hashed = [[(i[:, k] + b) * _PRIMES[k] for b in (0, 1)] for k in range(3)]  # [axis][bit] (L, n)
        offset = (torch.arange(L, device=xr.device) * enc.rows)[:, None]
        w = torch.empty(8, L, n, dtype=xr.dtype, device=xr.device)
        dw = torch.empty(3, 8, L, n, dtype=xr.dtype, device=xr.device)
        idx = torch.empty(8, L, n, dtype=torch.long, device=xr.device)
        for c in range(8):
            bx, by, bz = (c >> 2) & 1, (c >> 1) & 1, c & 1
            ax, ay, az = a[bx][:, 0], a[by][:, 1], a[bz][:, 2]
            ayz = ay * az
            torch.mul(ax, ayz, out=w[c])
            torch.mul(da[bx][:, 0], ayz, out=dw[0, c])
            torch.mul(da[by][:, 1], ax * az, out=dw[1, c])
            torch.mul(da[bz][:, 2], ax * ay, out=dw[2, c])
            row = torch.bitwise_and(hashed[0][bx] ^ hashed[1][by] ^ hashed[2][bz], enc.rows - 1).add_(offset)
            torch.mul(row, enc.features, out=idx[c])
        return idx, w, dw

    def embed(self, xr: torch.Tensor):
        """(emb (n, E), ctx for the other methods: the Jacobian is made there, when first asked
        for, so a value-only pass does without it)."""
        enc, n, F = self.enc, xr.shape[0], self.enc.features
        idx, w, dw = self._pieces(xr)
        flat = enc.table.detach().reshape(-1)
        f = torch.stack([flat.index_select(0, (idx + k).reshape(-1)).reshape(idx.shape) for k in range(F)])
        feat = w[0] * f[:, 0]  # (F, L, n), summed over the corners in place (no (F, 8, L, n) products)
        for c in range(1, 8):
            feat.addcmul_(w[c], f[:, c])
        emb = torch.empty(n, self.E, dtype=xr.dtype, device=xr.device)
        emb[:, :self.LF] = feat.permute(2, 1, 0).reshape(n, self.LF)
        emb[:, self.LF:] = xr * self.scale
        return emb, [idx, w, dw, f, None]

    @staticmethod
    def _jacobian(ctx) -> torch.Tensor:
        """d(features)/dx, (n, LF, 3), kept in ctx."""
        if ctx[4] is None:
            dw, f = ctx[2], ctx[3]
            J = dw[:, 0, None] * f[None, :, 0]  # (3, F, L, n)
            for c in range(1, 8):
                J.addcmul_(dw[:, c, None], f[None, :, c])
            n = f.shape[-1]
            ctx[4] = J.permute(3, 2, 1, 0).reshape(n, -1, 3)
        return ctx[4]

    def input_grad(self, ctx, g_emb: torch.Tensor) -> torch.Tensor:
        """d(sdf)/dx from d(sdf)/d(emb)."""
        J = self._jacobian(ctx)
        return torch.bmm(g_emb[:, None, :self.LF], J)[:, 0].add_(g_emb[:, self.LF:], alpha=self.scale)

    def grad_adjoint(self, ctx, grad_bar: torch.Tensor) -> torch.Tensor:
        """d(grad . grad_bar)/d(g_emb): (n, E)."""
        J = self._jacobian(ctx)
        out = torch.empty(grad_bar.shape[0], self.E, dtype=grad_bar.dtype, device=grad_bar.device)
        out[:, :self.LF] = torch.bmm(J, grad_bar[:, :, None])[:, :, 0]
        torch.mul(grad_bar, self.scale, out=out[:, self.LF:])
        return out

    def param_backward(self, ctx, emb_bar: torch.Tensor, g_emb: torch.Tensor, grad_bar: torch.Tensor,
                       acc: list[torch.Tensor]) -> None:
        """Add the table's gradient to acc[0]."""
        idx, w, dw = ctx[0], ctx[1], ctx[2]
        n, L, F = idx.shape[2], self.enc.levels, self.enc.features
        eb = emb_bar[:, :self.LF].T.reshape(L, F, n)
        ge = g_emb[:, :self.LF].T.reshape(L, F, n)
        dwg = (dw * grad_bar.T[:, None, None, :]).sum(0)  # (8, L, n)
        flat = acc[0].view(-1)
        for k in range(F):
            coef = torch.addcmul(w * eb[:, k], dwg, ge[:, k])  # (8, L, n)
            flat.index_add_(0, (idx + k).reshape(-1), coef.reshape(-1))


def grid_memory_mb(levels: int, features: int, log2_table: int) -> float:
    """The table's size in MiB: the memory bound of the grid encoding."""
    return levels * features * 2**log2_table * 4 / 2**20

