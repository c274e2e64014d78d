"""Train an OnlineSDF over a dataset under a replay clock, writing a run folder.

RUN/
  run.json            dataset, status (running | interrupted | complete), counts, versions
  config.yaml         the effective config (reloadable with --config)
  log.jsonl           one line per update: time, frame, keyframe flag, each loss term, step time
  probe.jsonl         one line per update: SDF and gradient at the camera and the robot position
  model.pt            the final model
  checkpoints/latest.pt   every --checkpoint-every updates, and on interrupt (for --resume)
  snapshots/index.json    + snapshots/NNNN.pt: the model as it was at replay time t
  floor.json          the fitted floor plane (when the geometric segmenter found one)
"""

from __future__ import annotations

import json
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from rnbf_cli import __version__
from rnbf_cli.config import Config
from rnbf_cli.dataset.store import Dataset
from rnbf_cli.errors import EXIT_INTERRUPTED, InputError, OutputExistsError, RnbfError
from rnbf_cli.io import atomic_path, atomic_write_json
from rnbf_cli.perception.floor import guess_up
from rnbf_cli.sdf.clock import EveryFrameClock, SimulatedClock, WallClock
from rnbf_cli.sdf.online import OnlineSDF


class Interrupted(RnbfError):
    exit_code = EXIT_INTERRUPTED


@dataclass
class StopFlag:
    """Set by a signal handler (or a test); the loop stops cleanly after the current update."""

    requested: bool = False
    after_update: int | None = None  # stop once this many updates are done (tests, --stop-after)

    def check(self, done: int) -> bool:
        return self.requested or (self.after_update is not None and done >= self.after_update)


@dataclass
class RunProgress:
    total: int | None
    done: int = 0
    frames_used: int = 0
    keyframes: int = 0
    last: dict = field(default_factory=dict)


def make_clock(cfg: Config, stamps: np.ndarray):
    if cfg.train.clock == "simulated":
        return SimulatedClock(stamps, cfg.train.rate)
    if cfg.train.clock == "every-frame":
        return EveryFrameClock(stamps, cfg.keyframes)
    return WallClock(stamps)


def _truncate_jsonl(path: Path, keep_below: int) -> None:
    """On resume, drop lines logged after the checkpoint (they are replayed identically)."""
    if not path.exists():
        return
    lines = [l for l in path.read_text().splitlines() if l and json.loads(l)["update"] < keep_below]
    with atomic_path(path) as tmp:
        tmp.write_text("".join(l + "\n" for l in lines))


