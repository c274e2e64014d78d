"""`OnlineSDF`: the RNBF method as a small library object.

sdf = OnlineSDF(config, intrinsics)
sdf.add_frame(frame)        # floor-mask it, test it as a keyframe, put it in the window
losses = sdf.step()         # one optimiser step on the replay window
d, g = sdf.query(points)    # SDF and gradient anywhere, as the controller asks
sdf.save(path); OnlineSDF.load(path, intrinsics)
"""

from __future__ import annotations

import copy
import os
from contextlib import contextmanager, nullcontext
from functools import partial
from pathlib import Path

import numpy as np
import torch

from rnbf_cli.config import Config
from rnbf_cli.errors import ConfigError, InputError
from rnbf_cli.geometry.camera import Intrinsics
from rnbf_cli.geometry.normals import depth_normals, normals_at
from rnbf_cli.geometry.up import parse_up
from rnbf_cli.perception.floor import make_floor
from rnbf_cli.readers.base import Frame
from rnbf_cli.sdf.bounds import compute_bounds
from rnbf_cli.sdf.frames import PixelRays, TrainFrame, make_train_frame
from rnbf_cli.sdf.fused import fused_loss, fused_query
from rnbf_cli.sdf.keyframes import KeyframeSet, window
from rnbf_cli.sdf.losses import total_loss, total_loss_grads
from rnbf_cli.sdf.model import SDFModel, denormals_flushed
from rnbf_cli.sdf.sampling import floor_free_space, pixel_points, sample_rays
from rnbf_cli.sdf.surface_cloud import FrameCloud, SurfaceCloud
from rnbf_cli.thirdparty import load_torch_dynamo


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(f"--device {name}: no CUDA device is available to torch here")
    device = torch.device(name)
    if device.type == "cuda":
        # cuBLAS picks its reduction order per workspace; a fixed workspace makes its products
        # repeatable. It must be set before the process's first cuBLAS call (a user's is kept).
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
    return device


@contextmanager
def compute_settings(precision: str, device: torch.device):
    """torch's float32 matmul precision set to `precision` while the block runs, and on a GPU its
    deterministic algorithms on, then both restored: the settings are process-wide in torch, and
    a run's choice must not leak into other code.

    Why deterministic on a GPU: the grid's table gradient (index_add_) and the reference path's
    indexed backward add with atomics on CUDA, in an order that changes from run to run, so the
    same seed would train a different field. torch's deterministic mode sorts the indices first;
    where an op has no deterministic form it warns (warn_only) rather than stopping the run. A
    CPU run is deterministic already and keeps its faster kernels; there denormals are flushed
    (model.denormals_flushed)."""
    old = torch.get_float32_matmul_precision()
    old_det, old_warn = torch.are_deterministic_algorithms_enabled(), torch.is_deterministic_algorithms_warn_only_enabled()
    torch.set_float32_matmul_precision(precision)
    if device.type == "cuda":
        torch.use_deterministic_algorithms(True, warn_only=True)
    try:
        with denormals_flushed() if device.type == "cpu" else nullcontext():
            yield
    finally:
        torch.set_float32_matmul_precision(old)
        if device.type == "cuda":
            torch.use_deterministic_algorithms(old_det, warn_only=old_warn)


