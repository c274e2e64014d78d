"""`rnbf render`: a posed RGB-D sequence of a mesh, with a depth-noise model, as a dataset."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from rnbf_cli.cli.common import emit_json, handle_errors, parse_floats, progress


def load_poses(path: Path):
    """Camera-to-world poses from traj.txt (16 floats a line), TUM groundtruth (t tx ty tz qx qy qz
    qw) or an rnbf dataset folder; returns (stamps or None, poses)."""
    import numpy as np

    from rnbf_cli.errors import InputError
    from rnbf_cli.geometry.poses import pose_from_tq
    path = Path(path)
    if path.is_dir():
        from rnbf_cli.dataset.store import Dataset
        ds = Dataset(path)
        return ds.timestamps, ds.poses
    if not path.exists():
        raise InputError(f"{path}: pose file not found")
    rows = [l.split() for l in path.read_text().splitlines() if l.strip() and not l.startswith("#")]
    if rows and all(len(r) == 16 for r in rows):
        return None, np.array(rows, float).reshape(-1, 4, 4)
    if rows and all(len(r) == 8 for r in rows):
        v = np.array(rows, float)
        return v[:, 0], np.array([pose_from_tq(r[1:4], r[4:8]) for r in v])
    raise InputError(f"{path}: poses need 16 floats (a 4x4) or 8 (TUM) per line")


def register(app: typer.Typer) -> None:
    @app.command()
    @handle_errors
    def render(
        mesh: Path = typer.Argument(..., help="A triangle mesh (PLY, OBJ, ...), e.g. replica-office0/mesh.ply."),
        out: Path = typer.Argument(..., help="Output dataset folder."),
        poses: Path = typer.Option(..., "--poses", help="traj.txt, TUM groundtruth.txt, or a dataset folder."),
        intrinsics: Optional[str] = typer.Option(None, help="'fx fy cx cy w h' (default: cam_params.json beside the mesh)."),
        scale: float = typer.Option(1.0, help="Resize the camera by this factor (e.g. 0.5)."),
        first: Optional[int] = typer.Option(None, help="Use the first N poses."),
        every: int = typer.Option(1, help="Use every N-th pose."),
        fps: float = typer.Option(30.0, help="Frame rate when the poses carry no timestamps."),
        noise: str = typer.Option("none", help="none | kinect | d435 | a YAML file of noise parameters."),
        seed: int = typer.Option(0, help="Noise seed."),
        force: bool = typer.Option(False, "--force", help="Replace OUT."),
        json_out: bool = typer.Option(False, "--json", help="Print the manifest as JSON."),
    ):
        """Render a posed RGB-D sequence of a mesh (open3d raycasting) into the normalized dataset."""
        import numpy as np

        from rnbf_cli.cli.ingest import print_summary
        from rnbf_cli.dataset.store import write_dataset
        from rnbf_cli.errors import ConfigError, InputError
        from rnbf_cli.geometry.camera import Intrinsics
        from rnbf_cli.io import check_output_free
        from rnbf_cli.readers.base import DropLog, Frame
        from rnbf_cli.render.noise import load_noise
        from rnbf_cli.render.raycast import MeshRenderer

        check_output_free(out, force)
        if every < 1 or scale <= 0:
            raise ConfigError("--every must be >= 1 and --scale > 0")
        model = load_noise(noise)
        if intrinsics:
            v = parse_floats(intrinsics, (6,), "--intrinsics")
            intr = Intrinsics(int(v[4]), int(v[5]), *v[:4])
        elif (mesh.parent / "cam_params.json").exists():
            from rnbf_cli.readers.replica import load_cam_params
            intr, _ = load_cam_params(mesh.parent / "cam_params.json")
        else:
            raise InputError(f"{mesh}: no cam_params.json beside it; pass --intrinsics 'fx fy cx cy w h'")
        if scale != 1.0:
            intr = intr.scaled(scale)
        stamps, P = load_poses(poses)
        idx = np.arange(len(P))[: first or len(P)][::every]
        if not len(idx):
            raise ConfigError("no poses selected (check --first / --every)")
        stamps = (np.arange(len(P)) / fps if stamps is None else stamps)
        renderer = MeshRenderer(mesh)
        rng = np.random.default_rng(seed)

        def frames():
            for k, i in enumerate(idx):
                r = renderer.render(P[i], intr)
                yield Frame(k, float(stamps[i]), model.apply(r.depth, rng), P[i], intr, r.rgb, name=f"pose {i}")

        with progress() as bar:
            task = bar.add_task("render", total=len(idx), rate="")
            manifest = write_dataset(frames(), out, source=str(mesh), source_format="render", drops=DropLog(),
                                     depth_scale=5000.0, force=force,
                                     extra={"gt_mesh": str(mesh.resolve()), "poses_file": str(poses.resolve()),
                                            "pose_indices": idx.tolist(), "noise": model.to_dict(), "noise_seed": seed},
                                     on_frame=lambda k: bar.advance(task))
        emit_json(manifest) if json_out else print_summary(manifest, out)
