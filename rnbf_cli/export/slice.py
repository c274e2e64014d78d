"""Axis-aligned SDF slices: a .npy grid with a JSON sidecar, and a PNG heat map with the zero and
safety-margin contours, optional gradient arrows, and the camera trajectory."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rnbf_cli.errors import ConfigError, InputError
from rnbf_cli.io import atomic_path, atomic_write_json
from rnbf_cli.output import check_file_replaceable

AXES = {"x": 0, "y": 1, "z": 2}


@dataclass
class SliceSpec:
    """A planar grid: world = origin + i * voxel * u + j * voxel * v, for i < shape[0], j < shape[1].

    Axis-aligned slices (`--axis z --at 0.3`) have u, v along world axes and report world
    coordinates; floor-relative slices lie in a plane parallel to the fitted floor.
    """

    origin: np.ndarray
    u: np.ndarray
    v: np.ndarray
    voxel: float
    shape: tuple[int, int]
    axis: str | None = None  # set for axis-aligned slices
    at: float | None = None
    height_above_floor: float | None = None

    @property
    def normal(self) -> np.ndarray:
        return np.cross(self.u, self.v)

    @property
    def lo(self) -> np.ndarray:
        """In-plane coordinates of index (0, 0): world coordinates for axis-aligned slices, the
        world point's projection on (u, v) for a plane (what cbf-check's paths are drawn in)."""
        if self.axis is not None:
            a, b = self.plane_axes
            return np.array([self.origin[a], self.origin[b]])
        return np.array([self.origin @ self.u, self.origin @ self.v])

    @property
    def plane_axes(self) -> tuple[int, int]:
        k = AXES[self.axis]
        return tuple(i for i in range(3) if i != k)  # type: ignore[return-value]

    @property
    def axis_names(self) -> tuple[str, str]:
        if self.axis is None:
            return "plane x", "plane y"
        a, b = self.plane_axes
        return "xyz"[a], "xyz"[b]

    def index_to_world(self, i, j) -> np.ndarray:
        return (
            self.origin
            + np.multiply.outer(np.asarray(i, float) * self.voxel, self.u)
            + np.multiply.outer(np.asarray(j, float) * self.voxel, self.v)
        )

    def points(self) -> np.ndarray:
        iu, iv = np.meshgrid(np.arange(self.shape[0]), np.arange(self.shape[1]), indexing="ij")
        return self.index_to_world(iu, iv).reshape(-1, 3).astype(np.float32)

    def project(self, pts: np.ndarray) -> np.ndarray:
        """World points to the plot's in-plane coordinates (N, 2)."""
        d = np.asarray(pts, float) - self.origin
        return np.stack([d @ self.u, d @ self.v], -1) + self.lo

    def to_dict(self) -> dict:
        d = {
            "origin": self.origin.tolist(),
            "u": self.u.tolist(),
            "v": self.v.tolist(),
            "voxel": self.voxel,
            "shape": list(self.shape),
            "units": "metres",
            "index_to_world": "[i, j] -> origin + i * voxel * u + j * voxel * v",
        }
        if self.axis is not None:
            a, b = self.axis_names
            d |= {"axis": self.axis, "at": self.at, "axes": [a, b], "lo": self.lo.tolist()}
        if self.height_above_floor is not None:
            d |= {"height_above_floor": self.height_above_floor, "normal": self.normal.tolist()}
        return d

    @classmethod
    def make(cls, axis: str, at: float, lo3, hi3, voxel: float, max_cells: int = 25_000_000) -> "SliceSpec":
        """An axis-aligned slice over the box [lo3, hi3]."""
        if axis not in AXES:
            raise ConfigError(f"--axis must be x, y or z (got '{axis}')")
        k = AXES[axis]
        keep = [i for i in range(3) if i != k]
        lo, hi = np.asarray(lo3, float)[keep], np.asarray(hi3, float)[keep]
        shape = _shape(lo, hi, voxel, max_cells)
        origin = np.zeros(3)
        origin[keep], origin[k] = lo, at
        u, v = np.eye(3)[keep[0]], np.eye(3)[keep[1]]
        return cls(origin, u, v, float(voxel), shape, axis, float(at))

    @classmethod
    def on_plane(cls, normal, offset: float, height: float, lo3, hi3, voxel: float, max_cells: int = 25_000_000) -> "SliceSpec":
        """The plane normal . p + offset = height, clipped to the box [lo3, hi3]."""
        from rnbf_cli.geometry.up import plane_axes

        n = np.asarray(normal, float) / np.linalg.norm(normal)
        lo3, hi3 = np.asarray(lo3, float), np.asarray(hi3, float)
        u, v = plane_axes(n)  # the frame every top-down figure uses
        c = (lo3 + hi3) / 2
        p0 = c - (n @ c + offset - height) * n
        corners = np.array([[x, y, z] for x in (lo3[0], hi3[0]) for y in (lo3[1], hi3[1]) for z in (lo3[2], hi3[2])])
        a, b = (corners - p0) @ u, (corners - p0) @ v
        shape = _shape(np.array([a.min(), b.min()]), np.array([a.max(), b.max()]), voxel, max_cells)
        return cls(p0 + a.min() * u + b.min() * v, u, v, float(voxel), shape, height_above_floor=float(height))