class OnlineSDF:
    def __init__(self, config: Config, intrinsics: Intrinsics, up: np.ndarray | None = None):
        config.validate()
        self.cfg = config
        self.intr = intrinsics
        self.device = resolve_device(config.train.device)
        seed = int(config.train.seed)
        self.model = SDFModel(config.model, seed).to(self.device)
        self.optim = make_optimizer(self.model, config)
        # the served field: an average of the trained weights (train.served_average), or the model
        self.average = copy.deepcopy(self.model).requires_grad_(False) if config.train.served_average > 0 else None
        self.gen = torch.Generator(device=self.device)
        self.gen.manual_seed(seed)
        self.cpu_gen = torch.Generator()
        self.cpu_gen.manual_seed(seed + 7919)
        self.rays = PixelRays(intrinsics, self.device)
        # the world's up axis: the run resolves it once (geometry/up.py); else the config's
        self.up = parse_up(config.floor.up) if up is None else np.asarray(up, float)
        self.floor = make_floor(config.floor, seed, self.up)
        self.keyframes = KeyframeSet(config.keyframes)
        s = config.sampling
        self.cloud = SurfaceCloud(s.bound_keyframe_points, seed, self.rays, s.bound_margin)
        self.frame_cloud = FrameCloud(
            s.bound_frame_points, seed, self.rays, s.bound_frame_voxel, s.bound_margin, s.bound_range_margin
        )
        self.frozen: SDFModel | None = None  # the keyframe test's model (iSDF), see _test_model
        self.freeze_next = False  # a keyframe came since the copy: take a new one when due
        self.since_keyframe = 0  # updates since the newest keyframe
        self.latest: list[TrainFrame] = []
        self.floor_masks: dict[int, np.ndarray] = {}  # packed masks of frames still held (resume)
        self.steps = 0
        self.origin_set = False

    # -- frames ------------------------------------------------------------------------------
    def add_frame(self, frame: Frame, floor_mask: np.ndarray | None = None) -> dict:
        """Mask the floor, decide keyframe or not, and make the frame the newest in the window."""
        with compute_settings(self.cfg.train.matmul_precision, self.device):
            return self._add_frame(frame, floor_mask)

    def observe_frame(self, frame: Frame) -> bool:
        """A frame the clock skips (it came while an update ran): its depth points still join the
        frame cloud (`sampling.bound_skipped_frames`), with no keyframe test and no place in the
        window. Why: the cloud is the map of what was seen, and at a low update rate two frames in
        three would otherwise leave it, so its density, and the bound's bias below the surface
        (the nearest of more noisy points lies closer), would depend on the rate. True when used."""
        if not self.origin_set or self.cfg.sampling.bound_frame_points <= 0:
            return False
        with compute_settings(self.cfg.train.matmul_precision, self.device):
            tf, _ = self._train_frame(frame, None, normal_map=False)
            if tf.valid_idx.numel() == 0:
                return False
            # without a normal map (no floor test read one), normals at the drawn pixels only
            at = None if tf.normals is not None else (lambda pix: normals_at(frame.depth, self.intr, frame.pose, pix.cpu()))
            self.frame_cloud.add(tf, at)
        return True

    def _train_frame(self, frame: Frame, floor_mask: np.ndarray | None, normal_map: bool = True) -> tuple[TrainFrame, np.ndarray]:
        """The frame as training reads it (normals, the floor masked out, valid pixels), and its
        floor mask. `normal_map` False: the normals only where the floor test reads them."""
        s = self.cfg.sampling
        normals = None
        if normal_map or (floor_mask is None and self.floor.needs_normals):
            normals = depth_normals(frame.depth, self.intr, frame.pose)
        if floor_mask is None:
            floor_mask = self.floor.mask(frame.rgb, frame.depth, frame.pose, self.intr, normals)
        tf = make_train_frame(
            frame.index,
            frame.timestamp,
            frame.depth,
            normals,
            frame.pose,
            floor_mask,
            s.min_depth,
            s.max_depth,
            self.device,
            keep_floor=s.floor_free_rays > 0,
        )
        return tf, floor_mask

    def _add_frame(self, frame: Frame, floor_mask: np.ndarray | None) -> dict:
        s = self.cfg.sampling
        tf, floor_mask = self._train_frame(frame, floor_mask)
        if tf.valid_idx.numel() == 0:
            return {"used": False, "keyframe": False, "floor_pixels": tf.floor_pixels}
        if not self.origin_set:
            self._set_origin(tf)
        is_kf, good = self.keyframes.is_informative(self._test_model(), tf, self.rays, s.min_depth, self.gen)
        evicted = self.keyframes.add(tf) if is_kf else []
        if is_kf:
            self.freeze_next, self.since_keyframe = True, 0
        self.latest = (self.latest + [tf])[-s.window_latest :]
        if s.bound_frame_points > 0:
            self.frame_cloud.add(tf)
        self.floor_masks[tf.index] = np.packbits(floor_mask)
        held = {f.index for f in self.latest} | {f.index for f in self.keyframes.frames}
        self.floor_masks = {k: v for k, v in self.floor_masks.items() if k in held}
        return {"used": True, "keyframe": is_kf, "good_fraction": good, "floor_pixels": tf.floor_pixels, "evicted": evicted}

    def _test_model(self) -> SDFModel:
        """The model the keyframe test renders with. iSDF's: a copy taken when the frame after a
        keyframe arrives (so after the keyframe's own updates) and kept until the next keyframe.
        Tested against it, a frame is new when it shows what the map lacked at the last keyframe,
        however many updates have run since: keyframe spacing does not depend on the update rate."""
        k = self.cfg.keyframes
        if k.test_model == "current" or (self.freeze_next and self.since_keyframe < k.freeze_after):
            return self.model
        if self.freeze_next or self.frozen is None:
            self.frozen = copy.deepcopy(self.model).requires_grad_(False)
            self.freeze_next = False
        return self.frozen

    def _set_origin(self, tf: TrainFrame) -> None:
        """Centre the embedding on the first frame's observed points (data, never ground truth)."""
        pts = pixel_points(tf, self.rays, tf.valid_idx)
        for m in (self.model, self.average):  # the served average's too: the origin is set, not averaged
            if m is not None:
                m.origin.copy_(pts.mean(0))
        self.origin_set = True

    @property
    def has_frames(self) -> bool:
        return bool(self.latest)

    # -- training ----------------------------------------------------------------------------
    def step(self, timings: dict[str, list[float]] | None = None) -> dict[str, torch.Tensor]:
        """One optimiser step on the window; returns each loss term (device tensors, no sync).
        With `timings`, each stage's seconds are appended to it (for profiling; syncs a GPU)."""
        if not self.latest:
            raise InputError("no frame with valid depth has been added yet; nothing to train on")
        with compute_settings(self.cfg.train.matmul_precision, self.device):
            return self._step(timings)

    def _step(self, timings: dict[str, list[float]] | None) -> dict[str, torch.Tensor]:
        cfg = self.cfg
        lap = Stopwatch(timings, self.device)
        frames, chosen = window(self.latest, self.keyframes, cfg.sampling, self.cpu_gen)  # pick the window
        replay = (
            self.frame_cloud.replay_rays(cfg.sampling.cloud_rays, self.gen, self.device) if cfg.sampling.cloud_rays > 0 else None
        )  # the whole map seen so far, a few rays of it
        batch = sample_rays(frames, self.rays, cfg.sampling, self.gen, replay)  # sample rays and points
        lap("sampling")
        cloud = None
        if cfg.sampling.bound_frame_points > 0:  # every frame's points; the keyframes' are then not used
            cloud = self.frame_cloud
        elif cfg.sampling.bound_keyframe_points > 0:
            self.cloud.sync(self.keyframes.frames)
            cloud = self.cloud
        bounds, g_target, g_valid = compute_bounds(batch, cfg.sampling.bounds, cloud)  # batch-distance bounds
        pts, b, g_t, g_v = batch.points.reshape(-1, 3), bounds.reshape(-1), g_target.reshape(-1, 3), g_valid.reshape(-1)
        if cfg.sampling.floor_free_rays > 0:  # free space above the floor, the floor no obstacle
            extra = floor_free_space(frames, self.rays, cfg.sampling, self.gen, batch.points[:, 0])
            if extra is not None:
                free = extra[1].clamp(min=cfg.loss.trunc_distance + 1e-3)  # free-space loss only
                pts, b = torch.cat([pts, extra[0]]), torch.cat([b, free])
                g_t, g_v = torch.cat([g_t, extra[2]]), torch.cat([g_v, extra[1] > 1e-6])
        lap("bounds")
        loss, per, terms = batch_loss(self.model, pts, b, g_t, g_v, cfg)  # the RNBF loss
        self.optim.zero_grad(set_to_none=True)
        loss.backward()
        lap("model_loss_backward")
        self.optim.step()
        if self.average is not None:
            keep = self.cfg.train.served_average
            with torch.no_grad():
                for a, p in zip(self.average.parameters(), self.model.parameters()):
                    a.lerp_(p, 1.0 - keep)
        lap("optimiser")
        self._update_keyframe_losses(per.detach()[: batch.z.numel()].reshape(batch.z.shape), batch.frame_ids, frames)
        self.steps += 1
        self.since_keyframe += 1
        terms["total"] = loss.detach()
        return {k: v.detach() for k, v in terms.items()}

    def _update_keyframe_losses(self, per: torch.Tensor, frame_ids: torch.Tensor, frames) -> None:
        """Active replay: each keyframe in the window gets its latest mean loss as its weight."""
        ray_loss = per.mean(1)
        sums = torch.zeros(len(frames) + 1, device=per.device).index_add_(0, frame_ids, ray_loss)
        counts = torch.bincount(frame_ids, minlength=len(frames) + 1).clamp(min=1)  # + the replay rays
        means = (sums / counts).tolist()
        pos = {f.index: i for i, f in enumerate(self.keyframes.frames)}
        for f, m in zip(frames, means):
            if f.index in pos:
                self.keyframes.losses[pos[f.index]] = float(m)

    # -- queries -----------------------------------------------------------------------------
    @property
    def served(self) -> SDFModel:
        """The model behind queries, snapshots and model.pt: the weights' average when one is kept."""
        return self.model if self.average is None else self.average

    def query(self, points, chunk: int = 65536) -> tuple[np.ndarray, np.ndarray]:
        """SDF (N,) and gradient (N, 3) of the served field at world points, as numpy, without any graph."""
        with compute_settings(self.cfg.train.matmul_precision, self.device):
            return query_model(self.served, points, chunk)

    # -- persistence -------------------------------------------------------------------------
    def state(self) -> dict:
        return {
            "model": self.model.state_dict(),
            "optim": self.optim.state_dict(),
            "gen": self.gen.get_state(),
            "cpu_gen": self.cpu_gen.get_state(),
            "keyframes": self.keyframes.state(),
            "latest": [f.index for f in self.latest],
            "floor_masks": self.floor_masks,
            "floor": self.floor.state(),
            "steps": self.steps,
            "origin_set": self.origin_set,
            "config": self.cfg.to_dict(),
            "frozen": None if self.frozen is None else self.frozen.state_dict(),
            "freeze_next": self.freeze_next,
            "since_keyframe": self.since_keyframe,
            "frame_cloud": self.frame_cloud.state(),
            "served": self.served.state_dict(),  # what a loaded field answers with (fields/neural.py)
        }

    def save(self, path: Path, extra: dict | None = None) -> None:
        from rnbf_cli.io import atomic_path

        with atomic_path(Path(path)) as tmp:
            torch.save(self.state() | (extra or {}), tmp)

    def restore(self, state: dict, frame_source) -> None:
        """Continue from a saved state; `frame_source(i)` gives dataset frame i back. The frames
        are rebuilt under the run's matmul precision, as `add_frame` built them: under `medium`
        a float32 product may round otherwise, and the resumed run would drift from the original."""
        with compute_settings(self.cfg.train.matmul_precision, self.device):
            self._restore(state, frame_source)

    def _restore(self, state: dict, frame_source) -> None:
        self.model.load_state_dict(state["model"])
        if self.average is not None:
            self.average.load_state_dict(state["served"])
        self.optim.load_state_dict(state["optim"])
        self.gen.set_state(state["gen"])
        self.cpu_gen.set_state(state["cpu_gen"])
        self.floor.load_state(state["floor"])
        self.steps, self.origin_set = state["steps"], state["origin_set"]
        self.floor_masks = state["floor_masks"]
        self.freeze_next = state.get("freeze_next", False)
        self.since_keyframe = state.get("since_keyframe", 0)
        if "frame_cloud" in state:
            self.frame_cloud.load_state(state["frame_cloud"])
        if state.get("frozen") is not None:  # checkpoints before the frozen test have none: it freezes anew
            self.frozen = copy.deepcopy(self.model).requires_grad_(False)
            self.frozen.load_state_dict(state["frozen"])
        s = self.cfg.sampling
        cache: dict[int, TrainFrame] = {}

        def rebuild(i: int) -> TrainFrame:
            if i not in cache:
                f = frame_source(i)
                mask = np.unpackbits(self.floor_masks[i], count=f.depth.size).reshape(f.depth.shape).astype(bool)
                normals = depth_normals(f.depth, self.intr, f.pose)
                cache[i] = make_train_frame(
                    f.index,
                    f.timestamp,
                    f.depth,
                    normals,
                    f.pose,
                    mask,
                    s.min_depth,
                    s.max_depth,
                    self.device,
                    keep_floor=s.floor_free_rays > 0,
                )
            return cache[i]

        kf = state["keyframes"]
        self.keyframes.frames = [rebuild(i) for i in kf["indices"]]
        self.keyframes.losses = list(kf["losses"])
        self.keyframes.last_keyframe_time = kf["last_keyframe_time"]
        self.keyframes.evicted = kf.get("evicted", 0)
        self.latest = [rebuild(i) for i in state["latest"]]

    @classmethod
    def load(cls, path: Path, intrinsics: Intrinsics, frame_source=None, device: str | None = None) -> "OnlineSDF":
        state = torch.load(path, map_location="cpu", weights_only=False)
        cfg = Config.from_dict(state["config"])
        if device:
            cfg.train.device = device
        obj = cls(cfg, intrinsics)
        if frame_source is None:  # queries only: the served weights, served as they are
            obj.model.load_state_dict(state.get("served", state["model"]))
            obj.average = None
        else:
            obj.restore(state, frame_source)
        return obj


