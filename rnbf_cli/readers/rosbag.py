"""ROS1 .bag, ROS2 sqlite3 and ROS2 mcap recordings as a Reader (bag_io.py opens them, tf_tree.py
holds their TF tree).

One pass reads headers, camera info and poses (small); frames are decoded on demand by seeking
to their log time, so `reader[i]` honours its index without holding a bag's images in memory.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np

from rnbf_cli.errors import ConfigError, InputError
from rnbf_cli.geometry.camera import Intrinsics
from rnbf_cli.geometry.poses import PoseMiss, PoseTrack, pose_from_tq
from rnbf_cli.readers.bag_io import (
    CAMERA_INFO,
    COMPRESSED,
    IMAGE,
    POSE_TYPES,
    TF,
    is_ros1,
    options_hint,
    reading,
    stamp_of,
)
from rnbf_cli.readers.base import (
    DropLog,
    Frame,
    Reader,
    ReadOptions,
    check_image_sizes,
    check_monotonic,
    clean_depth,
    select_indices,
)
from rnbf_cli.readers.images import DEPTH_ENCODINGS, ros_color, ros_depth
from rnbf_cli.readers.tf_tree import TfTree, frame_id, inspect_bag, tf_matrix


def _pose_matrix(p) -> np.ndarray:
    return pose_from_tq(
        [p.position.x, p.position.y, p.position.z], [p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w]
    )


@dataclass
class BagItem:
    """One depth frame of the bag, matched with its colour image and pose."""

    stamp: float  # the depth header's time
    depth_logtime: int  # where to seek for the depth message
    color_logtime: int | None  # ... and for the colour one (None: no colour topic)
    pose: np.ndarray  # camera-to-world


class Header(NamedTuple):
    """An image message's header, and where it lies in the bag."""

    stamp: float
    logtime: int
    frame_id: str = ""


@dataclass
class BagHeaders:
    """What one pass over the bag's small messages and image headers gathers."""

    tree: TfTree = field(default_factory=TfTree)
    depth: list[Header] = field(default_factory=list)
    color: list[Header] = field(default_factory=list)
    poses: list[tuple[float, np.ndarray, str, str]] = field(default_factory=list)  # stamp, pose, topic, child
    info: object | None = None  # the first CameraInfo


def pose_sample(conn, msg) -> tuple[float, np.ndarray, str, str]:
    """(stamp, pose, topic, child frame) of an Odometry, PoseStamped or TransformStamped message."""
    if conn.msgtype.endswith("Odometry"):
        return stamp_of(msg), _pose_matrix(msg.pose.pose), conn.topic, msg.child_frame_id
    if conn.msgtype.endswith("PoseStamped"):
        return stamp_of(msg), _pose_matrix(msg.pose), conn.topic, ""
    return stamp_of(msg), tf_matrix(msg.transform), conn.topic, msg.child_frame_id


def _shared_namespace(a: str, b: str) -> int:
    """How many leading namespace components two topics share (/cam1/color/image, /cam1/depth/image: 1)."""
    n = 0
    for x, y in zip(a.strip("/").split("/")[:-1], b.strip("/").split("/")[:-1]):
        if x != y:
            break
        n += 1
    return n


