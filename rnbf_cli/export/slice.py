"""Axis-aligned SDF slices: a .npy grid with a JSON sidecar, and a PNG heat map with the zero and
safety-margin contours, optional gradient arrows, and the camera trajectory."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rnbf_cli.errors import ConfigError, InputError
from rnbf_cli.io import atomic_path, atomic_write_json

AXES = {"x": 0, "y": 1, "z": 2}


@dataclass
class SliceSpec:
    axis: str  # the plane's normal axis
    at: float  # world coordinate along it
    lo: np.ndarray  # (2,) lower corner in the in-plane axes
    voxel: float
    shape: tuple[int, int]

    @property
    def plane_axes(self) -> tuple[int, int]:
        k = AXES[self.axis]
        return tuple(i for i in range(3) if i != k)  # type: ignore[return-value]

    def points(self) -> np.ndarray:
        """(nu * nv, 3) world points, index [i, j] -> u = lo_u + i voxel, v = lo_v + j voxel."""
        iu, iv = np.meshgrid(np.arange(self.shape[0]), np.arange(self.shape[1]), indexing="ij")
        p = np.zeros(self.shape + (3,), np.float64)
        a, b = self.plane_axes
        p[..., a] = self.lo[0] + iu * self.voxel
        p[..., b] = self.lo[1] + iv * self.voxel
        p[..., AXES[self.axis]] = self.at
        return p.reshape(-1, 3).astype(np.float32)

    def index_to_world(self, i: int, j: int) -> np.ndarray:
        p = np.zeros(3)
        a, b = self.plane_axes
        p[a], p[b], p[AXES[self.axis]] = self.lo[0] + i * self.voxel, self.lo[1] + j * self.voxel, self.at
        return p

    def to_dict(self) -> dict:
        names = "xyz"
        a, b = self.plane_axes
        return {"axis": self.axis, "at": self.at, "axes": [names[a], names[b]], "lo": self.lo.tolist(),
                "voxel": self.voxel, "shape": list(self.shape), "units": "metres",
                "index_to_world": f"[i, j] -> {names[a]} = lo[0] + i * voxel, {names[b]} = lo[1] + j * voxel, "
                                  f"{self.axis} = at"}

    @classmethod
    def make(cls, axis: str, at: float, lo3, hi3, voxel: float, max_cells: int = 25_000_000) -> "SliceSpec":
        if axis not in AXES:
            raise ConfigError(f"--axis must be x, y or z (got '{axis}')")
        k = AXES[axis]
        keep = [i for i in range(3) if i != k]
        lo, hi = np.asarray(lo3, float)[keep], np.asarray(hi3, float)[keep]
        if np.any(hi <= lo):
            raise ConfigError(f"empty bounds for the slice: {lo.round(3).tolist()} .. {hi.round(3).tolist()}")
        if voxel <= 0:
            raise ConfigError(f"--resolution must be > 0 (got {voxel})")
        shape = tuple(int(np.floor((h - l) / voxel + 1e-9)) + 1 for l, h in zip(lo, hi))
        if shape[0] * shape[1] > max_cells:
            raise ConfigError(f"a {voxel:g} m slice over these bounds has {shape[0]}x{shape[1]} cells, over "
                              f"the {max_cells} budget; use a coarser --resolution")
        return cls(axis, float(at), lo, float(voxel), shape)  # type: ignore[arg-type]


def height_above_floor(floor: dict | None, height: float) -> tuple[str, float]:
    """The axis and coordinate of the plane `height` metres above a fitted floor plane."""
    if floor is None:
        raise InputError("this run has no fitted floor (floor.json); give --at in world coordinates instead")
    n, d = np.asarray(floor["normal"], float), float(floor["offset"])
    k = int(np.argmax(np.abs(n)))
    if abs(n[k]) < np.cos(np.radians(10)):
        raise InputError(f"the fitted floor is tilted {np.degrees(np.arccos(abs(n[k]))):.0f} deg from every "
                         f"axis; an axis-aligned slice cannot follow it")
    return "xyz"[k], (height - d) / n[k]


def compute_slice(field, spec: SliceSpec) -> tuple[np.ndarray, np.ndarray]:
    s, g = field.query(spec.points())
    return s.reshape(spec.shape), g.reshape(spec.shape + (3,))


def save_slice_arrays(sdf: np.ndarray, spec: SliceSpec, npy: Path, extra: dict | None = None) -> None:
    with atomic_path(npy) as tmp:
        np.save(tmp, sdf.astype(np.float32))
    atomic_write_json(npy.with_suffix(".json"), spec.to_dict() | (extra or {}))


def plot_slice(sdf, grad, spec: SliceSpec, png: Path, *, margin: float | None = 0.3, quiver: bool = False,
               trajectory: np.ndarray | None = None, current: np.ndarray | None = None,
               vmax: float | None = None, title: str = "") -> None:
    """Heat map (diverging, centred on 0, colour bar in metres) with the zero and margin contours."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import TwoSlopeNorm
    a, b = spec.plane_axes
    names = "xyz"
    ext = [spec.lo[0], spec.lo[0] + (spec.shape[0] - 1) * spec.voxel,
           spec.lo[1], spec.lo[1] + (spec.shape[1] - 1) * spec.voxel]
    vmax = vmax or max(float(np.abs(sdf).max()), 1e-3)
    fig, ax = plt.subplots(figsize=(7, 6), dpi=110)
    im = ax.imshow(sdf.T, origin="lower", extent=ext, cmap="RdBu",
                   norm=TwoSlopeNorm(vmin=-vmax, vcenter=0.0, vmax=vmax), interpolation="nearest")
    fig.colorbar(im, ax=ax, label="signed distance (m)")
    u = np.linspace(ext[0], ext[1], spec.shape[0])
    v = np.linspace(ext[2], ext[3], spec.shape[1])
    if sdf.min() < 0 < sdf.max():
        ax.contour(u, v, sdf.T, levels=[0.0], colors="k", linewidths=1.5)
    if margin and sdf.min() < margin < sdf.max():
        ax.contour(u, v, sdf.T, levels=[margin], colors="orange", linewidths=1.2, linestyles="--")
    if quiver:
        step = max(1, min(spec.shape) // 24)
        gu, gv = grad[::step, ::step, a], grad[::step, ::step, b]
        uu, vv = np.meshgrid(u[::step], v[::step], indexing="ij")
        ax.quiver(uu, vv, gu, gv, color="0.2", scale=30, width=0.002)
    if trajectory is not None and len(trajectory):
        ax.plot(trajectory[:, a], trajectory[:, b], "-", color="0.35", lw=1, label="camera path")
    if current is not None:
        ax.plot([current[a]], [current[b]], "o", color="magenta", ms=7, label="camera now")
    handles = [plt.Line2D([], [], color="k", lw=1.5, label="zero level")]
    if margin:
        handles.append(plt.Line2D([], [], color="orange", ls="--", label=f"margin {margin:g} m"))
    ax.legend(handles=handles + ax.get_legend_handles_labels()[0], loc="upper right", fontsize=8)
    ax.set_xlabel(f"{names[a]} (m)")
    ax.set_ylabel(f"{names[b]} (m)")
    ax.set_title(title or f"SDF slice {spec.axis} = {spec.at:.2f} m")
    ax.set_aspect("equal")
    ax.set_xlim(ext[0], ext[1])
    ax.set_ylim(ext[2], ext[3])
    fig.tight_layout()
    with atomic_path(Path(png)) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)


def assemble_animation(pngs: list[Path], out: Path, fps: float = 2.0) -> None:
    """Frames to an animated GIF (Pillow, which matplotlib ships with) or an MP4 (opencv)."""
    out = Path(out)
    if out.suffix == ".gif":
        from PIL import Image
        frames = [Image.open(p).convert("P", palette=Image.ADAPTIVE) for p in pngs]
        with atomic_path(out) as tmp:
            frames[0].save(tmp, format="GIF", save_all=True, append_images=frames[1:],
                           duration=int(1000 / fps), loop=0)
    elif out.suffix == ".mp4":
        import cv2
        first = cv2.imread(str(pngs[0]))
        h, w = first.shape[:2]
        with atomic_path(out) as tmp:
            vw = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
            for p in pngs:
                vw.write(cv2.resize(cv2.imread(str(p)), (w, h)))
            vw.release()
    else:
        raise ConfigError(f"--animation must end in .gif or .mp4 (got '{out.name}')")