def make_optimizer(model: SDFModel, cfg: Config) -> torch.optim.Optimizer:
    """AdamW on the MLP; an encoding's own parameters (a feature grid's table) get their own
    learning rate and no weight decay (decay would pull unvisited cells, which hold the map,
    towards zero).

    torch's fused kernel (one pass per tensor, CPU and CUDA): the default multi-tensor step makes
    about ten passes over each parameter, and over the fast preset's 8 MB table that was 15 ms an
    update against 1 ms fused (2-core AMD EPYC). The same update to float rounding."""
    o = cfg.optim
    encoding = list(model.embed.parameters())
    out = [p for n, p in model.named_parameters() if n.startswith("out.")]
    mlp = [p for n, p in model.named_parameters() if not n.startswith(("embed.", "out."))]
    groups = [{"params": mlp}, {"params": out, "lr": o.lr * o.out_lr_scale}]
    groups += [{"params": encoding, "lr": o.grid_lr, "weight_decay": 0.0}] if encoding else []
    fused = all(p.dtype == torch.float32 and p.device.type in ("cpu", "cuda") for p in model.parameters())
    load_torch_dynamo()  # which the optimiser imports, with the environment kept
    return torch.optim.AdamW(groups, lr=o.lr, weight_decay=o.weight_decay, fused=fused)