class BagReader(Reader):
    format_name = "rosbag"

    def __init__(self, path: Path, opts: ReadOptions):
        self.path = Path(path)
        self.opts = opts
        self.drops = DropLog()
        self.format_name = "ros1" if is_ros1(self.path) else "ros2"
        self.lossless_depth_scale = None  # mm sources are stored at 1000/m, losslessly
        with reading(self.path) as reader:
            self._choose_topics(reader)
            headers = self._read_headers(reader)
        self._match_frames(headers)

    # -- topic choice ------------------------------------------------------------------------
    def _pick(self, kind: str, flag: str, wanted: str | None, candidates: list[str], required: bool, near: str | None = None):
        """The topic given, the only candidate, or, beside a chosen depth topic (`near`), the one
        candidate of the same camera: the longest shared namespace (/cam1/color beside /cam1/depth)."""
        if wanted is not None:
            if wanted not in candidates:
                raise InputError(
                    f"{self.path}: {kind} topic '{wanted}' not found; candidates: " + (options_hint(flag, candidates) or "none")
                )
            return wanted
        if len(candidates) == 1:
            return candidates[0]
        if near is not None and len(candidates) > 1:
            shared = {t: _shared_namespace(t, near) for t in candidates}
            best = max(shared.values())
            if best > 0 and sum(v == best for v in shared.values()) == 1:
                return next(t for t, v in shared.items() if v == best)
        if not candidates and not required:
            return None
        if not candidates:
            raise InputError(f"{self.path}: no {kind} topic in the bag")
        raise InputError(f"{self.path}: several {kind} topics; pick one: {options_hint(flag, candidates)}")

    def _image_topics(self, reader, conns) -> tuple[list[str], list[str]]:
        """(depth topics, colour topics): a topic's first message says whether it carries depth."""
        depth_like, color_like = [], []
        for t in [t for t, c in conns.items() if c.msgtype in (IMAGE, COMPRESSED)]:
            msg = next((reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(connections=[conns[t]])), None)
            if msg is None:
                continue
            fmt = (msg.format if hasattr(msg, "format") else msg.encoding).lower()
            is_depth = "compresseddepth" in fmt if hasattr(msg, "format") else msg.encoding in DEPTH_ENCODINGS
            (depth_like if is_depth else color_like).append(t)
            self.encodings[t] = msg.format if hasattr(msg, "format") else msg.encoding
            if is_depth and (self.opts.depth_topic in (None, t)):
                self.lossless_depth_scale = 1000.0 if fmt.startswith(("16uc1", "mono16")) else None
        return depth_like, color_like

    def _choose_topics(self, reader) -> None:
        conns = {c.topic: c for c in reader.connections}
        self.encodings: dict[str, str] = {}
        depth_like, color_like = self._image_topics(reader, conns)
        if self.opts.depth_topic in color_like:
            raise InputError(
                f"{self.path}: topic '{self.opts.depth_topic}' has unsupported depth encoding "
                f"'{self.encodings[self.opts.depth_topic]}' (supported: {', '.join(DEPTH_ENCODINGS)}, "
                f"or compressedDepth)"
            )
        self.depth_topic = self._pick("depth", "--depth-topic", self.opts.depth_topic, depth_like, True)
        self.color_topic = self._pick("colour", "--color-topic", self.opts.color_topic, color_like, False, near=self.depth_topic)
        infos = [t for t, c in conns.items() if c.msgtype == CAMERA_INFO]
        self.info_topic = (
            self._pick("camera info", "--info-topic", self.opts.info_topic, infos, False, near=self.depth_topic)
            if self.opts.intrinsics is None
            else None
        )
        self.topics = {"depth": self.depth_topic, "color": self.color_topic, "camera_info": self.info_topic}
        if self.opts.intrinsics is None and self.info_topic is None:
            raise InputError(f"{self.path}: no CameraInfo topic and no --intrinsics given")
        self.pose_topics = [t for t, c in conns.items() if c.msgtype in POSE_TYPES]
        self.pose_topic = self.opts.pose_topic
        if self.pose_topic is not None and self.pose_topic not in self.pose_topics:
            raise InputError(
                f"{self.path}: pose topic '{self.pose_topic}' not found; candidates: "
                + (options_hint("--pose-topic", self.pose_topics) or "none")
            )

    def _read_headers(self, reader) -> BagHeaders:
        """One pass over /tf, the pose topics, camera info and the depth and colour headers."""
        conns = {c.topic: c for c in reader.connections}
        wanted = [conns[self.depth_topic]] + [c for c in conns.values() if c.msgtype == TF]
        wanted += [conns[t] for t in self.pose_topics + [self.color_topic, self.info_topic] if t]
        h = BagHeaders()
        for conn, logtime, raw in reader.messages(connections=wanted):
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.msgtype == TF:
                h.tree.add(msg, conn.topic.endswith("tf_static"))
            elif conn.topic == self.depth_topic:
                h.depth.append(Header(stamp_of(msg), logtime, frame_id(msg.header.frame_id)))
            elif conn.topic == self.color_topic:
                h.color.append(Header(stamp_of(msg), logtime))
            elif conn.topic == self.info_topic:
                if h.info is None:
                    h.info = msg
            elif conn.topic in self.pose_topics:
                h.poses.append(pose_sample(conn, msg))
        if not h.depth:
            raise InputError(f"{self.path}: depth topic '{self.depth_topic}' has no messages")
        check_monotonic([d.stamp for d in h.depth], f"{self.path} topic {self.depth_topic}")
        if h.color:
            check_monotonic([c.stamp for c in h.color], f"{self.path} topic {self.color_topic}")
        return h

    def _match_frames(self, h: BagHeaders) -> None:
        """Pair each depth frame with colour and a pose within --max-dt; count what is dropped."""
        self.info = h.info
        self.intrinsics = self._intrinsics()
        self.tf = h.tree
        pose_at = self._pose_source(h.tree, h.poses, h.depth[0].frame_id)
        c_t = np.array([c.stamp for c in h.color])
        items = []
        for stamp, logtime, _ in h.depth:  # each depth frame: its colour and pose, or a counted drop
            color_lt = None
            if self.color_topic:
                j = int(np.argmin(np.abs(c_t - stamp)))
                if abs(c_t[j] - stamp) > self.opts.max_dt:
                    self.drops.drop("no colour within max-dt")
                    continue
                color_lt = h.color[j].logtime
            pose = pose_at(stamp)
            if isinstance(pose, PoseMiss):
                self.drops.drop(pose.value)
                continue
            items.append(BagItem(stamp, logtime, color_lt, pose))
        self.items = [items[i] for i in select_indices(np.array([it.stamp for it in items]), self.opts)]
        if items and not self.items:
            raise InputError(
                f"{self.path}: no frame of '{self.depth_topic}' lies in the window "
                f"{self.opts.window_text()} ({len(items)} matched frames over "
                f"{items[-1].stamp - items[0].stamp:.2f} s)"
            )
        if not self.items:
            raise InputError(
                f"{self.path}: no depth frame on '{self.depth_topic}' could be matched "
                f"with colour and pose within --max-dt {self.opts.max_dt} s "
                f"(dropped: {dict(self.drops.dropped)})"
            )

    def _intrinsics(self) -> Intrinsics:
        if self.opts.intrinsics is not None:
            return self.opts.intrinsics
        if self.info is None:
            raise InputError(f"{self.path}: camera info topic '{self.info_topic}' has no messages")
        # ROS2 names the fields k, d; rosbags' ROS1 types keep K, D
        K = np.asarray(self.info.k if hasattr(self.info, "k") else self.info.K, float)
        D = np.asarray(self.info.d if hasattr(self.info, "d") else self.info.D, float)
        self.distortion = D.tolist()
        return Intrinsics(int(self.info.width), int(self.info.height), K[0], K[4], K[2], K[5])

    def _pose_source(self, tree: TfTree, samples, camera_default: str):
        """t -> camera pose: a TF chain to the camera, else the one pose topic (with its extrinsic)."""
        camera = self.opts.camera_frame or camera_default
        where = str(self.path)
        use_topic = self.pose_topic
        if use_topic is None:
            if tree.dynamic and camera in tree.frames():
                edges = tree.chain(self.opts.world_frame, camera, where)
                at, dynamic = tree.compose(edges, self.opts.max_dt, self.opts.max_pose_gap)
                if dynamic:
                    self.pose_source = f"tf:{edges[0][0]}->{camera}"
                    return at
            use_topic = self._only_pose_topic(tree, camera)
        if self.opts.world_frame:
            raise ConfigError(
                f"{where}: --world-frame {self.opts.world_frame} selects a /tf chain, but the poses "
                f"come from topic {use_topic} (in its own frame); drop --world-frame, or the pose topic"
            )
        mine = [(t, m, child) for (t, m, topic, child) in samples if topic == use_topic]
        if not mine:
            raise InputError(f"{where}: pose topic '{use_topic}' has no messages")
        check_monotonic([s[0] for s in mine], f"{where} topic {use_topic}")
        extr = self._extrinsic(tree, mine[0][2], camera)
        track = PoseTrack(np.array([s[0] for s in mine]), np.array([s[1] for s in mine]), f"{where} topic {use_topic}")
        self.pose_source = f"topic:{use_topic}"
        return lambda t: p if isinstance(p := track.at(t, self.opts.max_dt, self.opts.max_pose_gap), PoseMiss) else p @ extr

    def _only_pose_topic(self, tree: TfTree, camera: str) -> str:
        where = str(self.path)
        if len(self.pose_topics) == 1:
            return self.pose_topics[0]
        if len(self.pose_topics) > 1:
            raise InputError(f"{where}: several pose topics; pick one: " + options_hint("--pose-topic", self.pose_topics))
        if self.opts.camera_frame or self.opts.world_frame:
            tree.chain(self.opts.world_frame, camera, where)  # raises with the tree listed
            raise InputError(f"{where}: TF chain to '{camera}' has no time-varying transform")
        tree_txt = "; ".join(tree.describe()) or "empty"
        raise InputError(
            f"{where}: depth topic '{self.depth_topic}' has no pose source: no /tf chain "
            f"to its frame '{camera}' and no Odometry/PoseStamped/TransformStamped "
            f"topic (TF tree: {tree_txt})"
        )

    def _extrinsic(self, tree: TfTree, child: str, camera: str) -> np.ndarray:
        """Pose-source child frame -> camera optical frame: --extrinsic, else /tf_static, else identity."""
        if self.opts.extrinsic is not None:
            return self.opts.extrinsic
        child = frame_id(child)
        if not child or child == camera:
            return np.eye(4)
        T = tree.static_link(child, camera)
        if T is not None:
            return T
        raise InputError(
            f"{self.path}: poses are of frame '{child}' but depth is in '{camera}', and no "
            f"static TF links them; pass --extrinsic 'x y z qx qy qz qw'"
        )

    # -- frames ------------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, i: int) -> Frame:
        it = self.items[i]
        stamp, depth_lt, color_lt, pose = it.stamp, it.depth_logtime, it.color_logtime, it.pose
        with reading(self.path) as reader:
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
        if depth is None or (color_lt is not None and rgb is None):
            raise InputError(f"{self.path} topic {self.depth_topic} frame {i}: its messages could not be read back")
        return self._frame(i, stamp, depth, rgb, pose)

    def __iter__(self):
        """Stream all frames in one pass (what ingest uses)."""
        by_depth = {it.depth_logtime: k for k, it in enumerate(self.items)}
        by_color: dict[int, list[int]] = {}
        for k, it in enumerate(self.items):
            if it.color_logtime is not None:
                by_color.setdefault(it.color_logtime, []).append(k)
        pending: dict[int, dict] = {}
        with reading(self.path) as reader:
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
                while (
                    nxt in pending
                    and "depth" in pending[nxt]
                    and ("rgb" in pending[nxt] or self.items[nxt].color_logtime is None)
                ):
                    p = pending.pop(nxt)
                    it = self.items[nxt]
                    yield self._frame(nxt, it.stamp, p["depth"], p.get("rgb"), it.pose)
                    nxt += 1
        if nxt < len(self.items):
            raise InputError(
                f"{self.path}: {len(self.items) - nxt} of {len(self.items)} frames could not be read "
                f"back from topic {self.depth_topic} (a damaged bag?)"
            )

    def _frame(self, i, stamp, depth, rgb, pose) -> Frame:
        check_image_sizes(
            depth,
            rgb,
            self.intrinsics,
            f"{self.path} topic {self.depth_topic} frame {i}",
            f"{self.path} topic {self.color_topic} frame {i}",
            "camera info says",
        )
        depth = clean_depth(depth, self.drops)
        return Frame(i, stamp, depth, pose, self.intrinsics, rgb, name=f"{self.depth_topic}@{stamp:.6f}")

    def describe(self) -> dict:
        info = inspect_bag(self.path)
        info.update(
            frames=len(self),
            depth_topic=self.depth_topic,
            color_topic=self.color_topic,
            pose_source=self.pose_source,
            intrinsics=self.intrinsics.to_dict(),
        )
        return info
