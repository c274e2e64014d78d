"""A posed RGB-D sequence rendered from a mesh along a trajectory, with a depth-noise model,
written as a normalized dataset (what `rnbf render` makes, and the evaluation renders)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rnbf_cli.errors import ConfigError, InputError
from rnbf_cli.geometry.camera import Intrinsics


@dataclass
class RenderOptions:
    intrinsics: Intrinsics | None = None  # default: cam_params.json beside the mesh
    scale: float = 1.0  # resize the camera by this factor
    first: int | None = None  # the first N poses
    every: int = 1  # every N-th pose
    fps: float = 30.0  # frame rate when the poses carry no timestamps
    noise: str = "none"  # none | kinect | d435 | a YAML file
    seed: int = 0  # the noise seed
    force: bool = False

    def validate(self) -> None:
        if self.every < 1 or not self.scale > 0 or not 0 < self.fps < 1e6 or (self.first is not None and self.first < 1):
            raise ConfigError("--every and --first must be >= 1, and --scale and --fps > 0")


def camera_for(mesh: Path, opts: RenderOptions) -> Intrinsics:
    """The camera to render with, checked before any ray is cast (a typo can ask for 10^10 pixels)."""
    params = Path(mesh).parent / "cam_params.json"
    if opts.intrinsics is not None:
        intr, where, error = opts.intrinsics, "--intrinsics", ConfigError
    elif params.exists():
        from rnbf_cli.readers.replica import load_cam_params

        intr, where, error = load_cam_params(params)[0], str(params), InputError
    else:
        raise InputError(f"{mesh}: no cam_params.json beside it; pass --intrinsics 'fx fy cx cy w h'")
    if opts.scale != 1.0:
        intr, where, error = intr.scaled(opts.scale), f"{where} at --scale {opts.scale:g}", ConfigError
    return intr.validate(where, error)


def render_dataset(
    mesh: Path, out: Path, poses_file: Path, opts: RenderOptions, on_start: Callable[[int], Callable[[int], None]] | None = None
) -> dict:
    """Render, add noise, write the dataset; returns its manifest. `on_start(n)` may return a
    callable that is told of each frame written."""
    from rnbf_cli.dataset.store import write_dataset
    from rnbf_cli.dataset.trajectory import load_trajectory
    from rnbf_cli.readers.base import DropLog, Frame
    from rnbf_cli.render.noise import load_noise
    from rnbf_cli.render.raycast import MeshRenderer

    opts.validate()
    model = load_noise(opts.noise)
    intr = camera_for(mesh, opts)
    stamps, P = load_trajectory(poses_file)
    idx = np.arange(len(P))[: opts.first or len(P)][:: opts.every]
    if not len(idx):
        raise ConfigError("no poses selected (check --first / --every)")
    stamps = np.arange(len(P)) / opts.fps if stamps is None else stamps
    renderer = MeshRenderer(mesh)
    rng = np.random.default_rng(opts.seed)

    def frames():
        for k, i in enumerate(idx):
            r = renderer.render(P[i], intr)
            yield Frame(k, float(stamps[i]), model.apply(r.depth, rng), P[i], intr, r.rgb, name=f"pose {i}")

    noise_file = [Path(opts.noise)] if Path(opts.noise).is_file() else []  # an input too: never replaced
    return write_dataset(
        frames(),
        out,
        source=str(mesh),
        source_format="render",
        drops=DropLog(),
        depth_scale=5000.0,
        force=opts.force,
        inputs=(mesh, poses_file, *noise_file),
        extra={
            "gt_mesh": str(Path(mesh).resolve()),
            "poses_file": str(Path(poses_file).resolve()),
            "pose_indices": idx.tolist(),
            "noise": model.to_dict(),
            "noise_seed": opts.seed,
        },
        on_frame=on_start(len(idx)) if on_start else None,
    )
