"""`rnbf ingest` and `rnbf info`."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from rnbf_cli.cli.common import (
    emit_json,
    handle_errors,
    parse_extrinsic,
    parse_intrinsics,
    print_warnings,
    progress,
    stdout,
)

FormatOpt = typer.Option(None, "--format", help="Source format; guessed from the path when omitted.")
IntrinsicsOpt = typer.Option(None, help="'fx fy cx cy \\[w h]', overriding the source.")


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
    max_pose_gap: float = typer.Option(
        0.25, help="Drop frames whose pose would be interpolated across a longer gap (s) in the pose track or /tf."
    ),
    intrinsics: Optional[str] = IntrinsicsOpt,
    depth_scale: Optional[float] = typer.Option(None, help="Source depth units per metre (integer depth)."),
    fps: float = typer.Option(30.0, help="Frame rate for folders without timestamps."),
    depth_topic: Optional[str] = typer.Option(None, help="Bag depth topic."),
    color_topic: Optional[str] = typer.Option(None, help="Bag colour topic."),
    info_topic: Optional[str] = typer.Option(None, help="Bag CameraInfo topic."),
    pose_topic: Optional[str] = typer.Option(None, help="Odometry/PoseStamped/TransformStamped topic."),
    world_frame: Optional[str] = typer.Option(None, help="TF world frame (default: the tree's root)."),
    camera_frame: Optional[str] = typer.Option(None, help="TF camera optical frame (default: depth header)."),
    extrinsic: Optional[str] = typer.Option(None, help="Pose frame -> camera: 'x y z qx qy qz qw' or a 4x4 file."),
    out_scale: Optional[float] = typer.Option(
        None, "--out-depth-scale", help="Stored uint16 units per metre (default: the source's, else 5000)."
    ),
    color_format: str = typer.Option("png", help="Stored colour: png or jpg."),
    json_out: bool = typer.Option(False, "--json", help="Print the manifest as JSON on stdout."),
):
    """Read a recording into the normalized dataset every other command uses."""
    from rnbf_cli.dataset.ingest import IngestOptions
    from rnbf_cli.dataset.ingest import ingest as ingest_source
    from rnbf_cli.readers.base import ReadOptions

    read = ReadOptions(
        every=every,
        start=start,
        end=end,
        max_frames=max_frames,
        max_dt=max_dt,
        max_pose_gap=max_pose_gap,
        intrinsics=parse_intrinsics(intrinsics),
        depth_scale=depth_scale,
        fps=fps,
        depth_topic=depth_topic,
        color_topic=color_topic,
        info_topic=info_topic,
        pose_topic=pose_topic,
        world_frame=world_frame,
        camera_frame=camera_frame,
        extrinsic=parse_extrinsic(extrinsic),
    ).validate()
    opts = IngestOptions(
        fmt=fmt,
        out_depth_scale=out_scale,
        color_format=color_format,
        force=force,
        inputs=(Path(extrinsic),) if extrinsic and Path(extrinsic).is_file() else (),
    )
    with progress() as bar:
        manifest = ingest_source(src, out, read, opts, on_start=lambda n: _counter(bar, n))
    print_warnings(manifest["warnings"])
    emit_json(manifest) if json_out else print_summary(manifest, out)


def _counter(bar, total: int):
    task = bar.add_task("ingest", total=total, rate="")
    return lambda k: bar.update(task, advance=1, rate=f"{bar.tasks[0].speed or 0:.1f} fr/s")


def info(
    src: Path = typer.Argument(..., help="A bag, an image folder, or an rnbf dataset."),
    fmt: Optional[str] = FormatOpt,
    intrinsics: Optional[str] = typer.Option(None, help="'fx fy cx cy \\[w h]' for folders without any."),
    json_out: bool = typer.Option(False, "--json", help="Print JSON on stdout."),
):
    """Show what a source holds: topics, TF tree and duration for bags; frames and intrinsics for folders."""
    from rnbf_cli.dataset.sources import describe_source
    from rnbf_cli.readers.base import ReadOptions

    desc = describe_source(src, fmt, ReadOptions(intrinsics=parse_intrinsics(intrinsics)))
    emit_json(desc) if json_out else print_source(desc)


def print_source(desc: dict) -> None:
    stdout.print(f"[bold]{desc['path']}[/bold]  format: {desc['format']}  duration: {desc.get('duration_s', 0):.2f} s")
    if "topics" in desc:  # plain lines, never a table that would cut long topic names short
        width = max(len(r["type"]) for r in desc["topics"])
        stdout.print(f"{'messages':>8}  {'type':<{width}}  topic", markup=False)
        for row in desc["topics"]:
            stdout.print(f"{row['count']:>8}  {row['type']:<{width}}  {row['topic']}", markup=False, soft_wrap=True)
        stdout.print("TF tree: " + ("; ".join(desc["tf_tree"]) or "none"), soft_wrap=True)
        return
    i = desc["intrinsics"]
    stdout.print(
        f"frames: {desc['frames']}  image: {i['width']}x{i['height']}  "
        f"fx={i['fx']:g} fy={i['fy']:g} cx={i['cx']:g} cy={i['cy']:g}  "
        f"depth scale: {desc['depth_scale']:g}  colour: {'yes' if desc['has_color'] else 'no'}"
    )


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


def register(app: typer.Typer) -> None:
    app.command()(handle_errors(ingest))
    app.command()(handle_errors(info))
