"""Opening ROS1 .bag, ROS2 sqlite3 and ROS2 mcap recordings through rosbags' AnyReader: the type
stores, the message types rnbf reads, and what `rnbf info` lists."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from rnbf_cli.errors import InputError, RnbfError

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


def is_ros1(path: Path) -> bool:
    return Path(path).suffix == ".bag"


def stamp_of(msg) -> float:
    st = msg.header.stamp
    return float(st.sec) + 1e-9 * float(st.nanosec)


def open_bag(path: Path):
    """An opened AnyReader, or an InputError naming the bag."""
    from rosbags.highlevel import AnyReader

    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file or directory")
    try:
        reader = AnyReader([path], default_typestore=None if is_ros1(path) else ros2_typestore())
        reader.open()
        messages = sum(int(c.msgcount) for c in reader.connections)  # a damaged metadata.yaml may hold anything
    except Exception as err:  # rosbags raises several types for truncated or corrupt files
        msg = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise InputError(f"{path}: cannot read bag ({msg})") from None
    if not reader.connections or messages == 0:
        reader.close()
        raise InputError(f"{path}: bag is empty (no messages)")
    return reader


@contextmanager
def reading(path: Path) -> Iterator:
    """An opened bag for the block; whatever a damaged bag makes rosbags (or a message's contents
    make the decoders) raise inside it becomes one InputError naming the bag, and it is closed."""
    reader = open_bag(path)
    try:
        yield reader
    except (RnbfError, KeyboardInterrupt, GeneratorExit):
        raise
    except Exception as err:  # rosbags and the decoders raise many types on damaged data
        text = str(err).strip().splitlines()[0][:160] if str(err).strip() else ""
        raise InputError(f"{path}: corrupt or unreadable bag ({type(err).__name__}{': ' + text if text else ''})") from None
    finally:
        reader.close()


def options_hint(flag: str, topics) -> str:
    """Candidates as ready-to-paste options: '--depth-topic /a --depth-topic /b'."""
    return " ".join(f"{flag} {t}" for t in topics)
