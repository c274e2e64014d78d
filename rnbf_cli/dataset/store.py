"""Write (atomically) and read the normalized dataset.

Layout of a dataset folder:
  manifest.json     format version, source, units, intrinsics, depth scale, frame count, drops
  poses.npy         (N, 4, 4) float64 camera-to-world, optical frame (x right, y down, z forward)
  timestamps.npy    (N,) float64 seconds
  depth/000000.png  uint16, metres * depth_scale (0 = no reading)
  rgb/000000.png    uint8 RGB (stored as PNG, or JPEG with --color-format jpg)
"""

from __future__ import annotations

import json
import time
import tokenize
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np

from rnbf_cli.errors import InputError
from rnbf_cli.geometry.camera import Intrinsics
from rnbf_cli.geometry.poses import pose_problem
from rnbf_cli.io import atomic_write_json, resolve_beside
from rnbf_cli.opencv import cv2
from rnbf_cli.output import output_dir
from rnbf_cli.readers.base import DropLog, Frame, Reader
from rnbf_cli.readers.images import read_image
from rnbf_cli.version import __version__

FORMAT_VERSION = 1
MANIFEST = "manifest.json"


def write_dataset(
    frames: Iterable[Frame],
    out: Path,
    *,
    source: str,
    source_format: str,
    drops: DropLog,
    depth_scale: float = 5000.0,
    color_format: str = "png",
    force: bool = False,
    extra: dict | None = None,
    on_frame: Callable[[int], None] | None = None,
    inputs=(),
) -> dict:
    """Write frames into `out` atomically; returns the manifest.

    Frames without a single valid depth pixel are dropped and counted. Depth beyond what uint16
    can hold at `depth_scale` is zeroed and counted.
    """
    max_depth = 65535 / depth_scale
    with output_dir(out, force=force, marker=MANIFEST, kind="dataset", inputs=inputs) as tmp:
        (tmp / "depth").mkdir()
        (tmp / "rgb").mkdir()
        poses, stamps, intr, has_rgb, clipped, no_rgb = [], [], None, None, 0, None
        for f in frames:
            if intr is None:
                intr = f.intrinsics.validate(f"{source} (camera of frame {f.name})", InputError)
            if f.depth.shape != (intr.height, intr.width):
                raise InputError(
                    f"{f.name}: frame {f.index} is {f.depth.shape[1]}x{f.depth.shape[0]}, "
                    f"earlier frames were {intr.width}x{intr.height} (mixed image sizes)"
                )
            if stamps and f.timestamp <= stamps[-1]:
                how = "repeats" if f.timestamp == stamps[-1] else "is before"
                raise InputError(
                    f"{f.name}: frame {f.index} timestamp {f.timestamp:.6f} s {how} the previous frame's {stamps[-1]:.6f} s"
                )
            depth = f.depth
            too_far = depth > max_depth
            if too_far.any():
                clipped += int(too_far.sum())
                depth = np.where(too_far, 0, depth)
            if not (depth > 0).any():
                drops.drop("no valid depth")
                continue
            if pose_problem(f.pose):  # NaN, a zero quaternion's matrix, a non-rigid matrix
                drops.drop("invalid pose")
                continue
            k = len(poses)
            _store_frame(tmp, k, depth, f.rgb, depth_scale, color_format)
            if f.rgb is None and no_rgb is None:
                no_rgb = f.name  # the first frame without colour: the dataset has none (its manifest says which)
            has_rgb = f.rgb is not None if has_rgb is None else has_rgb and f.rgb is not None
            poses.append(f.pose)
            stamps.append(f.timestamp)
            if on_frame:
                on_frame(k)
        if not poses:
            raise InputError(f"{source}: no frame with valid depth (dropped: {dict(drops.dropped)})")
        np.save(tmp / "poses.npy", np.asarray(poses, dtype=np.float64))
        np.save(tmp / "timestamps.npy", np.asarray(stamps, dtype=np.float64))
        manifest = _manifest(source, source_format, stamps, intr, depth_scale, color_format if has_rgb else None, drops, clipped)
        if extra:
            manifest.update(extra)
        if no_rgb is not None and any((tmp / "rgb").iterdir()):  # some frames had colour: say where it ended
            manifest["color_missing_at"] = no_rgb
            for p in (tmp / "rgb").iterdir():
                p.unlink()
        atomic_write_json(tmp / MANIFEST, manifest)
    return manifest


