"""The RNBF MLP: encoding (the paper's positional embedding, or a feature grid) -> hidden
Softplus(beta) layers (encoding concatenated again at one layer) -> linear output times
scale_output.

Two ways to get the SDF gradient the losses and the controller need:
- `reference`: plain autograd, torch.autograd.grad(..., create_graph=True); the loss then
  back-propagates through a double-backward graph. Kept as the correctness baseline and the
  benchmark's denominator.
- `fast`: one fused pass computes the value and the input gradient, and a hand-derived
  backward applies the chain rule to both (sdf/fused.py): about six matmuls per layer.
Both compute the same function, value and gradient (see tests/test_model.py).
"""

from __future__ import annotations

from contextlib import contextmanager

import numpy as np
import torch
import torch.nn.functional as F

from rnbf_cli.config import ModelConfig
from rnbf_cli.sdf.architecture import Architecture
from rnbf_cli.sdf.encoding import make_encoding

_warmed_up = False


def warm_up_math_kernels() -> None:
    """Run the vectorised math kernels the model uses once, on throwaway data, once per process.

    Why: measured on this project's 2-core CPU with torch 2.13, the first torch.sin of a process
    on the embedding's arguments returned values off by up to 2e-4 in about 1 process in 10,
    while the second call, and every call with one thread, were exact. The first training
    step then differed between runs with the same seed. Running the kernels once first makes
    every call, the first included, the same in every process.
    """
    global _warmed_up
    if _warmed_up:
        return
    t = torch.linspace(-30.0, 30.0, 1 << 16)
    # the ones the embedding, both model paths and the losses use
    for fn in (
        torch.sin,
        torch.cos,
        torch.exp,
        torch.sigmoid,
        lambda v: torch.log(v.abs() + 1.0),
        lambda v: F.softplus(v, beta=100.0),
    ):
        fn(t)
    _warmed_up = True


_TINY, _SMALL = np.float32(1e-30), np.float32(1e-9)


@contextmanager
def denormals_flushed():
    """Denormal floats flushed to zero on this thread while the block runs, then the caller's mode
    again. Why: Softplus(beta) makes many, and on x86 CPUs each costs 3-12x a normal float's
    time; results change only at the 1e-38 level. torch can set the mode but not report it, so it
    is read from a product (the mode is the CPU's, for numpy too): 1e-30 x 1e-9 is a denormal
    float32, zero when flushed. 0.2 us, where torch's own product would take 5 (a query's few points)."""
    flushing = float(_TINY * _SMALL) == 0.0
    torch.set_flush_denormal(True)
    try:
        yield
    finally:
        if not flushing:
            torch.set_flush_denormal(False)


class SDFModel(torch.nn.Module):
    def __init__(self, cfg: ModelConfig, seed: int | None = None):
        """With a seed, the initial weights are drawn from it and torch's global generator is left
        as it was; without one, from the global generator, as torch's own modules do."""
        super().__init__()
        warm_up_math_kernels()
        if seed is None:
            self._build(cfg)
            return
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            self._build(cfg)

    def _build(self, cfg: ModelConfig) -> None:
        self.cfg = cfg
        self.embed = make_encoding(cfg)
        self.arch = arch = Architecture.from_config(cfg, self.embed.out_dim)  # what all three passes follow
        self.layers = torch.nn.ModuleList(torch.nn.Linear(d, arch.width) for d in arch.input_dims())
        self.out = torch.nn.Linear(arch.width, 1)
        # World-frame origin subtracted before embedding: set from the first frame's points,
        # never from ground truth.
        self.register_buffer("origin", torch.zeros(3))
        for lin in list(self.layers) + [self.out]:
            torch.nn.init.xavier_normal_(lin.weight)
            torch.nn.init.zeros_(lin.bias)

    def _act(self, z):
        return F.relu(z) if self.arch.relu else F.softplus(z, beta=self.arch.beta)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """SDF values (N,) at world points x (N, 3)."""
        emb = self.embed(x - self.origin)
        h = emb
        for i, lin in enumerate(self.layers):
            if self.arch.takes_embedding(i):
                h = torch.cat([h, emb], dim=-1)
            h = self._act(lin(h))
        return self.out(h)[:, 0] * self.arch.scale_output

    def values(self, x: torch.Tensor) -> torch.Tensor:
        """SDF values (N,) without a graph, through the fused value pass (sdf/fused.py): the same
        function as `forward`, ~1.8x faster on a CPU (the keyframe test's render, mesh queries)."""
        from rnbf_cli.sdf.fused import fused_values

        return fused_values(self, x)

    def sdf_and_grad_reference(self, x: torch.Tensor, create_graph: bool = True):
        """Plain autograd: value and d(sdf)/dx, with a graph for the loss when asked."""
        with torch.enable_grad():
            x = x.detach().requires_grad_(True)
            s = self.forward(x)
            (g,) = torch.autograd.grad(s.sum(), x, create_graph=create_graph)
        return s, g

    def sdf_and_grad_fast(self, x: torch.Tensor):
        """The fused pass with a hand-derived backward (sdf/fused.py): same function, faster."""
        from rnbf_cli.sdf.fused import fused_sdf_and_grad

        return fused_sdf_and_grad(self, x)

    def sdf_and_grad(self, x: torch.Tensor, fast: bool = True):
        return self.sdf_and_grad_fast(x) if fast else self.sdf_and_grad_reference(x)
