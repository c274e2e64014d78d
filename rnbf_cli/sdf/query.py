"""The controller's query path: SDF and gradient at one point or a small batch, fast.

At these sizes torch's per-operation overhead dominates, so the network is evaluated with numpy
on weights copied once (`refresh()` after training steps), into buffers allocated once per batch
size: a call allocates nothing but its outputs. The same function as sdf/fused.py's forward
(tests/test_model.py compares them), written with numpy's primitives.
"""

from __future__ import annotations

import numpy as np
import torch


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
            self.dirs = f32(m.embed.dirs)  # (3, 21)
            self.freqs = f32(m.embed.freqs)
        self.scale = np.float32(m.embed.scale)
        self.arch = m.arch  # the one description of the network (sdf/architecture.py)
        self.beta = np.float32(m.arch.beta)
        self._buffers.clear()

    def _buf(self, n: int) -> dict:
        b = self._buffers.get(n)
        if b is None:
            F21 = len(self.freqs) * self.dirs.shape[1]
            K = self.Ws[0].shape[0]
            E = 2 * F21 + 3
            b = {
                "arg": np.empty((n, len(self.freqs), self.dirs.shape[1]), np.float32),
                "emb": np.empty((n, E), np.float32),
                "cat": np.empty((n, K + E), np.float32),
                "z": [np.empty((n, K), np.float32) for _ in self.Ws],
                "e": np.empty((n, K), np.float32),
                "d1": [np.empty((n, K), np.float32) for _ in self.Ws],
                "h": np.empty((n, K), np.float32),
                "u": np.empty((n, K), np.float32),
                "gin": np.empty((n, K + E), np.float32),
                "sn": np.empty((n, F21), np.float32),
                "cs": np.empty((n, F21), np.float32),
                "q": np.empty((n, F21), np.float32),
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
        xs = (p - self.origin) * self.scale
        sdf = self._forward(xs, b)
        grad = self._input_gradient(b)
        return sdf.astype(np.float32, copy=False), grad.astype(np.float32, copy=False)

    def _forward(self, xs: np.ndarray, b: dict) -> np.ndarray:
        """The value; keeps each layer's activation derivative in b["d1"] for the gradient."""
        n, K, F21 = xs.shape[0], self.Ws[0].shape[0], b["sn"].shape[1]
        np.multiply((xs @ self.dirs)[:, None, :], self.freqs[None, :, None], out=b["arg"])
        arg = b["arg"].reshape(n, F21)
        np.sin(arg, out=b["sn"])
        np.cos(arg, out=b["cs"])
        emb = b["emb"]
        emb[:, :F21], emb[:, F21 : 2 * F21], emb[:, 2 * F21 :] = b["sn"], b["cs"], xs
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

    def _input_gradient(self, b: dict) -> np.ndarray:
        """d(sdf)/d(point): the layers walked back once, then through the embedding."""
        n, K, F21 = b["emb"].shape[0], self.Ws[0].shape[0], b["sn"].shape[1]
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
        g_emb = g if g_emb is None else g_emb + g
        q = b["q"]
        np.multiply(g_emb[:, :F21], b["cs"], out=q)
        q -= g_emb[:, F21 : 2 * F21] * b["sn"]
        qf = (q.reshape(n, len(self.freqs), -1) * self.freqs[None, :, None]).sum(1)
        return self.scale * (qf @ self.dirs.T + g_emb[:, 2 * F21 :])
