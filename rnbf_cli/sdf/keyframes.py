"""Keyframes and active replay (iSDF).

A new frame becomes a keyframe when the test model renders fewer than 65 % of 400 test rays
within 10 % relative depth error (it shows the map something new), or when 5 s have passed
since the last keyframe. The test model is the training model, or with `keyframes.test_model:
frozen` iSDF's copy frozen after the last keyframe's updates (OnlineSDF._test_model).
Each step's window is the newest frames, the newest keyframe when asked (iSDF's window), and
keyframes drawn in proportion to their last measured loss, so poorly-fit parts of the map are
replayed more.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from rnbf_cli.config import KeyframeConfig, SamplingConfig
from rnbf_cli.sdf.frames import PixelRays, TrainFrame
from rnbf_cli.sdf.sampling import sample_pixels


@torch.no_grad()
def render_depth(model, frame: TrainFrame, rays: PixelRays, pix: torch.Tensor, n_samples: int, min_depth: float) -> torch.Tensor:
    """Depth of the first SDF zero crossing along each pixel's ray (inf where none)."""
    far = frame.depth.reshape(-1)[pix] * 1.5 + 0.5
    t = torch.linspace(0, 1, n_samples, device=far.device)
    z = min_depth + (far - min_depth)[:, None] * t[None]  # (P, S)
    dirs = rays.dirs[pix] @ frame.pose[:3, :3].T
    pts = frame.pose[:3, 3] + z[..., None] * dirs[:, None, :]
    s = model.values(pts.reshape(-1, 3)).reshape(z.shape)
    neg = s < 0
    first = torch.where(neg.any(1), neg.float().argmax(1), torch.full_like(far, -1, dtype=torch.long))
    k = first.clamp(min=1)
    rows = torch.arange(z.shape[0], device=z.device)
    s0, s1, z0, z1 = s[rows, k - 1], s[rows, k], z[rows, k - 1], z[rows, k]
    zc = z0 + (z1 - z0) * s0 / (s0 - s1).clamp(min=1e-9)
    zc = torch.where(first == 0, z[:, 0], zc)
    return torch.where(first < 0, torch.full_like(zc, float("inf")), zc)


@dataclass
class KeyframeSet:
    cfg: KeyframeConfig
    frames: list[TrainFrame] = field(default_factory=list)
    losses: list[float] = field(default_factory=list)
    last_keyframe_time: float = -1e18
    evicted: int = 0  # keyframes dropped to stay within cfg.max_memory_mb

    def is_informative(
        self, model, frame: TrainFrame, rays: PixelRays, min_depth: float, gen: torch.Generator
    ) -> tuple[bool, float]:
        """(keyframe?, fraction of test rays rendered well)."""
        if not self.frames:
            return True, 0.0
        pix = sample_pixels(frame, self.cfg.test_rays, gen)
        d = frame.depth.reshape(-1)[pix]
        r = render_depth(model, frame, rays, pix, self.cfg.render_samples, min_depth)
        good = float(((r - d).abs() / d < self.cfg.rel_depth_tol).float().mean())
        forced = frame.timestamp - self.last_keyframe_time >= self.cfg.force_every_s
        return (good < self.cfg.min_good_fraction) or forced, good

    def add(self, frame: TrainFrame) -> list[int]:
        """Keep `frame`; returns the dataset indices of the keyframes evicted to stay in budget."""
        self.frames.append(frame)
        self.losses.append(1.0)  # fresh keyframes are replayed first: no loss measured yet
        self.last_keyframe_time = frame.timestamp
        return self._fit_budget()

    @property
    def nbytes(self) -> int:
        return sum(f.nbytes for f in self.frames)

    def _fit_budget(self) -> list[int]:
        """Evict the best-learnt keyframe (lowest replay loss; never the newest) until the store
        fits cfg.max_memory_mb: memory stays bounded however long the recording."""
        budget, out = self.cfg.max_memory_mb * 2**20, []
        while len(self.frames) > 1 and self.nbytes > budget:
            k = min(range(len(self.frames) - 1), key=lambda i: self.losses[i])
            out.append(self.frames.pop(k).index)
            self.losses.pop(k)
        self.evicted += len(out)
        return out

    def choose(self, n: int, exclude: set[int], gen: torch.Generator) -> list[int]:
        """Positions of up to n keyframes, drawn without replacement in proportion to loss.

        `gen` is a CPU generator: the draw is over a handful of weights.
        """
        cand = [i for i, f in enumerate(self.frames) if f.index not in exclude]
        if not cand or n <= 0:
            return []
        if len(cand) <= n:
            return cand
        w = torch.tensor([max(self.losses[i], 1e-8) for i in cand], dtype=torch.float64)
        pick = torch.multinomial(w, n, replacement=False, generator=gen)
        return [cand[int(i)] for i in pick]

    def state(self) -> dict:
        return {
            "indices": [f.index for f in self.frames],
            "losses": list(self.losses),
            "last_keyframe_time": self.last_keyframe_time,
            "evicted": self.evicted,
        }


def window(
    latest: list[TrainFrame], keyframes: KeyframeSet, sampling: SamplingConfig, cpu_gen: torch.Generator
) -> tuple[list[TrainFrame], list[int]]:
    """The step's frames: the newest ones, the newest keyframe not among them (when asked), and
    keyframes drawn by loss from the rest; also the keyframe positions."""
    exclude = {f.index for f in latest}
    fixed = [i for i, f in enumerate(keyframes.frames) if f.index not in exclude][-1:]
    fixed = fixed if sampling.window_recent_keyframe else []
    exclude |= {keyframes.frames[i].index for i in fixed}
    chosen = fixed + keyframes.choose(sampling.window_keyframes, exclude, cpu_gen)
    return list(latest) + [keyframes.frames[i] for i in chosen], chosen
