"""Write small, deliberately broken or unusual ROS2 bags with rosbags' own writer, for error tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rnbf_cli.fixtures.scene import SceneSpec
from rnbf_cli.fixtures.writers import CAMERA_FRAME, BagOut, Msgs


def write_bag(
    path: Path,
    frames,
    *,
    depth=True,
    color=True,
    info=True,
    pose="pose",
    tf=False,
    color_encoding="rgb8",
    depth_encoding="32FC1",
    stamps=None,
    depth_override=None,
    storage="sqlite3",
    depth_shape_of=None,
    tf_skip=None,
    tf_quaternion=None,
    depth_topic="/cam/depth",
) -> Path:
    """A ROS2 bag of `frames` (RecordedFrame) with each piece switchable. `tf_skip=(a, b)` leaves
    /tf out for stamps in (a, b); `tf_quaternion(k)` may return an (x, y, z, w) to write instead."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    from rnbf_cli.readers.bag_io import ros2_typestore

    intr = SceneSpec().intrinsics
    m = Msgs(ros2_typestore(), ros1=False)
    plugin = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}[storage]
    with Writer(Path(path), version=9, storage_plugin=plugin) as w:
        out = BagOut(w, m)
        for k, f in enumerate(frames):
            t = f.stamp if stamps is None else stamps[k]
            lt = f.stamp  # log time stays ordered; header stamps may not
            if info:
                out.write("/cam/info", "sensor_msgs/msg/CameraInfo", lt, m.camera_info(t, CAMERA_FRAME, intr))
            if depth:
                d = f.depth if depth_override is None else depth_override(k, f.depth)
                arr = d.astype(np.float32) if depth_encoding == "32FC1" else np.round(d * 1000).astype(np.uint16)
                if depth_shape_of is not None and k == depth_shape_of:
                    arr = arr[::2, ::2]
                out.write(depth_topic, "sensor_msgs/msg/Image", lt, m.image(t, CAMERA_FRAME, arr, depth_encoding))
            if color:
                img = f.rgb if color_encoding in ("rgb8", "bgr8") else f.rgb[..., 0]
                out.write("/cam/color", "sensor_msgs/msg/Image", lt, m.image(t, CAMERA_FRAME, img, color_encoding))
            if pose == "pose":
                out.write("/cam/pose", "geometry_msgs/msg/PoseStamped", lt, m.pose_stamped(t, "map", f.pose))
            if tf and not (tf_skip and tf_skip[0] < t < tf_skip[1]):
                msg = m.tf(t, "map", CAMERA_FRAME, f.pose)
                q = tf_quaternion(k) if tf_quaternion else None
                if q is not None:
                    r = msg.transforms[0].transform.rotation
                    r.x, r.y, r.z, r.w = q
                out.write("/tf", "tf2_msgs/msg/TFMessage", lt, msg)
    return Path(path)
