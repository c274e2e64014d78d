"""The fast path: SDF value and input gradient in one pass, with a hand-derived backward.

Why: the loss needs d(sdf)/dx, and the reference gets it with autograd.grad(create_graph=True),
whose double-backward graph is mostly elementwise work and bookkeeping. Here the forward pass
computes the value, then walks the layers back once for the input gradient; the backward pass
applies the chain rule to both results directly. Per hidden layer that is about six matmuls of
the batch, which is the FLOP bound, and a handful of fused-by-hand elementwise passes.

Notation (layer l = 0..L-1, c = the layer that takes the embedding again):
  in_l = h_{l-1} (in_0 = emb; in_c = [h_{c-1}, emb]);  z_l = in_l W_l^T + b_l;  h_l = sp(z_l)
  s    = so (h_{L-1} . w + b)
  g_l  = ds/dh_l;  g_{L-1} = so w;  u_l = g_l * sp'(z_l);  ds/d(in_l) = u_l W_l
  grad = J_emb^T (ds/d(in_0) + ds/d(emb part of in_c))
"""

from __future__ import annotations

import torch


def _act(z: torch.Tensor, beta: float, relu: bool):
    """Softplus(beta) and its derivative sigmoid(beta z): (h, sp').

    Built from cheap vectorised primitives: F.softplus costs ~4x exp + log1p here, and sigmoid
    ~3x tanh. softplus(z) = relu(z) + log1p(exp(-beta |z|)) / beta, and
    sigmoid(x) = (1 + tanh(x / 2)) / 2. The exponent is clamped at -40, which keeps every value
    (and every product of them downstream) a normal float: denormals cost ~10x on x86 CPUs, and
    torch.set_flush_denormal reaches only the calling thread, not torch's OpenMP workers. The
    clamp changes h by less than 1e-19.
    """
    if relu:
        return torch.relu(z), (z > 0).to(z.dtype)
    e = torch.abs(z).mul_(-beta).clamp_min_(-40.0).exp_()
    h = e.log1p_().div_(beta).add_(torch.relu(z))  # reuses e's buffer
    d1 = torch.mul(z, 0.5 * beta).tanh_().mul_(0.5).add_(0.5)
    return h, d1


