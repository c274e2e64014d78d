"""One description of the RNBF network, which its three implementations follow: the autograd
model (model.py), the fused training pass (fused.py) and the controller's numpy query (query.py).

    embedding (297-d) -> L hidden layers of width K, each Linear then the activation; the layer
    `concat` takes [previous layer, embedding] -> Linear(K, 1) times `scale_output`

Changing the network (sizes, where the embedding re-enters, the activation) is an edit here and
in ModelConfig; the three passes read it from this object and tests compare them.
"""

from __future__ import annotations

from dataclasses import dataclass

from rnbf_cli.config import ModelConfig


@dataclass(frozen=True)
class Architecture:
    embed_dim: int  # width of the positional embedding
    width: int  # K: every hidden layer's output width
    layers: int  # L: hidden layers
    concat: int  # the hidden layer that takes the embedding again; -1 for none (0 takes it anyway)
    activation: str  # softplus | relu
    beta: float  # Softplus sharpness
    scale_output: float  # the output layer's value times this

    @classmethod
    def from_config(cls, cfg: ModelConfig, embed_dim: int) -> "Architecture":
        return cls(
            embed_dim,
            cfg.hidden_dim,
            cfg.hidden_layers,
            cfg.concat_layer if cfg.concat_layer > 0 else -1,
            cfg.activation,
            float(cfg.softplus_beta),
            float(cfg.scale_output),
        )

    @property
    def relu(self) -> bool:
        return self.activation == "relu"

    def takes_embedding(self, layer: int) -> bool:
        """Whether hidden layer `layer` gets the embedding concatenated after the previous output."""
        return layer == self.concat

    def input_dims(self) -> list[int]:
        """Input width of each hidden layer: the embedding, then K (plus the embedding at `concat`)."""
        dims = [self.embed_dim] + [self.width] * (self.layers - 1)
        if self.concat > 0:
            dims[self.concat] += self.embed_dim
        return dims
