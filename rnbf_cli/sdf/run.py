"""Train an OnlineSDF over a dataset under a replay clock, writing a run folder
(its format: rnbf_cli/runfolder.py).

    summary = train_run(dataset, out, config)          # or resume=True on an interrupted run

`TrainingJob.run` reads as the replay loop: at each clock tick, add the frame that arrived,
take one optimiser step, log the losses and the probe, snapshot, checkpoint, and stop when
asked. Stopping is a return path: the job writes a checkpoint and marks the run interrupted.
"""

from __future__ import annotations

import dataclasses
import math
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from rnbf_cli.config import Config
from rnbf_cli.dataset.store import Dataset
from rnbf_cli.errors import InputError, Interrupted, RnbfError
from rnbf_cli.geometry.up import resolve_up
from rnbf_cli.output import locked
from rnbf_cli.runfolder import SNAPSHOTS, RunLogs, RunWriter, WriteError
from rnbf_cli.sdf.clock import EveryFrameClock, SimulatedClock, Tick, WallClock
from rnbf_cli.sdf.online import OnlineSDF
from rnbf_cli.version import __version__

__all__ = ["Interrupted", "RunProgress", "RunState", "StopFlag", "TrainingJob", "resume_target", "train_run"]

LOSS_TERMS = ("total", "free_space", "near_surface", "gradient", "eikonal")
SUMMARY_ROWS = (
    "updates",
    "frames_used",
    "frames_skipped",
    "keyframes",
    SNAPSHOTS,
    "wall_s",
    "updates_per_s",
    "real_time_factor",
)  # what `rnbf train` prints, in order


class Diverged(InputError):
    """The loss stopped being finite: the weights are no longer worth a checkpoint."""


@dataclass
class StopFlag:
    """Set by a signal handler (or a test); the loop stops cleanly after the current update."""

    requested: bool = False
    after_update: int | None = None  # stop once this many updates are done (tests, --stop-after)

    def check(self, done: int) -> bool:
        return self.requested or (self.after_update is not None and done >= self.after_update)


class TrainingObserver:
    """Told of each frame added and each update, as they happen (`rnbf train --rerun`). The
    defaults do nothing; an observer must be cheap or rate-limit itself: it runs in the loop."""

    wants_color = False  # whether `frame` reads the frame's colour image

    def frame(self, t: float, frame, added: dict, floor_mask_bits) -> None:
        pass

    def update(self, update: int, t: float, line: dict | None, probe: dict, sdf) -> None:
        pass


@dataclass
class RunState:
    """Where the replay stands; checkpointed as a whole, so a resumed run continues exactly."""

    update: int = 0  # updates done
    last_frame: int = -1  # the newest dataset frame added
    time: float = 0.0  # replay time (the recording's clock)
    next_snapshot: float = 0.0
    frames_used: int = 0
    frames_skipped: int = 0
    frames_in_cloud: int = 0  # skipped frames whose points joined the frame cloud (bound_skipped_frames)
    snapshots: list[dict] = field(default_factory=list)
    keyframe_decisions: dict[int, bool] = field(default_factory=dict)  # frame -> keyframe?
    wall_s: float = 0.0
    last_log: dict = field(default_factory=dict)


@dataclass
class RunProgress:
    """What a progress bar shows after each update."""

    total: int | None
    done: int
    frames_used: int
    keyframes: int


def make_clock(cfg: Config, stamps: np.ndarray, decisions: dict[int, bool]):
    if cfg.train.clock == "simulated":
        return SimulatedClock(stamps, cfg.train.rate, cfg.train.warmup_iters)
    if cfg.train.clock == "every-frame":
        return EveryFrameClock(stamps, cfg.keyframes, decisions)
    return WallClock(stamps)


