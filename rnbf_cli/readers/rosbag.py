"""ROS1 .bag, ROS2 sqlite3 and ROS2 mcap recordings, all through rosbags' AnyReader.

One pass reads headers, camera info and poses (small); frames are decoded on demand by seeking
to their log time, so `reader[i]` honours its index without holding a bag's images in memory.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rnbf_cli.errors import InputError
from rnbf_cli.geometry.camera import Intrinsics
from rnbf_cli.geometry.poses import PoseTrack, pose_from_tq
from rnbf_cli.readers.base import DropLog, Frame, ReadOptions, Reader, check_monotonic, clean_depth, select_indices
from rnbf_cli.readers.images import DEPTH_ENCODINGS, ros_color, ros_depth

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
TF = "tf2_msgs/msg/TFMessage"
POSE_TYPES = ("nav_msgs/msg/Odometry", "geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/TransformStamped")

TF_MESSAGE_MSG = "geometry_msgs/TransformStamped[] transforms\n"


def ros1_typestore():
    """The ROS1 Noetic store plus tf2_msgs/TFMessage, which rosbags' ROS1 store lacks."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    store = get_typestore(Stores.ROS1_NOETIC)
    store.register(get_types_from_msg(TF_MESSAGE_MSG, TF))
    return store


def ros2_typestore():
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_HUMBLE)


def stamp_of(msg) -> float:
    st = msg.header.stamp
    return float(st.sec) + 1e-9 * float(st.nanosec)


def _frame_id(name: str) -> str:
    return name.lstrip("/")


def _tf_matrix(tr) -> np.ndarray:
    t, q = tr.translation, tr.rotation
    return pose_from_tq([t.x, t.y, t.z], [q.x, q.y, q.z, q.w])


def _pose_matrix(p) -> np.ndarray:
    return pose_from_tq([p.position.x, p.position.y, p.position.z],
                        [p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w])


def open_bag(path: Path):
    """An opened AnyReader, or an InputError naming the bag."""
    from rosbags.highlevel import AnyReader
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file or directory")
    is_ros1 = path.suffix == ".bag"
    try:
        reader = AnyReader([path], default_typestore=None if is_ros1 else ros2_typestore())
        reader.open()
    except Exception as err:  # rosbags raises several types for truncated or corrupt files
        msg = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise InputError(f"{path}: cannot read bag ({msg})") from None
    if not reader.connections or sum(c.msgcount for c in reader.connections) == 0:
        reader.close()
        raise InputError(f"{path}: bag is empty (no messages)")
    return reader


def _options_hint(flag: str, topics) -> str:
    return " ".join(f"{flag} {t}" for t in topics)


@dataclass
class TfTree:
    """Static and time-varying edges parent -> child, from /tf and /tf_static."""

    static: dict = field(default_factory=dict)  # (parent, child) -> 4x4
    dynamic: dict = field(default_factory=dict)  # (parent, child) -> list[(t, 4x4)]

    def add(self, msg, is_static: bool) -> None:
        for ts in msg.transforms:
            key = (_frame_id(ts.header.frame_id), _frame_id(ts.child_frame_id))
            if is_static:
                self.static[key] = _tf_matrix(ts.transform)
            else:
                self.dynamic.setdefault(key, []).append((stamp_of(ts), _tf_matrix(ts.transform)))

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

    def compose(self, edges, max_dt: float):
        """A function t -> world-to-camera 4x4 (or None when a dynamic edge has no pose near t)."""
        parts = []
        for e in edges:
            if e in self.dynamic:
                ts = self.dynamic[e]
                parts.append(PoseTrack(np.array([t for t, _ in ts]), np.array([m for _, m in ts])))
            else:
                parts.append(self.static[e])

        def at(t: float):
            T = np.eye(4)
            for p in parts:
                m = p.at(t, max_dt) if isinstance(p, PoseTrack) else p
                if m is None:
                    return None
                T = T @ m
            return T

        return at, any(isinstance(p, PoseTrack) for p in parts)


def inspect_bag(path: Path) -> dict:
    """What `rnbf info` shows for a bag: topics, types, counts, duration and the TF tree."""
    reader = open_bag(path)
    try:
        tree = TfTree()
        tf_conns = [c for c in reader.connections if c.msgtype == TF]
        for conn, _, raw in reader.messages(connections=tf_conns):
            tree.add(reader.deserialize(raw, conn.msgtype), conn.topic.endswith("tf_static"))
        return {"format": "ros1" if Path(path).suffix == ".bag" else "ros2", "path": str(path),
                "duration_s": round((reader.end_time - reader.start_time) * 1e-9, 6),
                "topics": [{"topic": c.topic, "type": c.msgtype, "count": c.msgcount}
                           for c in sorted(reader.connections, key=lambda c: c.topic)],
                "tf_tree": tree.describe()}
    finally:
        reader.close()


