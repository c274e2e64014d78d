"""The TF tree of a recording: static and time-varying edges parent -> child, and the chain
from a world frame down to the camera, composed into a pose at any time; and a bag's summary
for `rnbf info`, which shows its tree."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rnbf_cli.errors import InputError
from rnbf_cli.geometry.poses import PoseMiss, PoseTrack, pose_from_tq
from rnbf_cli.readers.bag_io import TF, is_ros1, reading, stamp_of


def frame_id(name: str) -> str:
    return name.lstrip("/")


def tf_matrix(tr) -> np.ndarray:
    t, q = tr.translation, tr.rotation
    return pose_from_tq([t.x, t.y, t.z], [q.x, q.y, q.z, q.w])


@dataclass
class TfTree:
    """Static and time-varying edges parent -> child, from /tf and /tf_static."""

    static: dict = field(default_factory=dict)  # (parent, child) -> 4x4
    dynamic: dict = field(default_factory=dict)  # (parent, child) -> list[(t, 4x4)]

    def add(self, msg, is_static: bool) -> None:
        for ts in msg.transforms:
            key = (frame_id(ts.header.frame_id), frame_id(ts.child_frame_id))
            if is_static:
                self.static[key] = tf_matrix(ts.transform)
            else:
                self.dynamic.setdefault(key, []).append((stamp_of(ts), tf_matrix(ts.transform)))

    @property
    def parent_of(self) -> dict:
        return {c: p for (p, c) in list(self.static) + list(self.dynamic)}

    def frames(self) -> set[str]:
        return {f for edge in list(self.static) + list(self.dynamic) for f in edge}

    def describe(self) -> list[str]:
        lines = [f"{p} -> {c} (static)" for (p, c) in sorted(self.static)]
        lines += [f"{p} -> {c} ({len(v)} stamps)" for (p, c), v in sorted(self.dynamic.items())]
        return lines

    def chain(self, world: str | None, camera: str, where: str) -> list[tuple[str, str]]:
        """Edges from `world` down to `camera`; `world` defaults to the root above `camera`."""
        parents = self.parent_of
        tree = "; ".join(self.describe()) or "empty"
        if camera not in self.frames():
            raise InputError(f"{where}: unknown TF frame '{camera}' (camera); TF tree: {tree}")
        if world is not None and world not in self.frames():
            raise InputError(f"{where}: unknown TF frame '{world}' (world); TF tree: {tree}")
        edges, node = [], camera
        while node in parents and node != world:
            edges.append((parents[node], node))
            node = parents[node]
            if len(edges) > 64:
                raise InputError(f"{where}: TF tree has a cycle at '{node}'")
        if world is not None and node != world:
            raise InputError(f"{where}: TF frame '{world}' is not above '{camera}'; TF tree: {tree}")
        return edges[::-1]

    def compose(self, edges, max_dt: float, max_span: float = np.inf):
        """A function t -> world-to-camera 4x4 (or a PoseMiss when a dynamic edge has no pose near
        t, or only across a gap longer than `max_span`), and whether any edge is time-varying."""
        parts = []
        for e in edges:
            if e in self.dynamic:
                ts = self.dynamic[e]
                parts.append(PoseTrack(np.array([t for t, _ in ts]), np.array([m for _, m in ts]), f"/tf {e[0]} -> {e[1]}"))
            else:
                parts.append(self.static[e])

        def at(t: float):
            T = np.eye(4)
            for p in parts:
                m = p.at(t, max_dt, max_span) if isinstance(p, PoseTrack) else p
                if isinstance(m, PoseMiss):
                    return m
                T = T @ m
            return T

        return at, any(isinstance(p, PoseTrack) for p in parts)

    def static_link(self, child: str, camera: str) -> np.ndarray | None:
        """child -> camera through static edges only (camera below child), or None."""
        parents = self.parent_of
        T, node = np.eye(4), camera
        while node in parents and node != child:
            p = parents[node]
            if (p, node) not in self.static:
                break
            T = self.static[(p, node)] @ T
            node = p
        return T if node == child else None


def read_tf_tree(reader):
    """The TF tree of an opened bag, from every /tf and /tf_static message."""
    tree = TfTree()
    tf_conns = [c for c in reader.connections if c.msgtype == TF]
    if not tf_conns:  # (an empty list would make rosbags yield every message)
        return tree
    for conn, _, raw in reader.messages(connections=tf_conns):
        tree.add(reader.deserialize(raw, conn.msgtype), conn.topic.endswith("tf_static"))
    return tree


def inspect_bag(path: Path) -> dict:
    """What `rnbf info` shows for a bag: topics, types, counts, duration and the TF tree."""
    with reading(path) as reader:
        return {
            "format": "ros1" if is_ros1(path) else "ros2",
            "path": str(path),
            "duration_s": round((reader.end_time - reader.start_time) * 1e-9, 6),
            "topics": [
                {"topic": c.topic, "type": c.msgtype, "count": c.msgcount}
                for c in sorted(reader.connections, key=lambda c: c.topic)
            ],
            "tf_tree": read_tf_tree(reader).describe(),
        }