class _FusedSDF(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x, origin, dirs, freqs, scale, so, beta, relu, concat, need_backward, *params):
        Ws, bs = params[0:-2:2], params[1:-2:2]
        w_out, b_out = params[-2], params[-1]
        n = x.shape[0]
        xs = (x - origin) * scale
        arg = ((xs @ dirs)[:, None, :] * freqs[None, :, None]).reshape(n, -1)
        sn, cs = torch.sin(arg), torch.cos(arg)
        emb = torch.cat([sn, cs, xs], dim=1)
        ins, d1s = [], []
        h = emb
        for l, (W, b) in enumerate(zip(Ws, bs)):
            inp = torch.cat([h, emb], dim=1) if (l == concat and l > 0) else h
            z = torch.addmm(b, inp, W.T)
            h, d1 = _act(z, beta, relu)
            ins.append(inp)
            d1s.append(d1)
        s = (h @ w_out[0] + b_out[0]) * so
        # input gradient: walk back once
        K = Ws[0].shape[0]
        g = (w_out[0] * so).expand(n, K)
        gs, us = [None] * len(Ws), [None] * len(Ws)
        g_emb = None
        for l in range(len(Ws) - 1, -1, -1):
            gs[l] = g
            u = g * d1s[l]
            us[l] = u
            gin = u @ Ws[l]
            if l == concat and l > 0:
                g, ge = gin[:, :K], gin[:, K:]
                g_emb = ge if g_emb is None else g_emb + ge
            else:
                g = gin
        g_emb = g if g_emb is None else g_emb + g  # layer 0's input is the embedding
        F21 = sn.shape[1]
        g_sin, g_cos, g_raw = g_emb[:, :F21], g_emb[:, F21:2 * F21], g_emb[:, 2 * F21:]
        q = (g_sin * cs - g_cos * sn).reshape(n, -1, dirs.shape[1])
        qf = (q * freqs[None, :, None]).sum(1)
        grad = scale * (qf @ dirs.T + g_raw)
        if need_backward:
            ctx.save_for_backward(sn, cs, freqs, dirs, h, *ins, *d1s, *gs, *us, *params)
            ctx.meta = (scale, so, beta, relu, concat, len(Ws))
        return s, grad

    @staticmethod
    def backward(ctx, s_bar, grad_bar):
        scale, so, beta, relu, concat, L = ctx.meta
        saved = ctx.saved_tensors
        sn, cs, freqs, dirs, h_last = saved[:5]
        ins = saved[5:5 + L]
        d1s = saved[5 + L:5 + 2 * L]
        gs = saved[5 + 2 * L:5 + 3 * L]
        us = saved[5 + 3 * L:5 + 4 * L]
        params = saved[5 + 4 * L:]
        Ws = params[0:-2:2]
        w_out = params[-2]
        n = sn.shape[0]
        K = Ws[0].shape[0]
        dW = [None] * L
        zbar = [None] * L
        if grad_bar is None:
            grad_bar = torch.zeros(n, 3, dtype=sn.dtype, device=sn.device)
        if s_bar is None:
            s_bar = torch.zeros(n, dtype=sn.dtype, device=sn.device)
        # -- the gradient path, in forward order --------------------------------------------
        qf_bar = scale * (grad_bar @ dirs)  # (n, 21)
        q_bar = (qf_bar[:, None, :] * freqs[None, :, None]).reshape(n, -1)
        ge_bar = torch.cat([q_bar * cs, -q_bar * sn, scale * grad_bar], dim=1)  # d/d(g_emb)
        gin_bar = ge_bar
        for l in range(L):
            u_bar = gin_bar @ Ws[l].T
            dW[l] = us[l].T @ gin_bar
            d1 = d1s[l]
            g_bar = u_bar * d1
            if relu:
                zbar[l] = None
            else:  # d(sp')/dz = beta sp' (1 - sp'):  zbar = u_bar * g * beta * (d1 - d1^2)
                t = torch.addcmul(d1, d1, d1, value=-1.0)
                zbar[l] = t.mul_(u_bar).mul_(gs[l]).mul_(beta)
            if l + 1 < L:
                gin_bar = torch.cat([g_bar, ge_bar], dim=1) if (l + 1 == concat) else g_bar
        dw_out = so * g_bar.sum(0)
        # -- the value path, in reverse order -------------------------------------------------
        dw_out = dw_out + so * (s_bar @ h_last)
        db_out = so * s_bar.sum()
        h_bar = (so * s_bar)[:, None] * w_out[0][None, :]
        dbs = [None] * L
        for l in range(L - 1, -1, -1):
            zb = h_bar * d1s[l] if zbar[l] is None else zbar[l].addcmul_(h_bar, d1s[l])
            dW[l] = dW[l] + zb.T @ ins[l]
            dbs[l] = zb.sum(0)
            if l > 0:  # the embedding part of the concat layer's input needs no gradient
                h_bar = zb @ (Ws[l][:, :K] if l == concat else Ws[l])
        grads = []
        for l in range(L):
            grads += [dW[l], dbs[l]]
        grads += [dw_out[None, :], db_out.reshape(1)]
        return (None,) * 10 + tuple(grads)


def fused_sdf_and_grad(model, x: torch.Tensor):
    """(sdf (N,), grad (N, 3)) through the fused Function; differentiable in the weights."""
    params = []
    for lin in model.layers:
        params += [lin.weight, lin.bias]
    params += [model.out.weight, model.out.bias]
    need = torch.is_grad_enabled() and any(p.requires_grad for p in params)
    emb = model.embed
    return _FusedSDF.apply(x, model.origin, emb.dirs, emb.freqs, float(emb.scale), float(model.scale_output),
                           float(model.beta), bool(model.relu), int(model.cfg.concat_layer), need, *params)