class TrainingJob:
    """One run: the dataset, the trainer, its clock, its state and the folder it writes."""

    def __init__(
        self,
        ds: Dataset,
        writer: RunWriter,
        cfg: Config,
        resume: bool,
        observer: TrainingObserver | None = None,
        preset: str | None = None,
    ):
        self.ds, self.writer, self.cfg = ds, writer, cfg
        self.observer = observer or TrainingObserver()
        self.up = writer.read().up_axis(ds.poses) if resume else resolve_up(cfg.floor.up, ds.poses)
        self.sdf = OnlineSDF(cfg, ds.intrinsics, up=self.up)
        self.state = RunState(time=float(ds.timestamps[0]), next_snapshot=float(ds.timestamps[0]))
        if resume:
            self._restore()
        else:
            writer.write_config(cfg)
        self.clock = make_clock(cfg, ds.timestamps, self.state.keyframe_decisions)
        self.offset = np.asarray(cfg.train.probe_offset, np.float32)
        self.meta = {
            "rnbf": __version__,
            "method": "neural",
            "torch": torch.__version__,
            "python": platform.python_version(),
            "machine": platform.processor() or platform.machine(),
            "dataset": str(ds.root.resolve()),
            "frames_in_dataset": len(ds),
            "device": str(self.sdf.device),
            "seed": cfg.train.seed,
            "clock": cfg.train.clock,
            "rate_hz": cfg.train.rate,
            "up": [float(v) for v in self.up],
            # the preset the config was built on (None: a config given whole, e.g. by a test)
            "preset": writer.read().meta.get("preset") if resume else preset,
        }

    def _restore(self) -> None:
        saved = self.writer.load_checkpoint()
        try:
            self.sdf.restore(saved, self.ds.__getitem__)
        except (KeyError, ValueError) as err:  # e.g. an optimiser of another layout: another rnbf wrote it
            raise InputError(
                f"{self.writer.target}: its checkpoint does not fit this rnbf's trainer ({err}); train the run again with --force"
            ) from None
        self.state = RunState(**saved["run"])
        self.writer.truncate_logs(self.state.update)

    @property
    def total(self) -> int | None:
        total, cap = self.clock.n_updates, self.cfg.train.max_updates
        return min(total or cap, cap) if cap else total

    def run(self, stop: StopFlag, on_update: Callable[[RunProgress], None] | None) -> dict:
        self.writer.write_meta(self.meta | {"status": "running"})
        started, wall0 = time.perf_counter(), self.state.wall_s
        try:
            with self.writer.logs() as logs:
                stopped = self._replay(logs, stop, on_update, started, wall0)
            self.state.wall_s = wall0 + time.perf_counter() - started
            if stopped:
                return self._interrupted()
            return self._finish()
        except Interrupted:
            raise
        except RnbfError as err:  # bad input met on the way: keep what was learnt, say why it stopped
            self._failed(err)
            raise
        except OSError as err:  # the file system refused a log line or run.json: a full disk, a size limit
            failed = WriteError(f"{err.filename or self.writer.target}: could not be written ({err.strerror or err})")
            self._failed(failed)
            raise failed from None

    def _replay(self, logs: RunLogs, stop: StopFlag, on_update, started: float, wall0: float) -> bool:
        """The loop; True when it was stopped before the sequence ended."""
        st, every, every_s = self.state, self.cfg.train.checkpoint_every, self.cfg.train.checkpoint_every_s
        last_checkpoint = time.perf_counter()
        try:
            for tick in self.clock.ticks(st.update, st.last_frame, st.time):
                if self.cfg.train.max_updates and tick.update >= self.cfg.train.max_updates:
                    break
                self._snapshot_if_due(tick.time)  # the last time's updates are all done
                added = self._add_arrived_frame(tick)  # floor mask, keyframe test, window
                st.time = tick.time
                if not self.sdf.has_frames:  # nothing with valid depth yet: nothing to train on
                    st.update = tick.update + 1
                    continue
                terms, step_ms = self._train_step(tick)  # one optimiser step on the window
                self._log(logs, tick, added, terms, step_ms)  # losses, and the probe at the robot
                if on_update:
                    on_update(RunProgress(self.total, st.update, st.frames_used, len(self.sdf.keyframes.frames)))
                due = every_s > 0 and time.perf_counter() - last_checkpoint >= every_s
                if st.update % every == 0 or st.update == 1 or due:  # the first update's, so a kill loses little
                    logs.flush()
                    st.wall_s = wall0 + time.perf_counter() - started
                    self._checkpoint()
                    last_checkpoint = time.perf_counter()
                if stop.check(st.update):
                    return True
        except KeyboardInterrupt:
            return True
        self._snapshot_if_due(None)
        return False

    def _add_arrived_frame(self, tick: Tick) -> dict | None:
        if tick.frame is None:
            return None
        st = self.state
        st.frames_skipped += max(tick.frame - st.last_frame - 1, 0)
        # the skipped frames' points into the frame cloud; on the simulated clock only: on the wall
        # clock their upkeep would take the updates' time, and more frames would pass meanwhile
        if self.cfg.sampling.bound_skipped_frames and self.cfg.train.clock == "simulated":
            for i in range(st.last_frame + 1, tick.frame):
                st.frames_in_cloud += int(self.sdf.observe_frame(self.ds.frame(i, color=self.sdf.floor.needs_color)))
        frame = self.ds.frame(tick.frame, color=self.sdf.floor.needs_color or self.observer.wants_color)
        added = self.sdf.add_frame(frame)
        self.observer.frame(tick.time, frame, added, self.sdf.floor_masks.get(frame.index))
        st.last_frame = tick.frame
        st.frames_used += int(added["used"])
        st.keyframe_decisions[tick.frame] = bool(added["keyframe"])
        return added

    def _train_step(self, tick: Tick) -> tuple[dict, float]:
        t0 = time.perf_counter()
        terms = self.sdf.step()
        if self.sdf.device.type == "cuda" and tick.update % self.cfg.train.log_every == 0:
            torch.cuda.synchronize()
        self.state.update = tick.update + 1
        return terms, (time.perf_counter() - t0) * 1e3

    def _log(self, logs: RunLogs, tick: Tick, added: dict | None, terms: dict, step_ms: float) -> None:
        newest = self.sdf.latest[-1]
        line = None
        if tick.update % self.cfg.train.log_every == 0:
            line = {
                "update": tick.update,
                "t": round(tick.time, 6),
                "frame": newest.index,
                "new_frame": tick.frame,
                "keyframe": bool(added and added["keyframe"]),
                "n_keyframes": len(self.sdf.keyframes.frames),
                "step_ms": round(step_ms, 3),
            }
            if added and added.get("evicted"):
                line["evicted"] = added["evicted"]  # keyframes dropped to stay within the memory budget
            line.update({k: float(v) for k, v in terms.items()})
            if not math.isfinite(line["total"]):
                raise Diverged(
                    f"{self.ds.root}: training diverged at update {tick.update} (loss {line['total']}); "
                    f"check the dataset's poses, intrinsics and depth scale"
                )
            logs.update(line)
            self.state.last_log = line
        cam = newest.position.cpu().numpy()
        pts = np.stack([cam, cam + self.offset])
        d, g = self.sdf.query(pts)
        probe = {
            "update": tick.update,
            "t": round(tick.time, 6),
            "frame": newest.index,
            "camera": cam.tolist(),
            "camera_sdf": float(d[0]),
            "camera_grad": g[0].tolist(),
            "robot": pts[1].tolist(),
            "robot_sdf": float(d[1]),
            "robot_grad": g[1].tolist(),
        }
        logs.probe(probe)
        self.observer.update(tick.update, tick.time, line, probe, self.sdf)

    def _snapshot_if_due(self, next_time: float | None) -> None:
        """The field as a controller has it at the last trained tick's time, once every update at
        that time is done: `next_time` is the next tick's (None: the replay ended). Why wait: the
        first frame's warm-up updates (and the every-frame clock's iterations on a frame) all share
        one time, and a snapshot after the first of them served the first second's controller a
        field one update old. A resumed run takes here the snapshot its interruption left due."""
        st, every = self.state, self.cfg.train.snapshot_every_s
        if every <= 0 or not self.sdf.has_frames or st.time < st.next_snapshot - 1e-9:
            return
        if next_time is not None and next_time <= st.time + 1e-9:
            return
        state = {"model": self.sdf.served.state_dict(), "config": self.cfg.to_dict(), "time": st.time, "update": st.update - 1}
        st.snapshots = self.writer.save_snapshot(
            st.snapshots, state, {"time": round(st.time, 6), "update": st.update - 1, "frames_seen": st.last_frame + 1}
        )
        st.next_snapshot += every * (1 + np.floor((st.time - st.next_snapshot) / every))

    def _checkpoint(self) -> None:
        self.writer.save_checkpoint(self.sdf.state() | {"run": dataclasses.asdict(self.state)})

    def _failed(self, err: Exception) -> None:
        """Mark the run failed, with the reason; checkpoint unless the weights themselves went bad
        or the file system refused the checkpoint. A file system that refuses run.json too leaves
        it as it was: the reason is in the error line."""
        try:
            if self.sdf.has_frames and not isinstance(err, (Diverged, WriteError)):
                self._checkpoint()
            self.writer.write_meta(self.meta | {"status": "failed", "reason": str(err), "updates": self.state.update})
        except (OSError, WriteError):
            pass

    def _interrupted(self) -> dict:
        self._checkpoint()
        self.writer.write_meta(self.meta | {"status": "interrupted", "updates": self.state.update})
        kept = " (the run it replaces is kept until it completes)" if self.writer.path != self.writer.target else ""
        raise Interrupted(
            f"{self.writer.target}: interrupted after update {self.state.update}; checkpoint written{kept}. "
            f"Continue with: rnbf train --resume {self.writer.target}"
        )

    def _finish(self) -> dict:
        st, cfg = self.state, self.cfg
        if not self.sdf.has_frames:
            raise InputError(
                f"{self.ds.root}: no frame has valid depth within "
                f"[{cfg.sampling.min_depth}, {cfg.sampling.max_depth}] m outside the floor mask"
            )
        self.writer.save_model(self.sdf.state() | {"run": dataclasses.asdict(st)})
        self._checkpoint()
        self.writer.write_floor(self.sdf.floor)
        sequence_s = float(self.ds.timestamps[-1] - self.ds.timestamps[0])
        summary = {
            "updates": st.update,
            "frames_used": st.frames_used,
            "frames_skipped": st.frames_skipped,
            "skipped_frames_in_cloud": st.frames_in_cloud,
            "keyframes": len(self.sdf.keyframes.frames),
            "keyframes_evicted": self.sdf.keyframes.evicted,
            "keyframe_mb": round(self.sdf.keyframes.nbytes / 2**20, 3),
            SNAPSHOTS: len(st.snapshots),
            "bound_cloud_points": self.sdf.frame_cloud.points,
            "bound_cloud_mb": round(self.sdf.frame_cloud.nbytes / 2**20, 3),
            "wall_s": round(st.wall_s, 3),
            "updates_per_s": round(st.update / max(st.wall_s, 1e-9), 3),
            "sequence_s": sequence_s,
            "final_losses": {k: v for k, v in st.last_log.items() if k in LOSS_TERMS},
            "real_time_factor": round(st.wall_s / max(sequence_s, 1e-9), 3),
        }
        self.writer.write_meta(self.meta | {"status": "complete"} | summary)
        return summary


def train_run(
    dataset_path: Path,
    out: Path,
    cfg: Config,
    *,
    resume: bool = False,
    force: bool = False,
    stop: StopFlag | None = None,
    on_update: Callable[[RunProgress], None] | None = None,
    observer: TrainingObserver | None = None,
    preset: str | None = None,
) -> dict:
    """Train frame by frame in replay; returns the summary. Raises Interrupted when stopped.
    `preset` names the preset `cfg` was built on, for run.json."""
    ds = Dataset(dataset_path)
    with locked(Path(out)):  # one command writes a run at a time
        writer = RunWriter.reopen(out) if resume else RunWriter.create(out, force, inputs=(Path(dataset_path),))
        summary = TrainingJob(ds, writer, cfg, resume, observer, preset).run(stop or StopFlag(), on_update)
        writer.commit()
    return summary


def resume_target(run: Path, device: str | None = None) -> tuple[Path, Config]:
    """The dataset and config of an interrupted run, for `train --resume RUN`."""
    folder = RunWriter.reopen(run).read()
    cfg = folder.config()
    if device:
        cfg.train.device = device
        cfg.validate()
    return folder.dataset_path, cfg
