"""Replay clocks: which frame arrives at which update, so the same recording gives the same
training on any machine (unless the wall clock is asked for).

Each clock yields `Tick(update, time, frame)`: before update number `update` (at recorded time
`time`), add dataset frame `frame` (None: no new frame), then take one optimiser step.
"""

from __future__ import annotations

import time as _time
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from rnbf_cli.config import KeyframeConfig


@dataclass
class Tick:
    update: int
    time: float
    frame: int | None


class SimulatedClock:
    """Updates at the declared rate on the recording's own timeline; at each, the newest frame
    that has arrived is added if it is new. Frames arriving between updates are skipped. Updates
    run until the last frame has arrived (one last update at or after its stamp).

    `warmup` extra updates come first, all at the first frame's time on the first frame (iSDF's
    iterations on the first frame): a robot waits for them before it moves, and without them the
    first second's field is still the initial one."""

    def __init__(self, stamps: np.ndarray, rate: float, warmup: int = 0):
        self.stamps, self.rate, self.warmup = np.asarray(stamps, float), float(rate), int(warmup)
        self.n_updates = int(np.ceil((self.stamps[-1] - self.stamps[0]) * self.rate - 1e-9)) + 1 + self.warmup

    def ticks(self, start: int = 0, last_frame: int = -1, start_time: float = 0.0) -> Iterator[Tick]:
        t0 = self.stamps[0]
        for k in range(start, self.n_updates):
            t = t0 + max(k - self.warmup, 0) / self.rate
            newest = int(np.searchsorted(self.stamps, t + 1e-9, side="right")) - 1
            frame = newest if newest > last_frame else None
            if frame is not None:
                last_frame = newest
            yield Tick(k, float(t), frame)


class EveryFrameClock:
    """Every frame, in order, with iSDF's iteration schedule: many steps on the first frame and
    on keyframes, few on the rest. The trainer records each keyframe decision in `was_keyframe`
    (the run state's dict, passed in) as soon as it adds the frame; the generator reads it before
    scheduling that frame's steps."""

    def __init__(self, stamps: np.ndarray, cfg: KeyframeConfig, decisions: dict[int, bool] | None = None):
        self.stamps, self.cfg = np.asarray(stamps, float), cfg
        # the run's own record of keyframe decisions (shared, not copied): frame -> keyframe?
        self.was_keyframe: dict[int, bool] = {} if decisions is None else decisions
        self.n_updates = None  # depends on keyframe decisions

    def ticks(self, start: int = 0, last_frame: int = -1, start_time: float = 0.0) -> Iterator[Tick]:
        """On resume, ticks before `start` are skipped using the restored decisions."""
        k = 0
        for i in range(len(self.stamps)):
            t = float(self.stamps[i])
            if k >= start:
                yield Tick(k, t, i)
            k += 1
            if i == 0:
                n = self.cfg.iters_first
            else:
                n = self.cfg.iters_keyframe if self.was_keyframe[i] else self.cfg.iters_other
            for _ in range(n - 1):
                if k >= start:
                    yield Tick(k, t, None)
                k += 1


class WallClock:
    """Real time: the measured duration of each step advances the replay clock. Not reproducible
    across machines by design; for true real-time runs."""

    def __init__(self, stamps: np.ndarray):
        self.stamps = np.asarray(stamps, float)
        self.n_updates = None

    def ticks(self, start: int = 0, last_frame: int = -1, start_time: float = 0.0) -> Iterator[Tick]:
        """`start_time`: the replay time reached before an interruption (resume carries on there)."""
        t0_wall = _time.perf_counter()
        begin = max(self.stamps[0], start_time)
        k = start
        while True:
            t = begin + (_time.perf_counter() - t0_wall)
            if t > self.stamps[-1] + 1e-9 and last_frame == len(self.stamps) - 1:
                return
            newest = int(np.searchsorted(self.stamps, t + 1e-9, side="right")) - 1
            frame = newest if newest > last_frame else None
            if frame is not None:
                last_frame = newest
            yield Tick(k, float(t), frame)
            k += 1