def _store_frame(root: Path, k: int, depth: np.ndarray, rgb: np.ndarray | None, depth_scale: float, color_format: str) -> None:
    from rnbf_cli.readers.images import encode_image

    (root / "depth" / f"{k:06d}.png").write_bytes(encode_image(".png", np.round(depth * depth_scale).astype(np.uint16)))
    if rgb is not None:
        bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
        params = [cv2.IMWRITE_JPEG_QUALITY, 95] if color_format == "jpg" else []
        (root / "rgb" / f"{k:06d}.{color_format}").write_bytes(encode_image(f".{color_format}", bgr, params))


def _manifest(
    source,
    source_format: str,
    stamps: list[float],
    intr: Intrinsics,
    depth_scale: float,
    color_format: str | None,
    drops: DropLog,
    clipped: int,
) -> dict:
    return {
        "format": "rnbf-dataset",
        "format_version": FORMAT_VERSION,
        "created_by": f"rnbf {__version__}",
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "source": str(source),
        "source_format": source_format,
        "units": "metres",
        "pose_convention": "camera-to-world, optical frame (x right, y down, z forward)",
        "frame_count": len(stamps),
        "duration_s": float(stamps[-1] - stamps[0]),
        "intrinsics": intr.to_dict(),
        "depth_scale": float(depth_scale),
        "color": f"rgb/%06d.{color_format}" if color_format else None,
        "depth": "depth/%06d.png",
        "dropped": dict(drops.dropped),
        "invalid_depth_pixels": drops.invalid_depth_pixels,
        "out_of_range_depth_pixels": clipped,
    }


def _check_manifest(m, mpath: Path) -> tuple[Intrinsics, float]:
    """The manifest's camera and depth scale, or an InputError naming what is wrong with it."""
    if not isinstance(m, dict) or m.get("format") != "rnbf-dataset":
        raise InputError(f"{mpath}: not an rnbf dataset manifest")
    version = m.get("format_version")
    if not isinstance(version, int) or isinstance(version, bool):
        raise InputError(f"{mpath}: format_version {version!r} is not a whole number")
    if version > FORMAT_VERSION:
        raise InputError(f"{mpath}: dataset format {version} is newer than this rnbf understands ({FORMAT_VERSION})")
    try:
        intr = Intrinsics.from_dict(m["intrinsics"]).validate(str(mpath), InputError)
        scale = float(m["depth_scale"])
        n = m["frame_count"]
        for key in ("depth",) + (("color",) if m.get("color") else ()):
            m[key] % 0  # a %-pattern naming frame files
    except (KeyError, TypeError, ValueError) as err:
        raise InputError(f"{mpath}: manifest field missing or malformed ({type(err).__name__}: {err})") from None
    if not (np.isfinite(scale) and scale > 0) or not isinstance(n, int) or n < 1:
        raise InputError(f"{mpath}: depth_scale must be > 0 and frame_count >= 1 (got {scale}, {n!r})")
    return intr, scale


def _load_array(path: Path, shape: tuple[int, ...]) -> np.ndarray:
    """A float64 array of `shape` from a .npy file; a damaged one is one InputError naming it.
    numpy parses the header with Python's tokenizer, so a flipped header byte can also raise
    SyntaxError or tokenize.TokenError (found by tests/test_fuzz.py)."""
    try:
        a = np.load(path, allow_pickle=False)
        return np.asarray(a, dtype=np.float64).reshape(shape)
    except (OSError, ValueError, TypeError, EOFError, SyntaxError, tokenize.TokenError) as err:
        raise InputError(f"{path}: unreadable or malformed array ({type(err).__name__})") from None


def _check_poses(poses: np.ndarray, where: Path) -> None:
    for i, T in enumerate(poses):
        problem = pose_problem(T)
        if problem:
            raise InputError(f"{where}: pose of frame {i} is not a rigid transform ({problem})")


