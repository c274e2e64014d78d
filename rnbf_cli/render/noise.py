"""Seeded depth-noise models for rendered sequences: axial noise growing with depth, lateral noise
and flying pixels at depth discontinuities, random dropouts, and quantisation.

Published models the presets follow:
- kinect: Nguyen, Izadi and Lovell, "Modeling Kinect Sensor Noise for Improved 3D Reconstruction
  and Tracking" (3DIMPVT 2012): sigma_z(z) = 0.0012 + 0.0019 (z - 0.4)^2 m, lateral ~0.8 px.
  Disparity quantisation of 1/8 px at f = 580 px and a 7.5 cm baseline.
- d435: Intel's RealSense D400 depth-error model (the "Depth RMS error" formula of Intel's D400
  tuning guide): RMS(z) = z^2 * subpixel / (f_px * baseline), baseline 50 mm, f_px 430 at
  848 x 480, subpixel 0.08 -> 3.7 mm at 1 m, 33.5 mm at 3 m. Depth stored in 1 mm units.
Parameters live in the config (a YAML file can define a model) and are written to the manifest.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from rnbf_cli.errors import ConfigError

AXIAL = ("none", "quadratic_offset", "quadratic")
QUANTISATION = ("none", "mm", "disparity")


@dataclass
class NoiseModel:
    name: str = "none"
    axial: str = "none"  # none | quadratic_offset (a + b (z - z0)^2) | quadratic (c z^2)
    a: float = 0.0
    b: float = 0.0
    z0: float = 0.0
    c: float = 0.0
    lateral_px: float = 0.0  # std of the edge displacement in pixels
    flying_prob: float = 0.0  # chance an edge pixel takes a value between foreground and background
    edge_jump: float = 0.1  # a depth jump larger than this (m) between neighbours is an edge
    dropout: float = 0.0  # fraction of pixels lost at random
    holes_per_mpx: float = 0.0  # clustered holes (discs of no reading) per million pixels
    hole_radius_px: float = 0.0  # their mean radius (exponentially distributed)
    quantisation: str = "none"  # none | mm | disparity
    disparity_step: float = 0.0  # quantisation step of f * b / z (px) for 'disparity'
    focal_baseline: float = 0.0  # f (px) * baseline (m) for 'disparity'
    max_depth: float = 10.0
    extra: dict = field(default_factory=dict)

    def validate(self, where: str) -> "NoiseModel":
        """Every key known, every number finite and in range: a typo must not render noise-free."""
        choices = {"axial": AXIAL, "quantisation": QUANTISATION}
        for key, allowed in choices.items():
            if getattr(self, key) not in allowed:
                raise ConfigError(f"{where}: {key} '{getattr(self, key)}': expected one of {', '.join(allowed)}")
        for key in (
            "a",
            "b",
            "z0",
            "c",
            "lateral_px",
            "flying_prob",
            "edge_jump",
            "dropout",
            "holes_per_mpx",
            "hole_radius_px",
            "disparity_step",
            "focal_baseline",
            "max_depth",
        ):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v < 0:
                raise ConfigError(f"{where}: {key} {v!r}: expected a finite number >= 0")
        for key in ("flying_prob", "dropout"):
            if getattr(self, key) > 1:
                raise ConfigError(f"{where}: {key} {getattr(self, key)}: expected a probability, 0 to 1")
        if self.quantisation == "disparity" and not (self.disparity_step > 0 and self.focal_baseline > 0):
            raise ConfigError(f"{where}: quantisation 'disparity' needs disparity_step and focal_baseline > 0")
        if not self.max_depth > 0:
            raise ConfigError(f"{where}: max_depth {self.max_depth}: expected a number > 0")
        return self

    def sigma(self, z):
        z = np.asarray(z, np.float64)
        if self.axial == "quadratic_offset":
            return self.a + self.b * (z - self.z0) ** 2
        if self.axial == "quadratic":
            return self.c * z**2
        return np.zeros_like(z)

    def quant_step(self, z):
        z = np.asarray(z, np.float64)
        if self.quantisation == "mm":
            return np.full_like(z, 0.001)
        if self.quantisation == "disparity":
            return z**2 * self.disparity_step / self.focal_baseline
        return np.zeros_like(z)

    def expected_std(self, z):
        """Std of the depth error on a flat, fronto-parallel surface: axial noise plus quantisation."""
        return np.sqrt(self.sigma(z) ** 2 + self.quant_step(z) ** 2 / 12.0)

    def to_dict(self) -> dict:
        return asdict(self)

    def apply(self, depth: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """A noisy copy of a clean depth image (metres, 0 = no reading)."""
        d = depth.astype(np.float64).copy()
        valid = d > 0
        if self.lateral_px > 0 or self.flying_prob > 0:
            d = self._edges(d, valid, rng)
            valid = d > 0
        if self.axial != "none":
            d = np.where(valid, d + rng.standard_normal(d.shape) * self.sigma(d), 0.0)
        if self.quantisation != "none":
            if self.quantisation == "mm":
                d = np.round(d / 0.001) * 0.001
            else:  # quantise disparity f b / z
                disp = self.focal_baseline / np.maximum(d, 1e-6)
                disp = np.round(disp / self.disparity_step) * self.disparity_step
                d = np.where(valid, self.focal_baseline / np.maximum(disp, 1e-9), 0.0)
        if self.dropout > 0:
            d[rng.random(d.shape) < self.dropout] = 0.0
        if self.holes_per_mpx > 0 and self.hole_radius_px > 0:
            d[self._holes(d.shape, rng)] = 0.0
        d[(d <= 0) | (d > self.max_depth) | ~valid] = 0.0
        return d.astype(np.float32)

    def _holes(self, shape, rng) -> np.ndarray:
        """Discs of missing depth at random places (specular or dark patches, IR shadows)."""
        H, W = shape
        n = rng.poisson(self.holes_per_mpx * H * W / 1e6)
        mask = np.zeros(shape, bool)
        yy, xx = np.mgrid[0:H, 0:W]
        for cy, cx, r in zip(rng.uniform(0, H, n), rng.uniform(0, W, n), rng.exponential(self.hole_radius_px, n)):
            y0, y1 = int(max(cy - r, 0)), int(min(cy + r + 1, H))
            x0, x1 = int(max(cx - r, 0)), int(min(cx + r + 1, W))
            mask[y0:y1, x0:x1] |= (yy[y0:y1, x0:x1] - cy) ** 2 + (xx[y0:y1, x0:x1] - cx) ** 2 <= r * r
        return mask

    def _edges(self, d, valid, rng):
        """Lateral noise and flying pixels where neighbouring depths jump by more than edge_jump."""
        H, W = d.shape
        out = d.copy()
        gx = np.zeros_like(d, bool)
        gx[:, 1:] |= np.abs(np.diff(d, axis=1)) > self.edge_jump
        gx[:, :-1] |= np.abs(np.diff(d, axis=1)) > self.edge_jump
        gx[1:] |= np.abs(np.diff(d, axis=0)) > self.edge_jump
        gx[:-1] |= np.abs(np.diff(d, axis=0)) > self.edge_jump
        ys, xs = np.nonzero(gx & valid)
        if not len(ys):
            return out
        if self.lateral_px > 0:  # take the depth of a pixel displaced by N(0, lateral_px)
            dy = np.round(rng.standard_normal(len(ys)) * self.lateral_px).astype(int)
            dx = np.round(rng.standard_normal(len(xs)) * self.lateral_px).astype(int)
            out[ys, xs] = d[np.clip(ys + dy, 0, H - 1), np.clip(xs + dx, 0, W - 1)]
        if self.flying_prob > 0:  # a value between the pixel and its farthest neighbour
            fly = rng.random(len(ys)) < self.flying_prob
            y, x = ys[fly], xs[fly]
            nb = np.maximum.reduce(
                [d[np.clip(y + a, 0, H - 1), np.clip(x + b, 0, W - 1)] for a, b in ((0, 1), (0, -1), (1, 0), (-1, 0))]
            )
            t = rng.random(len(y))
            out[y, x] = (1 - t) * d[y, x] + t * nb
        return out


PRESETS = {
    "none": NoiseModel(),
    "kinect": NoiseModel(
        name="kinect",
        axial="quadratic_offset",
        a=0.0012,
        b=0.0019,
        z0=0.4,
        lateral_px=0.8,
        flying_prob=0.3,
        dropout=0.01,
        holes_per_mpx=20,
        hole_radius_px=6,
        quantisation="disparity",
        disparity_step=0.125,
        focal_baseline=580 * 0.075,
        max_depth=4.5,
    ),
    "d435": NoiseModel(
        name="d435",
        axial="quadratic",
        c=0.08 / (430 * 0.050),
        lateral_px=1.0,
        flying_prob=0.5,
        dropout=0.02,
        holes_per_mpx=30,
        hole_radius_px=5,
        quantisation="mm",
        max_depth=10.0,
    ),
}


def load_noise(spec: str) -> NoiseModel:
    """A preset name or a YAML file of NoiseModel fields."""
    if spec in PRESETS:
        return NoiseModel(**PRESETS[spec].to_dict())
    p = Path(spec)
    if not p.exists():
        raise ConfigError(f"--noise '{spec}': not a preset ({', '.join(PRESETS)}) nor a file")
    import yaml

    try:
        d = yaml.safe_load(p.read_text()) or {}
        model = NoiseModel(**({"name": p.stem} | d))
    except (TypeError, yaml.YAMLError, UnicodeDecodeError) as err:
        raise ConfigError(f"{p}: not a noise model ({str(err).splitlines()[0]})") from None
    return model.validate(str(p))