class BagReader(Reader):
    format_name = "rosbag"

    def __init__(self, path: Path, opts: ReadOptions):
        self.path = Path(path)
        self.opts = opts
        self.drops = DropLog()
        self.format_name = "ros1" if self.path.suffix == ".bag" else "ros2"
        self.lossless_depth_scale: float | None = None  # mm sources are stored at 1000/m, losslessly
        reader = open_bag(self.path)
        try:
            self._scan(reader)
        finally:
            reader.close()

    # -- topic choice ------------------------------------------------------------------------
    def _pick(self, kind: str, flag: str, wanted: str | None, candidates: list[str], required: bool):
        if wanted is not None:
            if wanted not in candidates:
                raise InputError(f"{self.path}: {kind} topic '{wanted}' not found; candidates: "
                                 + (_options_hint(flag, candidates) or "none"))
            return wanted
        if len(candidates) == 1:
            return candidates[0]
        if not candidates and not required:
            return None
        if not candidates:
            raise InputError(f"{self.path}: no {kind} topic in the bag")
        raise InputError(f"{self.path}: several {kind} topics; pick one: {_options_hint(flag, candidates)}")

    def _scan(self, reader) -> None:
        conns = {c.topic: c for c in reader.connections}
        images = [t for t, c in conns.items() if c.msgtype in (IMAGE, COMPRESSED)]
        depth_like, color_like = [], []
        for t in images:  # a topic's first message says whether it carries depth
            msg = next((reader.deserialize(raw, c.msgtype)
                        for c, _, raw in reader.messages(connections=[conns[t]])), None)
            if msg is None:
                continue
            is_depth = ("compresseddepth" in msg.format.lower()) if hasattr(msg, "format") \
                else msg.encoding in DEPTH_ENCODINGS
            (depth_like if is_depth else color_like).append(t)
            if is_depth and (self.opts.depth_topic in (None, t)):
                fmt = msg.format.lower() if hasattr(msg, "format") else msg.encoding.lower()
                self.lossless_depth_scale = 1000.0 if fmt.startswith(("16uc1", "mono16")) else None
        self.depth_topic = self._pick("depth", "--depth-topic", self.opts.depth_topic, depth_like, True)
        self.color_topic = self._pick("colour", "--color-topic", self.opts.color_topic, color_like, False)
        infos = [t for t, c in conns.items() if c.msgtype == CAMERA_INFO]
        info_topic = self._pick("camera info", "--info-topic", self.opts.info_topic, infos, False) \
            if self.opts.intrinsics is None else None
        if self.opts.intrinsics is None and info_topic is None:
            raise InputError(f"{self.path}: no CameraInfo topic and no --intrinsics given")
        pose_topics = [t for t, c in conns.items() if c.msgtype in POSE_TYPES]
        tf_conns = [c for c in conns.values() if c.msgtype == TF]

        # One pass over the small messages and the depth/colour headers.
        tree = TfTree()
        pose_samples: list[tuple[float, np.ndarray, str, str]] = []  # stamp, pose, topic, child
        depth_hdr, color_hdr, self.info = [], [], None
        wanted = [conns[self.depth_topic]] + tf_conns + [conns[t] for t in pose_topics]
        if self.color_topic:
            wanted.append(conns[self.color_topic])
        if info_topic:
            wanted.append(conns[info_topic])
        self.pose_topic = self.opts.pose_topic
        if self.pose_topic is not None and self.pose_topic not in pose_topics:
            raise InputError(f"{self.path}: pose topic '{self.pose_topic}' not found; candidates: "
                             + (_options_hint("--pose-topic", pose_topics) or "none"))
        for conn, logtime, raw in reader.messages(connections=wanted):
            topic = conn.topic
            if conn.msgtype == TF:
                tree.add(reader.deserialize(raw, conn.msgtype), topic.endswith("tf_static"))
                continue
            msg = reader.deserialize(raw, conn.msgtype)
            if topic == self.depth_topic:
                depth_hdr.append((stamp_of(msg), logtime, _frame_id(msg.header.frame_id)))
            elif topic == self.color_topic:
                color_hdr.append((stamp_of(msg), logtime))
            elif topic == info_topic:
                if self.info is None:
                    self.info = msg
            elif topic in pose_topics:
                if conn.msgtype.endswith("Odometry"):
                    pose_samples.append((stamp_of(msg), _pose_matrix(msg.pose.pose), topic, msg.child_frame_id))
                elif conn.msgtype.endswith("PoseStamped"):
                    pose_samples.append((stamp_of(msg), _pose_matrix(msg.pose), topic, ""))
                else:
                    pose_samples.append((stamp_of(msg), _tf_matrix(msg.transform), topic, msg.child_frame_id))
        if not depth_hdr:
            raise InputError(f"{self.path}: depth topic '{self.depth_topic}' has no messages")
        check_monotonic([h[0] for h in depth_hdr], f"{self.path} topic {self.depth_topic}")
        if color_hdr:
            check_monotonic([h[0] for h in color_hdr], f"{self.path} topic {self.color_topic}")
        self.intrinsics = self._intrinsics(info_topic)
        self.tf = tree
        pose_at = self._pose_source(tree, pose_topics, pose_samples, depth_hdr[0][2])

        c_t = np.array([h[0] for h in color_hdr])
        items = []
        for stamp, logtime, _ in depth_hdr:
            color_lt = None
            if self.color_topic:
                j = int(np.argmin(np.abs(c_t - stamp)))
                if abs(c_t[j] - stamp) > self.opts.max_dt:
                    self.drops.drop("no colour within max-dt")
                    continue
                color_lt = color_hdr[j][1]
            pose = pose_at(stamp)
            if pose is None:
                self.drops.drop("no pose within max-dt")
                continue
            items.append((stamp, logtime, color_lt, pose))
        stamps = np.array([it[0] for it in items])
        self.items = [items[i] for i in select_indices(stamps, self.opts)]
        if not self.items:
            raise InputError(f"{self.path}: no depth frame on '{self.depth_topic}' could be matched "
                             f"with colour and pose within --max-dt {self.opts.max_dt} s "
                             f"(dropped: {dict(self.drops.dropped)})")

    def _intrinsics(self, info_topic: str | None) -> Intrinsics:
        if self.opts.intrinsics is not None:
            return self.opts.intrinsics
        if self.info is None:
            raise InputError(f"{self.path}: camera info topic '{info_topic}' has no messages")
        # ROS2 names the fields k, d; rosbags' ROS1 types keep K, D
        K = np.asarray(self.info.k if hasattr(self.info, "k") else self.info.K, float)
        D = np.asarray(self.info.d if hasattr(self.info, "d") else self.info.D, float)
        self.distortion = D.tolist()
        return Intrinsics(int(self.info.width), int(self.info.height), K[0], K[4], K[2], K[5])

    def _pose_source(self, tree: TfTree, pose_topics, samples, camera_default: str):
        camera = self.opts.camera_frame or camera_default
        where = str(self.path)
        use_topic = self.pose_topic
        if use_topic is None:
            if tree.dynamic and camera in tree.frames():
                edges = tree.chain(self.opts.world_frame, camera, where)
                at, dynamic = tree.compose(edges, self.opts.max_dt)
                if dynamic:
                    self.pose_source = f"tf:{edges[0][0]}->{camera}"
                    return at
            if len(pose_topics) == 1:
                use_topic = pose_topics[0]
            elif len(pose_topics) > 1:
                raise InputError(f"{where}: several pose topics; pick one: "
                                 + _options_hint("--pose-topic", pose_topics))
            elif self.opts.camera_frame or self.opts.world_frame:
                tree.chain(self.opts.world_frame, camera, where)  # raises with the tree listed
                raise InputError(f"{where}: TF chain to '{camera}' has no time-varying transform")
            else:
                tree_txt = "; ".join(tree.describe()) or "empty"
                raise InputError(f"{where}: depth topic '{self.depth_topic}' has no pose source: no /tf chain "
                                 f"to its frame '{camera}' and no Odometry/PoseStamped/TransformStamped "
                                 f"topic (TF tree: {tree_txt})")
        mine = [(t, m, child) for (t, m, topic, child) in samples if topic == use_topic]
        if not mine:
            raise InputError(f"{where}: pose topic '{use_topic}' has no messages")
        check_monotonic([s[0] for s in mine], f"{where} topic {use_topic}")
        extr = self._extrinsic(tree, mine[0][2], camera)
        track = PoseTrack(np.array([s[0] for s in mine]), np.array([s[1] for s in mine]))
        self.pose_source = f"topic:{use_topic}"
        return lambda t: None if (p := track.at(t, self.opts.max_dt)) is None else p @ extr

    def _extrinsic(self, tree: TfTree, child: str, camera: str) -> np.ndarray:
        """Pose-source child frame -> camera optical frame: --extrinsic, else /tf_static, else identity."""
        if self.opts.extrinsic is not None:
            return self.opts.extrinsic
        child = _frame_id(child)
        if not child or child == camera:
            return np.eye(4)
        parents = tree.parent_of
        T, node = np.eye(4), camera
        while node in parents and node != child:  # walk camera -> ... -> child through static edges
            p = parents[node]
            if (p, node) not in tree.static:
                break
            T = tree.static[(p, node)] @ T
            node = p
        if node == child:
            return T
        raise InputError(f"{self.path}: poses are of frame '{child}' but depth is in '{camera}', and no "
                         f"static TF links them; pass --extrinsic 'x y z qx qy qz qw'")

    # -- frames ------------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, i: int) -> Frame:
        stamp, depth_lt, color_lt, pose = self.items[i]
        reader = open_bag(self.path)
        try:
            conns = [c for c in reader.connections if c.topic in (self.depth_topic, self.color_topic)]
            lts = [depth_lt] + ([color_lt] if color_lt is not None else [])
            depth = rgb = None
            for conn, lt, raw in reader.messages(connections=conns, start=min(lts), stop=max(lts) + 1):
                if conn.topic == self.depth_topic and lt == depth_lt and depth is None:
                    where = f"{self.path} topic {self.depth_topic} frame {i} (t={stamp:.6f})"
                    depth = ros_depth(reader.deserialize(raw, conn.msgtype), where)
                elif conn.topic == self.color_topic and lt == color_lt and rgb is None:
                    where = f"{self.path} topic {self.color_topic} frame {i} (t={stamp:.6f})"
                    rgb = ros_color(reader.deserialize(raw, conn.msgtype), where)
        finally:
            reader.close()
        return self._frame(i, stamp, depth, rgb, pose)

    def __iter__(self):
        """Stream all frames in one pass (what ingest uses)."""
        by_depth = {it[1]: k for k, it in enumerate(self.items)}
        by_color = {}
        for k, it in enumerate(self.items):
            if it[2] is not None:
                by_color.setdefault(it[2], []).append(k)
        pending: dict[int, dict] = {}
        reader = open_bag(self.path)
        try:
            conns = [c for c in reader.connections if c.topic in (self.depth_topic, self.color_topic)]
            nxt = 0
            for conn, lt, raw in reader.messages(connections=conns):
                if conn.topic == self.depth_topic and lt in by_depth:
                    k = by_depth[lt]
                    where = f"{self.path} topic {self.depth_topic} frame {k}"
                    pending.setdefault(k, {})["depth"] = ros_depth(reader.deserialize(raw, conn.msgtype), where)
                elif conn.topic == self.color_topic and lt in by_color:
                    msg = reader.deserialize(raw, conn.msgtype)
                    for k in by_color[lt]:
                        pending.setdefault(k, {})["rgb"] = ros_color(msg, f"{self.path} topic {self.color_topic} frame {k}")
                while nxt in pending and "depth" in pending[nxt] and \
                        ("rgb" in pending[nxt] or self.items[nxt][2] is None):
                    p = pending.pop(nxt)
                    it = self.items[nxt]
                    yield self._frame(nxt, it[0], p["depth"], p.get("rgb"), it[3])
                    nxt += 1
        finally:
            reader.close()

    def _frame(self, i, stamp, depth, rgb, pose) -> Frame:
        where = f"{self.path} topic {self.depth_topic} frame {i}"
        want = (self.intrinsics.height, self.intrinsics.width)
        if depth.shape != want:
            raise InputError(f"{where}: depth is {depth.shape[1]}x{depth.shape[0]} but camera info says "
                             f"{want[1]}x{want[0]} (mixed image sizes)")
        if rgb is not None and rgb.shape[:2] != want:
            raise InputError(f"{self.path} topic {self.color_topic} frame {i}: colour is "
                             f"{rgb.shape[1]}x{rgb.shape[0]} but depth is {want[1]}x{want[0]} (mixed image sizes)")
        depth = clean_depth(depth, self.drops)
        return Frame(i, stamp, depth, pose, self.intrinsics, rgb, name=f"{self.depth_topic}@{stamp:.6f}")

    def describe(self) -> dict:
        info = inspect_bag(self.path)
        info.update(frames=len(self), depth_topic=self.depth_topic, color_topic=self.color_topic,
                    pose_source=self.pose_source, intrinsics=self.intrinsics.to_dict())
        return info