class Stopwatch:
    """Appends the seconds since the previous call to `timings[stage]`; does nothing without timings."""

    def __init__(self, timings: dict[str, list[float]] | None, device: torch.device):
        import time

        self.timings, self.clock, self.device = timings, time.perf_counter, device
        self.last = self.clock() if timings is not None else 0.0

    def __call__(self, stage: str) -> None:
        if self.timings is None:
            return
        if self.device.type == "cuda":
            torch.cuda.synchronize()
        now = self.clock()
        self.timings.setdefault(stage, []).append(now - self.last)
        self.last = now


def batch_loss(model: SDFModel, points, bounds, g_target, g_valid, cfg: Config):
    """(mean loss, per-sample loss, {term: mean}) of the RNBF loss on one batch, ready for
    loss.backward(): the fused chunked pass (sdf/fused.py) or the plain autograd reference."""
    loss_fn = partial(total_loss, cfg=cfg.loss)
    if cfg.train.fast:
        return fused_loss(model, points, (bounds, g_target, g_valid), loss_fn, loss_grads=partial(total_loss_grads, cfg=cfg.loss))
    s, g = model.sdf_and_grad_reference(points)
    return loss_fn(s, g, bounds, g_target, g_valid)


@torch.no_grad()
def query_model(model: SDFModel, points, chunk: int = 65536) -> tuple[np.ndarray, np.ndarray]:
    """SDF and gradient through the fused path (sdf/fused.py, on its workers), never building a
    graph, with denormals flushed (model.denormals_flushed); `chunk` rows at a time on a GPU."""
    dev = next(model.parameters()).device
    pts = torch.as_tensor(np.asarray(points, np.float32), device=dev).reshape(-1, 3)
    with denormals_flushed():
        s, g = fused_query(model, pts, chunk)
    return s.cpu().numpy(), g.cpu().numpy()
