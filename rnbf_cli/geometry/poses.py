"""Pose conversions and interpolation (lerp for translation, slerp for rotation)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation, Slerp


def pose_from_tq(t, q_xyzw) -> np.ndarray:
    """4x4 rigid transform from a translation and an (x, y, z, w) quaternion."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(np.asarray(q_xyzw, dtype=np.float64)).as_matrix()
    T[:3, 3] = np.asarray(t, dtype=np.float64)
    return T


def tq_from_pose(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of `pose_from_tq`: (translation, quaternion x y z w)."""
    return T[:3, 3].copy(), Rotation.from_matrix(T[:3, :3]).as_quat()


def invert(T: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


class PoseTrack:
    """A time series of poses, interpolated at arbitrary stamps.

    `at(t)` returns None outside the covered span by more than `max_gap` seconds, so a reader can
    drop (and count) frames that have no pose instead of extrapolating.
    """

    def __init__(self, stamps: np.ndarray, poses: np.ndarray):
        order = np.argsort(stamps, kind="stable")
        self.stamps = np.asarray(stamps, dtype=np.float64)[order]
        self.poses = np.asarray(poses, dtype=np.float64)[order]
        keep = np.concatenate([[True], np.diff(self.stamps) > 0])
        self.stamps, self.poses = self.stamps[keep], self.poses[keep]
        self._slerp = (Slerp(self.stamps, Rotation.from_matrix(self.poses[:, :3, :3]))
                       if len(self.stamps) > 1 else None)

    def __len__(self) -> int:
        return len(self.stamps)

    def at(self, t: float, max_gap: float) -> np.ndarray | None:
        s = self.stamps
        if len(s) == 0 or t < s[0] - max_gap or t > s[-1] + max_gap:
            return None
        if len(s) == 1 or t <= s[0]:
            return self.poses[0].copy()
        if t >= s[-1]:
            return self.poses[-1].copy()
        # Inside the track poses are interpolated; max_gap bounds only extrapolation past its ends.
        i = int(np.searchsorted(s, t))
        w = (t - s[i - 1]) / (s[i] - s[i - 1])
        T = np.eye(4)
        T[:3, 3] = (1 - w) * self.poses[i - 1, :3, 3] + w * self.poses[i, :3, 3]
        T[:3, :3] = self._slerp([t]).as_matrix()[0]
        return T