def train_run(dataset_path: Path, out: Path, cfg: Config, *, resume: bool = False, force: bool = False,
              stop: StopFlag | None = None, on_update: Callable[[RunProgress], None] | None = None) -> dict:
    """Train frame by frame in replay; returns the summary. Raises Interrupted when stopped."""
    out = Path(out)
    stop = stop or StopFlag()
    ds = Dataset(dataset_path)
    ckpt_path = out / "checkpoints" / "latest.pt"
    if resume:
        if not ckpt_path.exists():
            raise InputError(f"{out}: nothing to resume (no checkpoints/latest.pt)")
        meta = json.loads((out / "run.json").read_text())
        if meta.get("status") == "complete":
            raise InputError(f"{out}: run is already complete; nothing to resume")
    elif out.exists() and any(out.iterdir()):
        if not force:
            raise OutputExistsError(f"{out}: already exists; pass --force to overwrite it or --resume to continue")
        import shutil
        shutil.rmtree(out)
    (out / "checkpoints").mkdir(parents=True, exist_ok=True)
    (out / "snapshots").mkdir(exist_ok=True)

    up = guess_up(ds.poses) if cfg.floor.up == "auto" else None
    sdf = OnlineSDF(cfg, ds.intrinsics, up=up)
    clock = make_clock(cfg, ds.timestamps)
    st = {"update": 0, "last_frame": -1, "time": float(ds.timestamps[0]), "next_snapshot": float(ds.timestamps[0]),
          "frames_used": 0, "frames_skipped": 0, "snapshots": [], "decisions": {}, "wall_s": 0.0}
    if resume:
        state = torch.load(ckpt_path, map_location="cpu", weights_only=False)
        sdf.restore(state, ds.__getitem__)
        st = state["run"]
        _truncate_jsonl(out / "log.jsonl", st["update"])
        _truncate_jsonl(out / "probe.jsonl", st["update"])
    else:
        cfg.dump(out / "config.yaml")
    if isinstance(clock, EveryFrameClock):
        clock.was_keyframe = {int(k): v for k, v in st["decisions"].items()}

    meta = {"rnbf": __version__, "torch": torch.__version__, "python": platform.python_version(),
            "machine": platform.processor() or platform.machine(), "dataset": str(Path(dataset_path).resolve()),
            "frames_in_dataset": len(ds), "device": str(sdf.device), "seed": cfg.train.seed,
            "clock": cfg.train.clock, "rate_hz": cfg.train.rate, "status": "running"}
    atomic_write_json(out / "run.json", meta)
    total = clock.n_updates
    if cfg.train.max_updates:
        total = min(total or cfg.train.max_updates, cfg.train.max_updates)
    prog = RunProgress(total=total, done=st["update"], frames_used=st["frames_used"],
                       keyframes=len(sdf.keyframes.frames))
    offset = np.asarray(cfg.train.probe_offset, np.float32)
    snap_every = cfg.train.snapshot_every_s

    def checkpoint():
        sdf.save(ckpt_path, {"run": dict(st)})

    log = open(out / "log.jsonl", "a")
    probe = open(out / "probe.jsonl", "a")
    t_start = time.perf_counter()
    wall0 = st["wall_s"]
    try:
        for tick in clock.ticks(st["update"], st["last_frame"], st["time"]):
            if cfg.train.max_updates and tick.update >= cfg.train.max_updates:
                break
            added = None
            if tick.frame is not None:
                skipped = tick.frame - st["last_frame"] - 1
                st["frames_skipped"] += max(skipped, 0)
                added = sdf.add_frame(ds[tick.frame])
                st["last_frame"] = tick.frame
                st["frames_used"] += int(added["used"])
                st["decisions"][tick.frame] = bool(added["keyframe"])
                if isinstance(clock, EveryFrameClock):
                    clock.was_keyframe[tick.frame] = bool(added["keyframe"])
            st["time"] = tick.time
            if not sdf.has_frames:
                st["update"] = tick.update + 1
                continue
            t0 = time.perf_counter()
            terms = sdf.step()
            if sdf.device.type == "cuda" and tick.update % cfg.train.log_every == 0:
                torch.cuda.synchronize()
            step_ms = (time.perf_counter() - t0) * 1e3
            st["update"] = tick.update + 1
            if tick.update % cfg.train.log_every == 0:
                line = {"update": tick.update, "t": round(tick.time, 6), "frame": sdf.latest[-1].index,
                        "new_frame": tick.frame, "keyframe": bool(added and added["keyframe"]),
                        "n_keyframes": len(sdf.keyframes.frames), "step_ms": round(step_ms, 3)}
                line.update({k: float(v) for k, v in terms.items()})
                log.write(json.dumps(line) + "\n")
                prog.last = line
            cam = sdf.latest[-1].position.cpu().numpy()
            pts = np.stack([cam, cam + offset])
            d, g = sdf.query(pts)
            probe.write(json.dumps({"update": tick.update, "t": round(tick.time, 6), "frame": sdf.latest[-1].index,
                                    "camera": cam.tolist(), "camera_sdf": float(d[0]), "camera_grad": g[0].tolist(),
                                    "robot": pts[1].tolist(), "robot_sdf": float(d[1]), "robot_grad": g[1].tolist()})
                        + "\n")
            if snap_every > 0 and tick.time >= st["next_snapshot"] - 1e-9:
                _snapshot(sdf, out, st, tick)
                st["next_snapshot"] += snap_every * (1 + np.floor((tick.time - st["next_snapshot"]) / snap_every))
            prog.done, prog.frames_used, prog.keyframes = st["update"], st["frames_used"], len(sdf.keyframes.frames)
            if on_update:
                on_update(prog)
            if st["update"] % cfg.train.checkpoint_every == 0:
                log.flush(), probe.flush()
                st["wall_s"] = wall0 + time.perf_counter() - t_start
                checkpoint()
            if stop.check(st["update"]):
                raise KeyboardInterrupt
    except KeyboardInterrupt:
        log.close(), probe.close()
        st["wall_s"] = wall0 + time.perf_counter() - t_start
        checkpoint()
        atomic_write_json(out / "run.json", meta | {"status": "interrupted", "updates": st["update"]})
        raise Interrupted(f"{out}: interrupted after update {st['update']}; checkpoint written. "
                          f"Continue with: rnbf train --resume {out}") from None
    finally:
        if not log.closed:
            log.close(), probe.close()
    if not sdf.has_frames:
        raise InputError(f"{dataset_path}: no frame has valid depth within "
                         f"[{cfg.sampling.min_depth}, {cfg.sampling.max_depth}] m outside the floor mask")
    st["wall_s"] = wall0 + time.perf_counter() - t_start
    sdf.save(out / "model.pt", {"run": dict(st)})
    checkpoint()
    if getattr(sdf.floor, "plane", None) is not None:
        atomic_write_json(out / "floor.json", sdf.floor.plane.to_dict() | {"method": sdf.floor.name})
    summary = {"updates": st["update"], "frames_used": st["frames_used"], "frames_skipped": st["frames_skipped"],
               "keyframes": len(sdf.keyframes.frames), "snapshots": len(st["snapshots"]),
               "wall_s": round(st["wall_s"], 3), "updates_per_s": round(st["update"] / max(st["wall_s"], 1e-9), 3),
               "sequence_s": float(ds.timestamps[-1] - ds.timestamps[0]),
               "final_losses": {k: v for k, v in prog.last.items()
                                if k in ("total", "free_space", "near_surface", "gradient", "eikonal")}}
    summary["real_time_factor"] = round(summary["wall_s"] / max(summary["sequence_s"], 1e-9), 3)
    atomic_write_json(out / "run.json", meta | {"status": "complete"} | summary)
    return summary


def _snapshot(sdf: OnlineSDF, out: Path, st: dict, tick) -> None:
    k = len(st["snapshots"])
    name = f"{k:04d}.pt"
    with atomic_path(out / "snapshots" / name) as tmp:
        torch.save({"model": sdf.model.state_dict(), "config": sdf.cfg.to_dict(), "time": tick.time,
                    "update": tick.update}, tmp)
    st["snapshots"].append({"snapshot": k, "time": round(tick.time, 6), "update": tick.update, "file": name,
                            "frames_seen": st["last_frame"] + 1})
    atomic_write_json(out / "snapshots" / "index.json", st["snapshots"])
