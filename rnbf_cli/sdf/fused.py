"""The fast path: SDF value and input gradient in one pass, with a hand-derived backward, run
over the batch in cache-sized row chunks with the loss inside the loop.

Why: the loss needs d(sdf)/dx, and the reference gets it with autograd.grad(create_graph=True),
whose double-backward graph is mostly elementwise work and bookkeeping. Here the forward pass
computes the value, then walks the layers back once for the input gradient; the backward pass
applies the chain rule to both results directly: six matmuls per hidden layer, the FLOP bound.
What is left is elementwise work, and on a CPU that is memory-bound: a 28,000 x 256 float32
tensor is 29 MB, so each elementwise pass streams from DRAM. `fused_loss` therefore runs the
forward pass, the loss and the backward pass on one chunk of rows at a time (the loss is a mean
of per-sample terms, so each chunk's share of it is local); each chunk's activations stay in
cache, and the weight gradients are summed over chunks. The result is the same loss and the same
parameter gradients, up to float summation order. On a CPU with several torch threads the
paper network's chunks go to one single-threaded worker per thread (`_chunk_workers`), and the
loss's derivatives come in closed form where the loss gives them (losses.total_loss_grads).

Notation (layer l = 0..L-1, c = the layer that takes the embedding again, K = hidden width):
  in_l = h_{l-1} (in_0 = emb; in_c = [h_{c-1}, emb]);  z_l = in_l W_l^T + b_l;  h_l = sp(z_l)
  s    = so (h_{L-1} . w + b)
  g_l  = ds/dh_l;  g_{L-1} = so w;  u_l = g_l * sp'(z_l);  ds/d(in_l) = u_l W_l
  grad = J_emb^T (ds/d(in_0) + ds/d(emb part of in_c))
Layer c's weight is used as two column blocks (h part, embedding part), so its input is never
concatenated. The encoding supplies emb, J_emb^T and its adjoint: sdf/embedding.PEFused for the
positional embedding, sdf/grid.GridFused for the feature grid (which also takes d/d(emb) into
its table's gradient).
"""

from __future__ import annotations

import functools
import os
from concurrent.futures import ThreadPoolExecutor

import torch

# Rows per chunk on a CPU (4 MB per 256-wide activation; the grid's model has its own, in
# sdf/grid.py); on a GPU the batch is one chunk. Each chunk runs a few dozen OpenMP regions, and
# with rnbf's short spin (GOMP_SPINCOUNT=1000, see D7) every region wakes a sleeping
# thread: 4096 rows halve those wake-ups against 2048 (paper preset 0.45 -> 0.40 s, float32
# 0.80 -> 0.72 s; see D11).
CPU_CHUNK = 4096


@functools.cache
def _cpu_has(check: str) -> bool:
    """A CPU feature from torch's own probe (torch.cpu's private checks; False where absent),
    asked once per process: every fused call decides its products by it."""
    fn = getattr(torch.cpu, check, None)
    return bool(fn()) if fn is not None else False


def bf16_operands(device: torch.device, width: int) -> bool:
    """Whether the fused passes cast their matmul operands to bfloat16 themselves.

    Why: `matmul_precision: medium` asks for bfloat16 products, and oneDNN gives them to float32
    matmuls only on AMX CPUs; on an AVX512-BF16 CPU without AMX (AMD Zen 4, Intel Cooper Lake)
    it still runs them in float32 (165 GFLOP/s on this project's 2-core Zen 4), while bfloat16
    operands run at 320-380. So there, under medium, the passes cast both operands and take the
    product back to float32: the operands are rounded as medium rounds them, and the result
    once more (8 bits, like its inputs). Only for the paper's wide layers: at the grid's 64
    columns a product is too short to pay for its casts."""
    return (
        device.type == "cpu"
        and width >= 128
        and torch.get_float32_matmul_precision() == "medium"
        and _cpu_has("_is_avx512_bf16_supported")
        and not _cpu_has("_is_amx_tile_supported")
    )


