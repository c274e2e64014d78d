"""Typed configuration: one dataclass per concern, defaults from the paper and iSDF (METHOD.md).

A run's effective config is dumped to `config.yaml` and can be loaded back unchanged.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from rnbf_cli.errors import ConfigError


@dataclass
class ModelConfig:
    hidden_layers: int = 4
    hidden_dim: int = 256
    embed_freqs: int = 6  # n: frequencies 2^0..2^n; 2*21*(n+1)+3 = 297 dims for n = 6
    concat_layer: int = 2  # 0-based hidden layer that takes the embedding again (the third)
    activation: str = "softplus"  # softplus | relu (relu has no useful gradient; for ablations)
    softplus_beta: float = 100.0
    scale_input: float = 0.04  # RNBF's value; iSDF used 0.0594
    scale_output: float = 0.14


@dataclass
class SamplingConfig:
    rays_per_frame: int = 200
    window_latest: int = 2  # newest frames always in the window
    window_keyframes: int = 3  # keyframes drawn in proportion to their loss
    n_strat: int = 19
    n_surf: int = 8  # one at the measured depth, the rest at depth + N(0, surf_std)
    surf_std: float = 0.1
    min_depth: float = 0.07
    max_depth: float = 8.0  # depth range limit: farther readings are not supervised
    dist_behind_surf: float = 0.1
    bounds: str = "pc"  # ray | normal | pc


@dataclass
class LossConfig:
    near_surface: str = "huber"  # huber | l1
    huber_delta: float = 0.05
    trunc_distance: float = 0.28327  # bound below which the near-surface loss applies
    trunc_weight: float = 5.38344
    free_space_factor: float = 5.0  # beta in exp(-beta * s) - 1
    grad_weight: float = 0.018
    eik_weight: float = 0.268
    eik_apply_dist: float = 0.1  # Eikonal only where the bound is at least this


@dataclass
class OptimConfig:
    lr: float = 0.0004  # RNBF's value; iSDF used 0.0013
    weight_decay: float = 0.012


@dataclass
class KeyframeConfig:
    test_rays: int = 400
    rel_depth_tol: float = 0.10
    min_good_fraction: float = 0.65  # a keyframe when fewer rays than this render well
    force_every_s: float = 5.0
    iters_first: int = 200
    iters_keyframe: int = 60
    iters_other: int = 10
    render_samples: int = 64


@dataclass
class FloorConfig:
    method: str = "geometric"  # color | geometric | none
    up: str = "auto"  # auto | x | y | z | -x | -y | -z | "a b c"
    tolerance: float = 0.05  # metres from the plane
    normal_cos: float = 0.85  # pixel normals within ~32 deg of up count as floor
    ransac_dist: float = 0.02
    ransac_iters: int = 500
    max_tilt_deg: float = 15.0  # accepted plane tilt from the up axis
    # HSV range in OpenCV units (H 0-180, S and V 0-255) for the colour segmenter. The default is
    # the RNBF code's Gazebo floor, RGB (202, 204, 205) +- 10; real floors need their own range.
    hsv_low: list[int] = field(default_factory=lambda: [0, 0, 190])
    hsv_high: list[int] = field(default_factory=lambda: [180, 25, 216])
    learn_color_frames: int = 3  # >0: learn the HSV range from geometric labels of N frames


@dataclass
class TrainConfig:
    method: str = "neural"  # neural | tsdf (open3d TSDF fusion baseline, same frames and floor mask)
    clock: str = "simulated"  # simulated | wall | every-frame
    rate: float = 10.0  # declared SDF update rate (Hz) for the simulated clock
    max_updates: int = 0  # 0 = until the sequence ends
    checkpoint_every: int = 100
    snapshot_every_s: float = 0.0  # 0 = no snapshots
    probe_offset: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])  # camera -> robot
    log_every: int = 1
    device: str = "auto"
    seed: int = 0
    fast: bool = True  # the fused forward/backward path; False = plain autograd reference


@dataclass
class Config:
    model: ModelConfig = field(default_factory=ModelConfig)
    sampling: SamplingConfig = field(default_factory=SamplingConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    keyframes: KeyframeConfig = field(default_factory=KeyframeConfig)
    floor: FloorConfig = field(default_factory=FloorConfig)
    train: TrainConfig = field(default_factory=TrainConfig)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def dump(self, path: Path) -> None:
        from rnbf_cli.io import atomic_write_text
        atomic_write_text(path, yaml.safe_dump(self.to_dict(), sort_keys=False))

    @classmethod
    def from_dict(cls, d: dict[str, Any] | None) -> "Config":
        cfg = cls()
        for section, values in (d or {}).items():
            if not hasattr(cfg, section):
                raise ConfigError(f"unknown config section '{section}'; known: "
                                  + ", ".join(f.name for f in dataclasses.fields(cfg)))
            sec = getattr(cfg, section)
            for key, value in (values or {}).items():
                if not hasattr(sec, key):
                    raise ConfigError(f"unknown config key '{section}.{key}'")
                setattr(sec, key, value)
        cfg.validate()
        return cfg

    @classmethod
    def load(cls, path: Path) -> "Config":
        try:
            data = yaml.safe_load(Path(path).read_text())
        except FileNotFoundError:
            raise ConfigError(f"{path}: config file not found") from None
        except yaml.YAMLError as err:
            raise ConfigError(f"{path}: not valid YAML ({str(err).splitlines()[0]})") from None
        return cls.from_dict(data)

    def set(self, dotted: str, value: Any) -> None:
        """Set one key by name; values are validated together by `validate()` once all are set."""
        section, _, key = dotted.partition(".")
        if not hasattr(self, section) or not hasattr(getattr(self, section), key):
            raise ConfigError(f"unknown config key '{dotted}'")
        setattr(getattr(self, section), key, value)

    def validate(self) -> None:
        """Refuse configs that would train nonsense, with the offending key named."""
        m, s, l, k, t, f = self.model, self.sampling, self.loss, self.keyframes, self.train, self.floor

        def need(ok: bool, msg: str) -> None:
            if not ok:
                raise ConfigError(msg)

        need(m.hidden_layers >= 1 and m.hidden_dim >= 1, "model: hidden_layers and hidden_dim must be >= 1")
        need(0 <= m.concat_layer < m.hidden_layers, "model.concat_layer must index a hidden layer")
        need(m.embed_freqs >= 0, "model.embed_freqs must be >= 0")
        need(m.activation in ("softplus", "relu"), f"model.activation '{m.activation}' unknown (softplus, relu)")
        need(m.softplus_beta > 0 and m.scale_input > 0 and m.scale_output > 0,
             "model: softplus_beta, scale_input and scale_output must be > 0")
        need(s.rays_per_frame > 0, f"sampling.rays_per_frame must be > 0 (got {s.rays_per_frame})")
        need(s.n_surf >= 1 and s.n_strat >= 0, "sampling: n_surf must be >= 1 and n_strat >= 0")
        need(s.window_latest >= 1 and s.window_keyframes >= 0, "sampling: window sizes are out of range")
        need(0 < s.min_depth < s.max_depth, "sampling: need 0 < min_depth < max_depth")
        need(s.bounds in ("ray", "normal", "pc"), f"sampling.bounds '{s.bounds}' unknown (ray, normal, pc)")
        need(l.near_surface in ("huber", "l1"), f"loss.near_surface '{l.near_surface}' unknown (huber, l1)")
        need(l.huber_delta > 0, f"loss.huber_delta must be > 0 (got {l.huber_delta})")
        need(l.trunc_distance > 0, "loss.trunc_distance must be > 0")
        need(min(l.trunc_weight, l.grad_weight, l.eik_weight) >= 0, "loss: weights must be >= 0")
        need(self.optim.lr > 0, "optim.lr must be > 0")
        need(k.test_rays > 0 and 0 <= k.min_good_fraction <= 1, "keyframes: test_rays > 0 and 0 <= min_good_fraction <= 1")
        need(min(k.iters_first, k.iters_keyframe, k.iters_other) >= 1, "keyframes: iteration counts must be >= 1")
        need(f.method in ("color", "geometric", "none"), f"floor.method '{f.method}' unknown (color, geometric, none)")
        need(len(f.hsv_low) == 3 and len(f.hsv_high) == 3, "floor.hsv_low/hsv_high need 3 values")
        need(t.method in ("neural", "tsdf"), f"train.method '{t.method}' unknown (neural, tsdf)")
        need(t.clock in ("simulated", "wall", "every-frame"), f"train.clock '{t.clock}' unknown (simulated, wall, every-frame)")
        need(t.rate > 0, f"train.rate must be > 0 Hz (got {t.rate})")
        need(t.device in ("auto", "cpu", "cuda") or t.device.startswith("cuda:"), f"train.device '{t.device}' unknown")
        need(len(t.probe_offset) == 3, "train.probe_offset needs 3 values")
        need(t.checkpoint_every >= 1, "train.checkpoint_every must be >= 1")
