"""Pose conversions and interpolation (lerp for translation, slerp for rotation)."""

from __future__ import annotations

from enum import Enum

import numpy as np
from scipy.spatial.transform import Rotation, Slerp


def pose_from_tq(t, q_xyzw) -> np.ndarray:
    """4x4 rigid transform from a translation and an (x, y, z, w) quaternion.
    Raises ValueError for a zero or non-finite quaternion (callers name the source)."""
    q = np.asarray(q_xyzw, dtype=np.float64)
    if q.shape != (4,) or not np.all(np.isfinite(q)) or np.linalg.norm(q) < 1e-9:
        raise ValueError(f"not a rotation quaternion (x y z w): {q.tolist()}")
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(q).as_matrix()
    T[:3, 3] = np.asarray(t, dtype=np.float64)
    return T


def pose_problem(T: np.ndarray, tol: float = 1e-3) -> str | None:
    """Why T is not a rigid camera-to-world transform (None when it is)."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        return f"shape {T.shape}, not 4x4"
    if not np.all(np.isfinite(T)):
        return "non-finite values"
    if not np.allclose(T[3], [0, 0, 0, 1], atol=tol):
        return f"bottom row {T[3].round(4).tolist()}, not 0 0 0 1"
    R = T[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=tol) or np.linalg.det(R) < 0:
        return "rotation part is not orthonormal with determinant +1"
    return None


def checked_pose(T: np.ndarray, where: str) -> np.ndarray:
    """T when it is a rigid transform; else a ConfigError naming `where` (a flag's value)."""
    from rnbf_cli.errors import ConfigError

    problem = pose_problem(T)
    if problem:
        raise ConfigError(f"{where}: not a rigid transform ({problem})")
    return np.asarray(T, dtype=np.float64)


def tq_from_pose(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of `pose_from_tq`: (translation, quaternion x y z w)."""
    return T[:3, 3].copy(), Rotation.from_matrix(T[:3, :3]).as_quat()


def invert(T: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


class PoseMiss(str, Enum):
    """Why a track has no pose at a time; the value is the drop reason readers count."""

    OUT_OF_RANGE = "no pose within max-dt"
    GAP = "pose gap over max-pose-gap"


class PoseTrack:
    """A time series of poses, interpolated at arbitrary stamps.

    `at(t)` returns a PoseMiss instead of a pose outside the covered span by more than `max_gap`
    seconds, or between two samples more than `max_span` apart (a gap in the recording: a lerp
    across it would invent the motion), so a reader can drop and count such frames.
    """

    def __init__(self, stamps: np.ndarray, poses: np.ndarray, where: str = "pose track"):
        order = np.argsort(stamps, kind="stable")
        self.stamps = np.asarray(stamps, dtype=np.float64)[order]
        self.poses = np.asarray(poses, dtype=np.float64)[order]
        keep = np.concatenate([[True], np.diff(self.stamps) > 0])
        for i in np.nonzero(~keep)[0]:  # a pose republished at its stamp is dropped; two different ones are an error
            moved = float(np.abs(self.poses[i] - self.poses[i - 1]).max())
            if moved > 1e-6:
                from rnbf_cli.errors import InputError

                raise InputError(
                    f"{where}: two different poses at stamp {self.stamps[i]:.6f} s "
                    f"(they differ by up to {moved:.3g}); which one holds is unknown"
                )
        self.stamps, self.poses = self.stamps[keep], self.poses[keep]
        self._slerp = Slerp(self.stamps, Rotation.from_matrix(self.poses[:, :3, :3])) if len(self.stamps) > 1 else None

    def __len__(self) -> int:
        return len(self.stamps)

    def at(self, t: float, max_gap: float, max_span: float = np.inf) -> np.ndarray | PoseMiss:
        s = self.stamps
        if len(s) == 0 or t < s[0] - max_gap or t > s[-1] + max_gap:
            return PoseMiss.OUT_OF_RANGE
        if len(s) == 1 or t <= s[0]:
            return self.poses[0].copy()
        if t >= s[-1]:
            return self.poses[-1].copy()
        i = int(np.searchsorted(s, t))
        if s[i] - s[i - 1] > max_span and min(t - s[i - 1], s[i] - t) > max_gap:
            return PoseMiss.GAP
        w = (t - s[i - 1]) / (s[i] - s[i - 1])
        T = np.eye(4)
        T[:3, 3] = (1 - w) * self.poses[i - 1, :3, 3] + w * self.poses[i, :3, 3]
        T[:3, :3] = self._slerp([t]).as_matrix()[0]
        return T
