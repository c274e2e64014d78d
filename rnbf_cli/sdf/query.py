"""The controller's query path: SDF and gradient at one point or a small batch, fast.

At these sizes torch's per-operation overhead dominates, so the network is evaluated with numpy
on weights copied once (`refresh()` after training steps), into buffers allocated once per batch
size. The encoding's own numpy form (`numpy_form()`: sdf/embedding.py, sdf/grid.py) embeds the
points and turns the embedding's gradient into the point's. The same function as sdf/fused.py's
forward (tests/test_model.py compares them), written with numpy's primitives.
"""

from __future__ import annotations

import numpy as np
import torch

# Up to this many points the numpy path is the faster: on a 2-core AMD EPYC (Zen 5) it crosses
# torch's fused pass near 24 points on the paper's network, near 100 on the fast preset's.
SMALL = 24


class SmallBatchQuery:
    def __init__(self, model, max_batch: int = 4096):
        self.model = model
        self.max_batch = max_batch
        self._buffers: dict[int, dict] = {}
        self.refresh()

    def refresh(self) -> None:
        """Copy the current weights (call after the model was trained further)."""
        m = self.model
        with torch.no_grad():
            f32 = lambda t: t.detach().cpu().numpy().astype(np.float32, copy=True)  # noqa: E731
            self.Ws = [f32(l.weight) for l in m.layers]
            self.WsT = [np.ascontiguousarray(W.T) for W in self.Ws]
            self.bs = [f32(l.bias) for l in m.layers]
            self.w_out = f32(m.out.weight)[0] * np.float32(m.arch.scale_output)
            self.b_out = np.float32(f32(m.out.bias)[0] * m.arch.scale_output)
            self.origin = f32(m.origin)
            self.encoding = m.embed.numpy_form()
        self.arch = m.arch  # the one description of the network (sdf/architecture.py)
        self.beta = np.float32(m.arch.beta)
        self._buffers.clear()

    def _buf(self, n: int) -> dict:
        b = self._buffers.get(n)
        if b is None:
            K, E = self.Ws[0].shape[0], self.encoding.out_dim
            b = {
                "cat": np.empty((n, K + E), np.float32),
                "z": [np.empty((n, K), np.float32) for _ in self.Ws],
                "e": np.empty((n, K), np.float32),
                "d1": [np.empty((n, K), np.float32) for _ in self.Ws],
                "h": np.empty((n, K), np.float32),
                "u": np.empty((n, K), np.float32),
            }
            self._buffers[n] = b
        return b

    def __call__(self, points) -> tuple[np.ndarray, np.ndarray]:
        p = np.asarray(points, np.float32).reshape(-1, 3)
        n = p.shape[0]
        if n > self.max_batch:
            out = [self(p[i : i + self.max_batch]) for i in range(0, n, self.max_batch)]
            return np.concatenate([o[0] for o in out]), np.concatenate([o[1] for o in out])
        b = self._buf(n)
        emb = self.encoding.embed(p - self.origin)
        sdf = self._forward(emb, b)
        grad = self.encoding.input_grad(self._embedding_gradient(n, b))
        return sdf.astype(np.float32, copy=False), grad.astype(np.float32, copy=False)

    def _forward(self, emb: np.ndarray, b: dict) -> np.ndarray:
        """The value; keeps each layer's activation derivative in b["d1"] for the gradient."""
        K = self.Ws[0].shape[0]
        h = emb
        for layer, (WT, bias) in enumerate(zip(self.WsT, self.bs)):
            if self.arch.takes_embedding(layer):
                cat = b["cat"]
                cat[:, :K], cat[:, K:] = h, emb
                h = cat
            z = np.matmul(h, WT, out=b["z"][layer])
            z += bias
            h = self._activate(z, b["d1"][layer], b)
        return h @ self.w_out + self.b_out

    def _activate(self, z: np.ndarray, d1: np.ndarray, b: dict) -> np.ndarray:
        """The architecture's activation of z into b["h"], its derivative into d1."""
        if self.arch.relu:
            np.greater(z, 0, out=d1)
            return np.maximum(z, 0, out=b["h"])
        e = b["e"]
        np.abs(z, out=e)
        e *= -self.beta
        np.maximum(e, -40.0, out=e)
        np.exp(e, out=e)
        np.add(e, 1.0, out=d1)
        np.reciprocal(d1, out=d1)  # 1 / (1 + e)
        hh = b["h"]
        np.log1p(e, out=hh)
        hh /= self.beta
        hh += np.maximum(z, 0)
        neg = z < 0
        d1[neg] *= e[neg]  # sigmoid(beta z) for z < 0 is e / (1 + e)
        return hh

    def _embedding_gradient(self, n: int, b: dict) -> np.ndarray:
        """d(sdf)/d(emb): the layers walked back once, the embedding's share at every layer that takes it."""
        K = self.Ws[0].shape[0]
        g = np.broadcast_to(self.w_out, (n, K))
        g_emb = None
        for layer in range(len(self.Ws) - 1, -1, -1):
            u = np.multiply(g, b["d1"][layer], out=b["u"])
            gin = u @ self.Ws[layer]
            if self.arch.takes_embedding(layer):
                g, ge = gin[:, :K], gin[:, K:]
                g_emb = ge if g_emb is None else g_emb + ge
            else:
                g = gin
        return g if g_emb is None else g_emb + g
