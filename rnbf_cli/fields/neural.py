"""A trained SDF model (a run's final model or one of its snapshots) as a DistanceField."""

from __future__ import annotations

import numpy as np
import torch

from rnbf_cli.sdf.model import denormals_flushed
from rnbf_cli.sdf.query import SMALL, SmallBatchQuery


class NeuralField:
    def __init__(self, model, time: float | None = None, label: str = "final"):
        self.model = model.eval()
        self.time = time
        self.label = label
        self._small = None

    def query(self, points, chunk: int = 65536):
        """SDF and gradient; a controller's few points go through the small-batch path."""
        with denormals_flushed():
            return self._query(np.asarray(points, np.float32).reshape(-1, 3), chunk)

    def _query(self, pts: np.ndarray, chunk: int):
        if len(pts) <= SMALL and next(self.model.parameters()).device.type == "cpu":
            if self._small is None:  # the weights of a loaded run never change: copy them once
                self._small = SmallBatchQuery(self.model)
            return self._small(pts)
        from rnbf_cli.sdf.online import query_model

        return query_model(self.model, pts, chunk)

    @torch.no_grad()
    def sdf(self, points, chunk: int = 131072) -> np.ndarray:
        """Values only (the fused value pass): what marching cubes needs, 4x cheaper than with gradients."""
        dev = next(self.model.parameters()).device
        pts = torch.as_tensor(np.asarray(points, np.float32), device=dev).reshape(-1, 3)
        if not len(pts):
            return np.zeros(0, np.float32)
        with denormals_flushed():
            return torch.cat([self.model.values(pts[i : i + chunk]) for i in range(0, len(pts), chunk)]).cpu().numpy()


def load_neural_field(state: dict, label: str, time: float | None) -> NeuralField:
    """A saved model state (runfolder.load_torch_file) as a field, on the CPU."""
    from rnbf_cli.config import Config
    from rnbf_cli.sdf.model import SDFModel

    model = SDFModel(Config.from_dict(state["config"]).model, seed=0)  # seeded: the weights are loaded next
    model.load_state_dict(state.get("served", state["model"]))  # a run's model.pt: the weights it serves
    return NeuralField(model, time, label)