class Products:
    """The fused passes' matmuls, in float32 or on bfloat16 operands (`bf16_operands`).

    `lo` gives a tensor as the products take it (cast once, so an operand used twice, such as a
    layer's input in its forward product and in its weight gradient, is cast once). `mm`,
    `addmm` and `addmm_` give float32 either way; `raw` and `mul_lo` give what the next product
    or elementwise pass reads. On a CPU torch converts a bfloat16 input of a float32 elementwise
    op in a pass of its own, and a float32 result bound for a bfloat16 `out` too (a mixed add of
    1024 x 256: 60-75 us, against 30 for a conversion and 24 for a float32 add): these mixed ops
    cost what an explicit cast would, no more."""

    def __init__(self, bf16: bool):
        self.bf16 = bf16

    def lo(self, t: torch.Tensor) -> torch.Tensor:
        return t.to(torch.bfloat16) if self.bf16 and t.dtype != torch.bfloat16 else t

    def raw(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        """a b as the product comes (bfloat16 with bfloat16 operands), for an elementwise pass
        with a float32 tensor, which promotes it to float32."""
        return torch.mm(self.lo(a), self.lo(b))

    def mm(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        r = self.raw(a, b)
        return r.float() if self.bf16 else r

    def mul_lo(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        """a * b as the products take it (one pass; a may be overwritten): for a result that
        only feeds products."""
        if not self.bf16:
            return a.mul_(b)
        return torch.mul(a, b, out=torch.empty(a.shape, dtype=torch.bfloat16, device=a.device))

    def addmm(self, bias: torch.Tensor, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        """bias + a b, a new tensor."""
        if not self.bf16:
            return torch.addmm(bias, a, b)
        return torch.add(self.raw(a, b), bias)  # promotes to float32

    def addmm_(self, out: torch.Tensor, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        """out += a b, in place."""
        if not self.bf16:
            return out.addmm_(a, b)
        return out.add_(self.raw(a, b))


def _act(z: torch.Tensor, beta: float, relu: bool):
    """Softplus(beta) and its derivative sigmoid(beta z), in place of z: (h, sp').

    sp' = sigmoid(beta z), and softplus(z) = z - log(sigmoid(beta z)) / beta: five vectorised
    passes, against ~2x that for F.softplus plus a sigmoid here (log1p and expm1 are slow on
    this CPU). z is first clamped at -40 / beta, so every value (and every product downstream)
    stays a normal float: denormals cost ~10x on x86, and torch.set_flush_denormal reaches only
    the calling thread, not torch's OpenMP workers. Below the clamp the true h is under 1e-19 and
    sp' under 5e-18; the formula's own error is ~3e-8 in h, relative ~1e-6 in sp'.
    """
    if relu:
        d1 = (z > 0).to(z.dtype)
        return z.relu_(), d1
    zc = z.clamp_min_(-40.0 / beta)
    d1 = torch.mul(zc, beta).sigmoid_()
    h = zc.sub_(torch.log(d1), alpha=1.0 / beta)  # z's buffer becomes h
    return h, d1


class FusedNet:
    """The model's parameters as the fused passes use them (views, no copies; with bfloat16
    operands, the weights' bfloat16 copies for the products); the MLP's parameters first, then
    the encoding's (a grid's table; none for the embedding). `bf16` None: `bf16_operands` decides."""

    def __init__(self, model, bf16: bool | None = None):
        self.enc = model.embed.fused()  # the encoding's fused form (sdf/encoding.py)
        self.Ws = [lin.weight for lin in model.layers]
        self.bs = [lin.bias for lin in model.layers]
        self.w_out, self.b_out = model.out.weight, model.out.bias
        self.n_mlp = 2 * len(self.Ws) + 2
        self.params = [t for pair in zip(self.Ws, self.bs) for t in pair] + [self.w_out, self.b_out] + self.enc.params
        self.origin = model.origin
        arch = model.arch  # the one description of the network (sdf/architecture.py)
        self.so = arch.scale_output
        self.beta, self.relu = arch.beta, arch.relu
        self.L, self.K = arch.layers, arch.width
        self.c = arch.concat
        self.E = self.enc.E
        if bf16 is None:
            bf16 = bf16_operands(self.origin.device, self.K)
        self.P = Products(bf16)
        self.Wp = [self.P.lo(W.detach()) for W in self.Ws]  # the weights as the products take them
        # and transposed, for the products by W^T: with bfloat16 operands a copy, since oneDNN
        # runs x W^T 12-14 % faster from a row-major W^T than from W's transposed view (a 1024 x
        # 256 by 256 x 256 product on one Zen 4 core: 195 against 171 GFLOP/s); float32 keeps the view
        self.WpT = [W.T.contiguous() if self.P.bf16 else W.T for W in self.Wp]

    def w_in(self, l: int) -> torch.Tensor:
        """The block of W_l that multiplies the previous layer (all of it, except at layer c)."""
        return self.Wp[l][:, : self.K] if l == self.c else self.Wp[l]

    def w_emb(self) -> torch.Tensor:
        return self.Wp[self.c][:, self.K :]

    def w_in_t(self, l: int) -> torch.Tensor:
        """w_in(l) transposed."""
        return self.WpT[l][: self.K] if l == self.c else self.WpT[l]

    def w_emb_t(self) -> torch.Tensor:
        return self.WpT[self.c][self.K :]

    def _value(self, x: torch.Tensor, keep: bool):
        """(s (n,), emb, ctx, last hidden h, each layer's input, each layer's sp'), the lists
        empty unless `keep` (the value pass alone lets each layer's buffers go); emb and the
        inputs as the products take them (`Products.lo`)."""
        P = self.P
        emb, ctx = self.enc.embed(x - self.origin)
        emb_p = P.lo(emb)  # the embedding as the products take it (layer 0, layer c, backward)
        ins, d1s = [], []
        h = emb_p
        for l in range(self.L):
            h = P.lo(h)
            z = P.addmm(self.bs[l], h, self.w_in_t(l))
            if l == self.c:
                P.addmm_(z, emb_p, self.w_emb_t())
            if keep:
                ins.append(h)
            h, d1 = _act(z, self.beta, self.relu)
            if keep:
                d1s.append(d1)
        s = torch.mv(h, self.w_out[0]).add_(self.b_out[0]).mul_(self.so)
        return s, emb_p, ctx, h, ins, d1s

    def forward(self, x: torch.Tensor, keep: bool):
        """(s (n,), grad (n, 3), saved or None); `saved` is what `backward` needs."""
        P = self.P
        s, emb, ctx, h, ins, d1s = self._value(x, keep=True)
        # input gradient: walk back once; u_l = g_l * sp'(z_l)
        us = [None] * self.L
        g_emb = None
        u = d1s[-1] * (self.w_out[0] * self.so)
        for l in range(self.L - 1, -1, -1):
            u = us[l] = P.lo(u)
            if l == self.c:
                g_emb = P.mm(u, self.w_emb())
            if l == 0:
                g_emb = P.mm(u, self.Wp[0]) if g_emb is None else P.addmm_(g_emb, u, self.Wp[0])
            else:
                u = P.mul_lo(P.raw(u, self.w_in(l)), d1s[l - 1])
        grad = self.enc.input_grad(ctx, g_emb)
        return s, grad, ((emb, ctx, g_emb, h, ins, d1s, us) if keep else None)

    @torch.no_grad()
    def values(self, x: torch.Tensor, chunk: int) -> torch.Tensor:
        """SDF values only (n,), `chunk` rows at a time: the value half of `forward`, with each
        chunk's activations in cache (render and mesh queries need no gradient)."""
        out = torch.empty(x.shape[0], dtype=x.dtype, device=x.device)
        for i in range(0, x.shape[0], chunk):
            out[i : i + chunk] = self._value(x[i : i + chunk], keep=False)[0]
        return out

    def new_accumulators(self) -> list[torch.Tensor]:
        return [torch.zeros_like(p) for p in self.params]

    def backward(self, saved, s_bar: torch.Tensor, grad_bar: torch.Tensor, acc: list[torch.Tensor]) -> None:
        """Add d(s_bar . s + grad_bar . grad)/d(params) to `acc` (laid out as self.params)."""
        emb, ctx, g_emb, h_last, ins, d1s, us = saved  # emb, ins and us as the products take them
        K, L, c, beta, P = self.K, self.L, self.c, self.beta, self.P
        dW = acc[0 : 2 * L : 2]
        db = acc[1 : 2 * L : 2]
        dw_out, db_out = acc[self.n_mlp - 2], acc[self.n_mlp - 1]
        trainable = bool(self.enc.params)  # a grid: its table needs d/d(emb) too
        # -- the gradient path, in forward order: adjoint of the input-gradient walk ----------
        ge_bar = self.enc.grad_adjoint(ctx, grad_bar)  # d/d(g_emb)
        ge_p = P.lo(ge_bar)
        zbar = [None] * L  # the gradient path's share of d/dz_l
        g_bar = None  # d/dg_{l-1}, from layer l-1
        for l in range(L):
            u = us[l]
            if l == 0:
                u_bar = P.mm(ge_p, self.WpT[0])
                P.addmm_(dW[0], u.T, ge_p)
            else:
                g_bar = P.lo(g_bar)
                u_bar = P.mm(g_bar, self.w_in_t(l))
                P.addmm_(dW[l][:, :K], u.T, g_bar)
            if l == c:
                P.addmm_(u_bar, ge_p, self.w_emb_t())
                P.addmm_(dW[l][:, K:], u.T, ge_p)
            d1 = d1s[l]
            if not self.relu:  # d(sp')/dz = beta sp' (1 - sp'), and u = g sp'
                p = torch.mul(u_bar, u)
                zbar[l] = p.addcmul_(p, d1, value=-1.0).mul_(beta)
            g_bar = P.mul_lo(u_bar, d1) if l < L - 1 else u_bar.mul_(d1)  # the last one is summed below
        dw_out[0].add_(g_bar.sum(0), alpha=self.so)
        # -- the value path, in reverse order -----------------------------------------------
        dw_out[0].addmv_(h_last.T, s_bar, alpha=self.so)
        db_out.add_(s_bar.sum(), alpha=self.so)
        h_bar = torch.outer(s_bar * self.so, self.w_out[0])
        emb_bar = None
        for l in range(L - 1, -1, -1):
            zb = torch.mul(h_bar, d1s[l]) if zbar[l] is None else zbar[l].addcmul_(h_bar, d1s[l])
            db[l].add_(zb.sum(0))
            zb = P.lo(zb)
            if l == c:
                P.addmm_(dW[l][:, :K], zb.T, ins[l])
                P.addmm_(dW[l][:, K:], zb.T, emb)
                if trainable:
                    emb_bar = P.mm(zb, self.w_emb())
            else:
                P.addmm_(dW[l], zb.T, ins[l])
            if l > 0:
                h_bar = P.raw(zb, self.w_in(l))  # read as float32 by the next layer's pass
            elif trainable:  # the embedding's own gradient, only where it has parameters
                emb_bar = P.mm(zb, self.Wp[0]) if emb_bar is None else P.addmm_(emb_bar, zb, self.Wp[0])
        if trainable:
            self.enc.param_backward(ctx, emb_bar, g_emb, grad_bar, acc[self.n_mlp :])


class _FusedSDF(torch.autograd.Function):
    """(s, grad) as a differentiable function of the weights, the batch as one chunk."""

    @staticmethod
    def forward(ctx, x, net, *params):
        need = any(ctx.needs_input_grad[2:])
        s, grad, saved = net.forward(x, keep=need)
        ctx.net, ctx.saved = net, saved
        return s, grad

    @staticmethod
    def backward(ctx, s_bar, grad_bar):
        net = ctx.net
        ref = ctx.saved[2]  # g_emb: float32 whatever the products' operands
        n = ref.shape[0]
        s_bar = torch.zeros(n, dtype=ref.dtype, device=ref.device) if s_bar is None else s_bar.contiguous()
        grad_bar = torch.zeros(n, 3, dtype=ref.dtype, device=ref.device) if grad_bar is None else grad_bar.contiguous()
        acc = net.new_accumulators()
        net.backward(ctx.saved, s_bar, grad_bar, acc)
        ctx.saved = None
        return (None, None) + tuple(acc)


def fused_sdf_and_grad(model, x: torch.Tensor):
    """(sdf (N,), grad (N, 3)) through the fused pass; differentiable in the weights."""
    net = FusedNet(model)
    if not (torch.is_grad_enabled() and any(p.requires_grad for p in net.params)):
        s, grad, _ = net.forward(x, keep=False)
        return s, grad
    return _FusedSDF.apply(x, net, *net.params)


def _chunk_loss(loss, s, grad, inputs, n):
    """(per-sample loss, {term: mean}, d(sum / n)/ds, d(sum / n)/d(grad)) of one chunk: from
    `loss`'s closed-form derivatives where it has them, else by autograd."""
    loss_fn, loss_grads = loss
    if loss_grads is not None:
        per, terms, s_bar, grad_bar = loss_grads(s, grad, *inputs)
        return per, terms, s_bar.div_(n), grad_bar.div_(n)
    s = s.requires_grad_(True)
    grad = grad.requires_grad_(True)
    with torch.enable_grad():
        _, per, terms = loss_fn(s, grad, *inputs)
        s_bar, grad_bar = torch.autograd.grad(per.sum() / n, (s, grad), allow_unused=True, materialize_grads=True)
    return per.detach(), {k: v.detach() for k, v in terms.items()}, s_bar, grad_bar


def _loss_chunks(net, x, inputs, loss, spans, n):
    """The fused loss over the row spans `spans` of a batch of n: (weight gradients, loss sum,
    {term: share of its mean}), and each span's per-sample loss (a list, in span order)."""
    acc = net.new_accumulators()
    total = torch.zeros((), dtype=x.dtype, device=x.device)
    terms: dict[str, torch.Tensor] = {}
    pers = []
    for i, j in spans:
        s, grad, saved = net.forward(x[i:j], keep=True)
        per_c, terms_c, s_bar, grad_bar = _chunk_loss(loss, s, grad, tuple(t[i:j] for t in inputs), n)
        net.backward(saved, s_bar.contiguous(), grad_bar.contiguous(), acc)
        pers.append(per_c)
        total += per_c.sum()
        for k, v in terms_c.items():  # each term is a mean over the chunk
            terms[k] = terms.get(k, 0) + v * ((j - i) / n)
    return acc, total, terms, pers


# Rows per chunk when the chunks run on single-threaded workers (`_chunk_workers`): a 1024-row
# activation is 1 MB, so a chunk's buffers stay near its own core's 2 MB L2.
WORKER_CHUNK = 1024
_POOL: dict[tuple[int, int], ThreadPoolExecutor] = {}


def _chunk_workers(net, x: torch.Tensor) -> int:
    """How many threads share the fused loss's chunks: torch's thread count on a CPU, for the
    paper's embedding (a grid's table gradient would need one copy per worker), else 1.

    Why: the chunks are independent but for the weight gradients they add to, and each of a
    chunk's ~150 passes is short (30-700 us). Split across torch's OpenMP team, every pass is a
    parallel region whose threads meet at a barrier and, with rnbf's short spin, sleep and wake
    between passes. Run instead as one chunk per thread, each thread single-threaded, there are
    no barriers, and a chunk's buffers stay in that core's cache. Each worker sums its own
    chunks' gradients (chunk w, w + T, ...), and the sums are added in worker order: the same
    result for the same thread count, as before."""
    if x.device.type != "cpu" or net.enc.params:
        return 1
    return max(1, torch.get_num_threads())


def _on_workers(workers: int, fn, parts):
    """fn(part) for each part, one part per single-threaded worker thread; results in order.

    torch's ops let go of the GIL while they compute, so the workers run at once. Each sets its
    own thread's OpenMP team to 1 (that also changes torch's default for threads made later,
    so the caller's count is put back after)."""
    key = (os.getpid(), workers)  # a forked child has the dict but not the threads: its own pool
    pool = _POOL.get(key)
    if pool is None:
        pool = _POOL[key] = ThreadPoolExecutor(workers, thread_name_prefix="rnbf-chunks")
    threads = torch.get_num_threads()

    def run(part):
        torch.set_num_threads(1)
        with torch.no_grad():  # grad mode is per thread: the fused passes build no graph
            return fn(part)

    try:
        return [f.result() for f in [pool.submit(run, p) for p in parts]]
    finally:
        torch.set_num_threads(threads)


class _FusedLoss(torch.autograd.Function):
    """The mean loss over the batch, computed chunk by chunk; the weight gradients are computed
    in the forward pass already and only scaled by the incoming gradient in backward."""

    @staticmethod
    def forward(ctx, x, inputs, loss, chunk, info, net, *params):
        n = x.shape[0]
        workers = _chunk_workers(net, x)
        if workers == 1:
            spans = [(i, min(i + chunk, n)) for i in range(0, n, chunk)]
            acc, total, terms, pers = _loss_chunks(net, x, inputs, loss, spans, n)
        else:
            # as many chunks of about WORKER_CHUNK rows as make a multiple of the workers, so
            # that each worker gets the same number of rows (to one)
            count = -(-n // WORKER_CHUNK)
            count = -(-count // workers) * workers
            bounds = [n * k // count for k in range(count + 1)]
            spans = [(i, j) for i, j in zip(bounds[:-1], bounds[1:]) if j > i]
            parts = [spans[w::workers] for w in range(workers)]
            res = _on_workers(workers, lambda sp: _loss_chunks(net, x, inputs, loss, sp, n), parts)
            acc, total, terms, _ = res[0]
            for other, t_other, terms_other, _ in res[1:]:
                for a, b in zip(acc, other):
                    a.add_(b)
                total = total + t_other
                for k, v in terms_other.items():
                    terms[k] = terms.get(k, 0) + v
            pers = [None] * len(spans)
            for w, r in enumerate(res):
                pers[w::workers] = r[3]
        info["per"], info["terms"] = (torch.cat(pers) if pers else x.new_empty(0)), terms
        ctx.acc = acc
        return total / n

    @staticmethod
    def backward(ctx, loss_bar):
        acc, ctx.acc = ctx.acc, None
        return (None,) * 6 + tuple(a.mul_(loss_bar) for a in acc)


def fused_values(model, x: torch.Tensor) -> torch.Tensor:
    """SDF values (N,) through the fused value pass, in CPU-sized chunks (one chunk on a GPU)."""
    net = FusedNet(model)
    if x.shape[0] == 0:
        return x.new_zeros(0)
    if x.device.type != "cpu":
        return net.values(x, max(1, x.shape[0]))
    return torch.cat(_parts(lambda p: net.values(p, CPU_CHUNK), x))


def fused_query(model, x: torch.Tensor, gpu_chunk: int = 65536) -> tuple[torch.Tensor, torch.Tensor]:
    """(sdf (N,), grad (N, 3)) of many points, without a graph (eval, slices, the simulator)."""
    net = FusedNet(model)
    if x.shape[0] == 0:
        return x.new_zeros(0), x.new_zeros(0, 3)
    if x.device.type != "cpu":
        out = [net.forward(x[i : i + gpu_chunk], keep=False)[:2] for i in range(0, x.shape[0], gpu_chunk)]
    else:
        out = _parts(lambda p: net.forward(p, keep=False)[:2], x)
    return torch.cat([o[0] for o in out]), torch.cat([o[1] for o in out])


def _parts(fn, x: torch.Tensor) -> list:
    """fn on row chunks of x (at most CPU_CHUNK rows, at least 256, one a thread at most), in
    order: on rnbf's single-threaded workers when torch has two or more threads (a query's short
    passes gain from them as the loss's do, D11), else in turn. A row's answer does not depend on
    the chunk it is in, so the result is the same at any thread count (tests/test_model.py)."""
    threads = torch.get_num_threads()
    parts = list(torch.split(x, max(256, min(CPU_CHUNK, -(-x.shape[0] // threads)))))
    if threads >= 2 and len(parts) >= 2:
        return _on_workers(threads, fn, parts)
    with torch.no_grad():
        return [fn(p) for p in parts]


def fused_loss(model, x: torch.Tensor, inputs: tuple[torch.Tensor, ...], loss_fn, chunk: int | None = None, loss_grads=None):
    """(mean loss, per-sample loss, {term: mean}) with `loss_fn(s, grad, *inputs)` as in
    losses.total_loss; `loss.backward()` fills the weights' .grad as the reference would.
    `loss_grads(s, grad, *inputs)`, where given, is the same loss with its derivatives in closed
    form, as losses.total_loss_grads: (per-sample loss, {term: mean}, d/ds, d/d(grad))."""
    net = FusedNet(model)
    if chunk is None:  # the encoding's CPU chunk (the grid's model takes larger ones); a GPU's batch is one
        chunk = net.enc.loss_chunk() if x.device.type == "cpu" else max(1, x.shape[0])
    info: dict = {}
    loss = _FusedLoss.apply(x, tuple(t.contiguous() for t in inputs), (loss_fn, loss_grads), int(chunk), info, net, *net.params)
    return loss, info["per"], info["terms"]