class Dataset(Reader):
    """A normalized dataset; also a Reader, so it can be re-ingested or inspected."""

    format_name = "rnbf"

    def __init__(self, root: Path):
        self.root = Path(root)
        mpath = self.root / MANIFEST
        if not mpath.exists():
            raise InputError(f"{self.root}: not an rnbf dataset (no {MANIFEST}); run 'rnbf ingest' first")
        try:
            self.manifest = json.loads(mpath.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            raise InputError(f"{mpath}: corrupt manifest ({err})") from None
        self.intrinsics, self.depth_scale = _check_manifest(self.manifest, mpath)
        self.lossless_depth_scale = self.depth_scale
        self.poses = _load_array(self.root / "poses.npy", (-1, 4, 4))
        self.timestamps = _load_array(self.root / "timestamps.npy", (-1,))
        self.drops = DropLog()
        if not len(self.poses) == len(self.timestamps) == self.manifest["frame_count"]:
            raise InputError(
                f"{self.root}: poses.npy has {len(self.poses)} poses and timestamps.npy "
                f"{len(self.timestamps)} stamps, manifest says {self.manifest['frame_count']} frames"
            )
        _check_poses(self.poses, self.root / "poses.npy")
        if not np.all(np.isfinite(self.timestamps)) or np.any(np.diff(self.timestamps) <= 0):
            raise InputError(f"{self.root / 'timestamps.npy'}: timestamps are not finite and strictly increasing")

    def __len__(self) -> int:
        return len(self.poses)

    @property
    def gt_mesh(self) -> Path | None:
        """The manifest's ground-truth mesh, if it names one; a relative one lies beside the
        dataset folder (io.resolve_beside)."""
        gt = self.manifest.get("gt_mesh")
        return resolve_beside(self.root, gt) if gt else None

    def depth(self, i: int) -> np.ndarray:
        """Depth frame i in metres; checked against the manifest: 16-bit, one channel, its size."""
        path = self.root / (self.manifest["depth"] % i)
        d = read_image(path, cv2.IMREAD_UNCHANGED)
        if d is None:
            raise InputError(f"{path}: missing or unreadable depth frame {i}")
        if d.dtype != np.uint16 or d.ndim != 2:
            raise InputError(
                f"{path}: depth frame {i} is {d.dtype} with {1 if d.ndim == 2 else d.shape[2]} "
                f"channel(s); an rnbf dataset stores 16-bit single-channel depth"
            )
        self._check_size(path, d, i)
        return d.astype(np.float32) / np.float32(self.depth_scale)

    def _check_size(self, path: Path, img: np.ndarray, i: int) -> None:
        w, h = self.intrinsics.width, self.intrinsics.height
        if img.shape[:2] != (h, w):
            raise InputError(f"{path}: frame {i} is {img.shape[1]}x{img.shape[0]}; the manifest's camera is {w}x{h}")

    def rgb(self, i: int) -> np.ndarray | None:
        if not self.manifest.get("color"):
            return None
        path = self.root / (self.manifest["color"] % i)
        img = read_image(path, cv2.IMREAD_COLOR)
        if img is None:
            raise InputError(f"{path}: missing or unreadable colour frame {i}")
        self._check_size(path, img, i)
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)

    def __getitem__(self, i: int) -> Frame:
        return self.frame(i)

    def frame(self, i: int, color: bool = True) -> Frame:
        """Frame i; with `color=False` its colour image is not decoded (rgb None): training
        without a colour floor or a recording has no use for it, and it costs as much as depth."""
        if not 0 <= i < len(self):
            raise IndexError(i)
        return Frame(
            i,
            float(self.timestamps[i]),
            self.depth(i),
            self.poses[i].copy(),
            self.intrinsics,
            self.rgb(i) if color else None,
            name=f"{self.root.name}/{i:06d}",
        )

    def describe(self) -> dict:
        m = self.manifest
        return {
            "format": "rnbf",
            "path": str(self.root),
            "frames": len(self),
            "duration_s": m.get("duration_s"),
            "intrinsics": m["intrinsics"],
            "depth_scale": self.depth_scale,
            "has_color": bool(m.get("color")),
            "source": m.get("source"),
            "dropped": m.get("dropped", {}),
        }
