"""The input encodings, and the one place that chooses between them by the config's name.

An encoding is a torch module with
- `out_dim` and `forward(x)`: the reference encoding of origin-relative points (autograd's);
- `fused()`: its form for the fused passes (sdf/fused.py): `embed`, `input_grad`,
  `grad_adjoint`, `param_backward`, `loss_chunk` and `params`, the parameters it trains itself
  (none for the embedding, the table for the grid);
- `numpy_form()`: its form for sdf/query.py's numpy path, the controller's few points: `embed` and `input_grad`.
Code elsewhere asks these, never which encoding it holds.
"""

from __future__ import annotations

import torch

from rnbf_cli.config import ModelConfig
from rnbf_cli.sdf.embedding import PositionalEmbedding
from rnbf_cli.sdf.grid import GridEncoding

ENCODINGS = {"pe": PositionalEmbedding, "grid": GridEncoding}  # model.encoding's choices


def make_encoding(cfg: ModelConfig) -> torch.nn.Module:
    """The input encoding the config names: the paper's embedding or the feature grid."""
    return ENCODINGS[cfg.encoding].from_config(cfg)
