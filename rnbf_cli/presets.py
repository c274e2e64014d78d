"""Named starting configs, laid over the defaults under any --config file, --set and flag
(config.build_config):
- `paper` (the default, see D1): the paper's network and losses, with what the measurements
  added to them;
- `fast`: a multi-resolution feature grid under a small MLP (sdf/grid.py), a fifth of the time
  per update;
- `bare`: nothing laid over the defaults, the paper's exact settings, which `compare-losses`,
  `make eval` and the closed-loop trials train with (D2).
Each key's reason is the docs/decisions.md entry cited beside it.
"""

from __future__ import annotations

from typing import Any

from rnbf_cli.errors import ConfigError

PRESETS: dict[str, dict[str, Any]] = {
    # The paper's 4 x 256 network on the 297-d positional embedding (config.py's defaults), with
    # iSDF's 200 warm-up updates (D9), bfloat16 products (D10), the Huber over delta (D3), every
    # frame's points in the bound with the two-sided band to 1 m (D4), the served average (D6),
    # and the skipped frames in the cloud with a 7.5 mm margin (D5).
    "paper": {
        "train.warmup_iters": 200,
        "train.matmul_precision": "medium",
        "loss.huber_delta": 0.05,
        "loss.huber_per_delta": True,
        "sampling.bound_frame_points": 800,
        "loss.trunc_distance": 1.0,
        "train.served_average": 0.8,
        "sampling.bound_margin": 0.0075,
        "sampling.bound_skipped_frames": True,
    },
    # The feature grid under a 2 x 64 network: 8 levels from 0.5 m to 2 cm cells, 4 features each in
    # 2^16 rows (8 MB, D13), a stronger gradient term (the grid has no smooth prior to keep the field
    # growing away from surfaces), its own learning rates, 150 rays a frame and 32 samples per
    # keyframe-test ray (D13), and 100 rays replayed from the frame cloud (D23); from the paper
    # preset the bound, band, average and Huber (D3-D6), 100 warm-up updates (D9), and a margin per
    # voxel from a D435's noise in place of the constant (D5).
    "fast": {
        "model.encoding": "grid",
        "model.hidden_layers": 2,
        "model.hidden_dim": 64,
        "model.concat_layer": 0,
        "model.scale_output": 1.0,
        "model.grid_features": 4,
        "model.grid_log2_table": 16,
        "optim.lr": 0.002,
        "optim.grid_lr": 0.005,
        "loss.grad_weight": 0.5,
        "loss.huber_delta": 0.05,
        "loss.huber_per_delta": True,
        "loss.trunc_distance": 1.0,
        "sampling.bound_frame_points": 400,
        "sampling.bound_margin": 0.0,
        "sampling.bound_range_margin": 0.0037,
        "sampling.rays_per_frame": 150,
        "sampling.cloud_rays": 100,
        "train.served_average": 0.8,
        "train.warmup_iters": 100,
        "train.matmul_precision": "medium",
        "keyframes.render_samples": 32,
        "sampling.bound_skipped_frames": True,
    },
    # The paper's exact settings, config.py's defaults alone (D2).
    "bare": {},
}
DEFAULT_PRESET = "paper"  # what `rnbf train` uses without --preset


def resolve_preset(name: str | None) -> str:
    """The preset's name, the default one for None."""
    return DEFAULT_PRESET if name is None else name


def preset_values(name: str | None) -> dict[str, Any]:
    """The keys a preset sets (the default preset for None); one line naming the choices if unknown."""
    name = DEFAULT_PRESET if name is None else name
    if name not in PRESETS:
        raise ConfigError(f"--preset {name}: unknown preset; known: " + ", ".join(PRESETS))
    return dict(PRESETS[name])