def _shape(lo, hi, voxel, max_cells) -> tuple[int, int]:
    from rnbf_cli.export.grid import grid_shape

    if np.any(hi <= lo):
        raise ConfigError(f"empty bounds for the slice: {np.round(lo, 3).tolist()} .. {np.round(hi, 3).tolist()}")
    if not voxel > 0:
        raise ConfigError(f"--resolution must be > 0 (got {voxel})")
    shape = grid_shape(lo, hi, voxel)
    if shape[0] * shape[1] > max_cells:
        raise ConfigError(
            f"a {voxel:g} m slice over these bounds has {shape[0]}x{shape[1]} cells, over "
            f"the {max_cells} budget; use a coarser --resolution"
        )
    return shape  # type: ignore[return-value]


def compute_slice(field, spec: SliceSpec) -> tuple[np.ndarray, np.ndarray]:
    s, g = field.query(spec.points())
    return s.reshape(spec.shape), g.reshape(spec.shape + (3,))


def save_slice_arrays(sdf: np.ndarray, spec: SliceSpec, npy: Path, extra: dict | None = None) -> None:
    with atomic_path(npy) as tmp:
        np.save(tmp, sdf.astype(np.float32))
    atomic_write_json(npy.with_suffix(".json"), spec.to_dict() | (extra or {}))


