"""The world's up axis: parsed from config, or guessed from camera poses, in one place.

A run resolves it once (`resolve_up`) and stores it in its folder; the floor segmenter, the
slices and the controller read that stored value instead of guessing again.
"""

from __future__ import annotations

import numpy as np

from rnbf_cli.errors import ConfigError

_AXES = {"x": (1, 0, 0), "y": (0, 1, 0), "z": (0, 0, 1)}


def parse_up(text: str) -> np.ndarray | None:
    """'z', '-y', 'a b c' -> unit vector; 'auto' -> None (guess from poses)."""
    text = str(text).strip()
    if text == "auto":
        return None
    sign = -1.0 if text.startswith("-") else 1.0
    if text.lstrip("+-") in _AXES:
        return sign * np.array(_AXES[text.lstrip("+-")], float)
    try:
        v = np.array([float(x) for x in text.replace(",", " ").split()], float)
    except ValueError:
        v = np.zeros(0)
    if v.shape != (3,) or not np.all(np.isfinite(v)) or np.linalg.norm(v) == 0:
        raise ConfigError(f"floor.up '{text}': expected auto, an axis (x, -z, ...) or three numbers")
    return v / np.linalg.norm(v)


def plane_axes(up) -> tuple[np.ndarray, np.ndarray]:
    """The two in-plane axes of every top-down view (slices above the floor, cbf-check's paths,
    eval's error map), so their figures share one frame: e1 is the world axis least aligned with
    `up`, projected into the plane (x for a z-up world), e2 = up x e1 (then y)."""
    up = np.asarray(up, float) / np.linalg.norm(up)
    seed = np.eye(3)[int(np.argmin(np.abs(up)))]
    e1 = seed - (seed @ up) * up
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(up, e1)


def guess_up(poses: np.ndarray, snap_deg: float = 35.0) -> np.ndarray:
    """World up from camera poses: cameras are held roughly level, so up is about -y_camera.

    Snapped to the nearest world axis when within `snap_deg`: most recordings' worlds are
    gravity-aligned, and a pitched camera would otherwise tilt the guess.
    """
    up = -np.asarray(poses)[:, :3, 1].mean(0)
    up /= np.linalg.norm(up)
    k = int(np.argmax(np.abs(up)))
    axis = np.zeros(3)
    axis[k] = np.sign(up[k])
    if np.degrees(np.arccos(np.clip(abs(up[k]), -1, 1))) <= snap_deg:
        return axis
    return up


def resolve_up(text: str, poses: np.ndarray) -> np.ndarray:
    """The configured up axis, or (for 'auto') the one the camera poses suggest."""
    up = parse_up(text)
    return guess_up(poses) if up is None else up
