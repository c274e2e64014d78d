"""`rnbf ingest` and `rnbf info`."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from rnbf_cli.cli.common import console, emit_json, handle_errors, parse_floats, progress, stdout


def _read_options(every, start, end, max_frames, max_dt, intrinsics, depth_scale, fps, depth_topic,
                  color_topic, info_topic, pose_topic, world_frame, camera_frame, extrinsic):
    import numpy as np

    from rnbf_cli.errors import ConfigError
    from rnbf_cli.geometry.camera import Intrinsics
    from rnbf_cli.geometry.poses import pose_from_tq
    from rnbf_cli.readers.base import ReadOptions

    if every < 1:
        raise ConfigError(f"--every must be >= 1 (got {every})")
    intr = None
    if (vals := parse_floats(intrinsics, (4, 6), "--intrinsics")) is not None:
        w, h = (int(vals[4]), int(vals[5])) if len(vals) == 6 else (0, 0)
        intr = Intrinsics(w, h, *vals[:4])
    ext = None
    if extrinsic is not None:
        if Path(extrinsic).is_file():
            ext = np.loadtxt(extrinsic).reshape(4, 4)
        else:
            v = parse_floats(extrinsic, (7,), "--extrinsic")
            ext = pose_from_tq(v[:3], v[3:])
    return ReadOptions(every=every, start=start, end=end, max_frames=max_frames, max_dt=max_dt,
                       intrinsics=intr, depth_scale=depth_scale, fps=fps, depth_topic=depth_topic,
                       color_topic=color_topic, info_topic=info_topic, pose_topic=pose_topic,
                       world_frame=world_frame, camera_frame=camera_frame, extrinsic=ext)


# Options shared by ingest and info (typer needs them spelled out per command).
FormatOpt = typer.Option(None, "--format", help="Source format; guessed from the path when omitted.")


def register(app: typer.Typer) -> None:
    @app.command()
    @handle_errors
    def ingest(
        src: Path = typer.Argument(..., help="A .bag file, a ROS2 bag folder, or an image folder."),
        out: Path = typer.Argument(..., help="Output dataset folder (written atomically)."),
        fmt: Optional[str] = FormatOpt,
        force: bool = typer.Option(False, "--force", help="Replace OUT if it exists."),
        every: int = typer.Option(1, help="Keep every N-th frame."),
        start: Optional[float] = typer.Option(None, help="Skip frames before this many seconds."),
        end: Optional[float] = typer.Option(None, help="Stop after this many seconds."),
        max_frames: Optional[int] = typer.Option(None, help="Keep at most N frames."),
        max_dt: float = typer.Option(0.02, help="Colour/pose matching tolerance in seconds."),
        intrinsics: Optional[str] = typer.Option(None, help="'fx fy cx cy [w h]', overriding the source."),
        depth_scale: Optional[float] = typer.Option(None, help="Source depth units per metre (integer depth)."),
        fps: float = typer.Option(30.0, help="Frame rate for folders without timestamps."),
        depth_topic: Optional[str] = typer.Option(None, help="Bag depth topic."),
        color_topic: Optional[str] = typer.Option(None, help="Bag colour topic."),
        info_topic: Optional[str] = typer.Option(None, help="Bag CameraInfo topic."),
        pose_topic: Optional[str] = typer.Option(None, help="Odometry/PoseStamped/TransformStamped topic."),
        world_frame: Optional[str] = typer.Option(None, help="TF world frame (default: the tree's root)."),
        camera_frame: Optional[str] = typer.Option(None, help="TF camera optical frame (default: depth header)."),
        extrinsic: Optional[str] = typer.Option(None, help="Pose frame -> camera: 'x y z qx qy qz qw' or a 4x4 file."),
        out_scale: Optional[float] = typer.Option(None, "--out-depth-scale", help="Stored uint16 units per metre (default: the source's, else 5000)."),
        color_format: str = typer.Option("png", help="Stored colour: png or jpg."),
        json_out: bool = typer.Option(False, "--json", help="Print the manifest as JSON on stdout."),
    ):
        """Read a recording into the normalized dataset every other command uses."""
        from rnbf_cli.dataset.store import write_dataset
        from rnbf_cli.errors import ConfigError
        from rnbf_cli.io import check_output_free
        from rnbf_cli.readers.registry import guess_format, open_source

        if color_format not in ("png", "jpg"):
            raise ConfigError(f"--color-format must be png or jpg (got '{color_format}')")
        check_output_free(out, force)
        opts = _read_options(every, start, end, max_frames, max_dt, intrinsics, depth_scale, fps,
                             depth_topic, color_topic, info_topic, pose_topic, world_frame,
                             camera_frame, extrinsic)
        fmt = fmt or guess_format(src)
        reader = open_source(src, fmt, opts)
        extra = {}
        if getattr(reader, "pose_source", None):
            extra["pose_source"] = reader.pose_source
        if getattr(reader, "distortion", None) and any(abs(d) > 1e-9 for d in reader.distortion):
            extra["distortion"] = reader.distortion
            console.print("[yellow]warning:[/yellow] camera has non-zero distortion; frames are stored as "
                          "recorded (not undistorted)")
        with progress() as bar:
            task = bar.add_task("ingest", total=len(reader), rate="")
            manifest = write_dataset(
                iter(reader), out, source=str(src), source_format=fmt, drops=reader.drops,
                depth_scale=out_scale or getattr(reader, "lossless_depth_scale", None) or 5000.0, color_format=color_format, force=force, extra=extra,
                on_frame=lambda k: bar.update(task, advance=1, rate=f"{bar.tasks[0].speed or 0:.1f} fr/s"))
        if json_out:
            emit_json(manifest)
        else:
            print_summary(manifest, out)

    @app.command()
    @handle_errors
    def info(
        src: Path = typer.Argument(..., help="A bag, an image folder, or an rnbf dataset."),
        fmt: Optional[str] = FormatOpt,
        intrinsics: Optional[str] = typer.Option(None, help="'fx fy cx cy [w h]' for folders without any."),
        json_out: bool = typer.Option(False, "--json", help="Print JSON on stdout."),
    ):
        """Show what a source holds: topics, TF tree and duration for bags; frames and intrinsics for folders."""
        from rnbf_cli.readers.registry import guess_format, open_source

        fmt = fmt or guess_format(src)
        if fmt in ("ros1", "ros2"):
            from rnbf_cli.readers.registry import _bag_path
            from rnbf_cli.readers.rosbag import inspect_bag
            desc = inspect_bag(_bag_path(src))
        else:
            opts = _read_options(1, None, None, None, 0.02, intrinsics, None, 30.0, *[None] * 7)
            desc = open_source(src, fmt, opts).describe()
        if json_out:
            emit_json(desc)
            return
        from rich.table import Table
        stdout.print(f"[bold]{desc['path']}[/bold]  format: {desc['format']}  "
                     f"duration: {desc.get('duration_s', 0):.2f} s")
        if "topics" in desc:
            t = Table("topic", "type", "messages")
            for row in desc["topics"]:
                t.add_row(row["topic"], row["type"], str(row["count"]))
            stdout.print(t)
            stdout.print("TF tree: " + ("; ".join(desc["tf_tree"]) or "none"))
        else:
            i = desc["intrinsics"]
            stdout.print(f"frames: {desc['frames']}  image: {i['width']}x{i['height']}  "
                         f"fx={i['fx']:g} fy={i['fy']:g} cx={i['cx']:g} cy={i['cy']:g}  "
                         f"depth scale: {desc['depth_scale']:g}  colour: {'yes' if desc['has_color'] else 'no'}")


def print_summary(manifest: dict, out: Path) -> None:
    from rich.table import Table
    i = manifest["intrinsics"]
    t = Table(title=f"dataset {out}", show_header=False)
    t.add_row("source", f"{manifest['source']} ({manifest['source_format']})")
    t.add_row("frames", str(manifest["frame_count"]))
    t.add_row("duration", f"{manifest['duration_s']:.2f} s")
    t.add_row("image", f"{i['width']}x{i['height']}, fx={i['fx']:g} fy={i['fy']:g} cx={i['cx']:g} cy={i['cy']:g}")
    t.add_row("depth scale", f"{manifest['depth_scale']:g} units/m")
    t.add_row("colour", "yes" if manifest["color"] else "no")
    if manifest.get("pose_source"):
        t.add_row("poses from", manifest["pose_source"])
    dropped = manifest["dropped"]
    t.add_row("dropped frames", ", ".join(f"{k}: {v}" for k, v in dropped.items()) or "none")
    t.add_row("invalid depth pixels zeroed", str(manifest["invalid_depth_pixels"]))
    stdout.print(t)