def plot_slice(
    sdf,
    grad,
    spec: SliceSpec,
    png: Path,
    *,
    margin: float | None = 0.3,
    quiver: bool = False,
    trajectory: np.ndarray | None = None,
    current: np.ndarray | None = None,
    vmax: float | None = None,
    title: str = "",
) -> None:
    """Heat map (diverging, centred on 0, colour bar in metres) with the zero and margin contours."""
    from matplotlib.colors import TwoSlopeNorm
    from matplotlib.lines import Line2D

    from rnbf_cli.plots import save_png, subplots

    na, nb = spec.axis_names
    ext = [spec.lo[0], spec.lo[0] + (spec.shape[0] - 1) * spec.voxel, spec.lo[1], spec.lo[1] + (spec.shape[1] - 1) * spec.voxel]
    vmax = vmax or max(float(np.abs(sdf).max()), 1e-3)
    fig, ax = subplots(figsize=(7, 6), dpi=110)
    im = ax.imshow(
        sdf.T,
        origin="lower",
        extent=ext,
        cmap="RdBu",
        norm=TwoSlopeNorm(vmin=-vmax, vcenter=0.0, vmax=vmax),
        interpolation="nearest",
    )
    fig.colorbar(im, ax=ax, label="signed distance (m)")
    u = np.linspace(ext[0], ext[1], spec.shape[0])
    v = np.linspace(ext[2], ext[3], spec.shape[1])
    if sdf.min() < 0 < sdf.max():
        ax.contour(u, v, sdf.T, levels=[0.0], colors="k", linewidths=1.5)
    if margin and sdf.min() < margin < sdf.max():
        ax.contour(u, v, sdf.T, levels=[margin], colors="orange", linewidths=1.2, linestyles="--")
    if quiver:
        step = max(1, min(spec.shape) // 24)
        gu, gv = grad[::step, ::step] @ spec.u, grad[::step, ::step] @ spec.v
        uu, vv = np.meshgrid(u[::step], v[::step], indexing="ij")
        ax.quiver(uu, vv, gu, gv, color="0.2", scale=30, width=0.002)
    if trajectory is not None and len(trajectory):
        tr = spec.project(trajectory)
        ax.plot(tr[:, 0], tr[:, 1], "-", color="0.35", lw=1, label="camera path")
    if current is not None:
        cp = spec.project(np.asarray(current)[None])[0]
        ax.plot([cp[0]], [cp[1]], "o", color="magenta", ms=7, label="camera now")
    handles = [Line2D([], [], color="k", lw=1.5, label="zero level")]
    if margin:
        handles.append(Line2D([], [], color="orange", ls="--", label=f"margin {margin:g} m"))
    ax.legend(handles=handles + ax.get_legend_handles_labels()[0], loc="upper right", fontsize=8)
    ax.set_xlabel(f"{na} (m)")
    ax.set_ylabel(f"{nb} (m)")
    ax.set_title(title or "SDF slice")
    ax.set_aspect("equal")
    ax.set_xlim(ext[0], ext[1])
    ax.set_ylim(ext[2], ext[3])
    fig.tight_layout()
    save_png(fig, png)


def assemble_animation(pngs: list[Path], out: Path, fps: float = 2.0) -> None:
    """Frames to an animated GIF (Pillow, which matplotlib ships with) or an MP4 (opencv)."""
    out = Path(out)
    if out.suffix == ".gif":
        from PIL import Image

        frames = [Image.open(p).convert("P", palette=Image.ADAPTIVE) for p in pngs]
        with atomic_path(out) as tmp:
            frames[0].save(tmp, format="GIF", save_all=True, append_images=frames[1:], duration=int(1000 / fps), loop=0)
    elif out.suffix == ".mp4":
        import shutil
        import tempfile

        from rnbf_cli.opencv import cv2
        from rnbf_cli.readers.images import read_image

        first = read_image(pngs[0], cv2.IMREAD_COLOR)
        h, w = first.shape[:2]
        with atomic_path(out) as tmp, tempfile.TemporaryDirectory() as scratch:
            video = Path(scratch) / "series.mp4"  # an ASCII path: OpenCV's writer needs one
            vw = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
            for p in pngs:
                vw.write(cv2.resize(read_image(p, cv2.IMREAD_COLOR), (w, h)))
            vw.release()
            shutil.copyfile(video, tmp)
    else:
        raise ConfigError(f"--animation must end in .gif or .mp4 (got '{out.name}')")


class SliceWriter:
    """The slice plane of a run (axis-aligned, or parallel to its fitted floor) and the writing of
    one slice of a field on it: .npy + JSON sidecar and the PNG, named by plane and time."""

    def __init__(self, run, opts, out: Path, lo, hi):
        self.run, self.opts, self.out = run, opts, Path(out)
        if opts.above_floor is not None:  # a plane parallel to the fitted floor, even where it is tilted
            plane = run.floor_plane()
            if plane is None:
                raise InputError(f"{run.path}: this run has no fitted floor; give --at in world coordinates instead")
            self.spec = SliceSpec.on_plane(plane.normal, plane.offset, opts.above_floor, lo, hi, opts.resolution)
            self.where = f"floor{opts.above_floor:+.2f}"
        else:
            self.spec = SliceSpec.make(opts.axis, opts.at, lo, hi, opts.resolution)
            self.where = f"{self.spec.axis}{self.spec.at:+.2f}"
        ds = run.dataset()
        self.traj, self.stamps, self.t0 = ds.poses[:, :3, 3], ds.timestamps, float(ds.timestamps[0])

    def stem(self, field, t: float | None) -> str:
        if t is not None:  # a series: named by the requested time
            return f"slice_{self.where}_t{t:06.2f}"
        return f"slice_{self.where}" + ("" if field.time is None else f"_t{field.time - self.t0:06.2f}")

    def write(self, field, t: float | None = None, vmax: float | None = None) -> dict:
        sdf, grad = compute_slice(field, self.spec)
        stem = self.stem(field, t)
        npy, png = self.out / f"{stem}.npy", self.out / f"{stem}.png"
        for p in (npy, png):
            check_file_replaceable(p, self.opts.force, "slice file", None)
        ft = field.time
        seen = self.traj if ft is None else self.traj[self.stamps <= ft + 1e-9]
        save_slice_arrays(sdf, self.spec, npy, {"model": field.label, "time_s": None if ft is None else round(ft - self.t0, 6)})
        title = (
            f"SDF {self.opts.above_floor:g} m above the fitted floor"
            if self.opts.above_floor is not None
            else f"SDF {self.spec.axis} = {self.spec.at:.2f} m"
        )
        title += "" if ft is None else f", t = {ft - self.t0:.1f} s"
        plot_slice(
            sdf,
            grad,
            self.spec,
            png,
            margin=self.opts.safety_margin,
            quiver=self.opts.quiver,
            trajectory=seen,
            current=seen[-1] if len(seen) else None,
            vmax=vmax,
            title=title,
        )
        return {"npy": str(npy), "png": str(png), "model": field.label, "min": float(sdf.min()), "max": float(sdf.max())}
