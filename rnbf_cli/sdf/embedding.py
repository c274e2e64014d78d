"""iSDF's positional embedding: project on 21 icosahedron directions, then sin/cos octaves.

Size 2 * 21 * (n + 1) + 3: 297 dims for n = 6. The fast path (sdf/fused.py) applies the
embedding's Jacobian analytically; this module is the reference.
"""

from __future__ import annotations

import math

import torch


def icosahedron_directions() -> torch.Tensor:
    """The 21 directions of an icosahedron subdivided once (vertices and edge midpoints),
    one of each antipodal pair, as in Mip-NeRF 360's basis. (21, 3) float64 unit rows."""
    p = (1 + math.sqrt(5)) / 2
    verts = torch.tensor([[-1, p, 0], [1, p, 0], [-1, -p, 0], [1, -p, 0], [0, -1, p], [0, 1, p],
                          [0, -1, -p], [0, 1, -p], [p, 0, -1], [p, 0, 1], [-p, 0, -1], [-p, 0, 1]],
                         dtype=torch.float64)
    verts = verts / verts.norm(dim=1, keepdim=True)
    d = torch.cdist(verts, verts)
    edge = d[d > 1e-6].min()
    mids = [(verts[i] + verts[j]) / 2 for i in range(12) for j in range(i + 1, 12)
            if abs(d[i, j] - edge) < 1e-6]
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

