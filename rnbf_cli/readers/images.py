"""Image decoding shared by the readers: files, raw ROS images and compressed ROS images."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from rnbf_cli.errors import InputError
from rnbf_cli.opencv import cv2

COLOR_ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8")
DEPTH_ENCODINGS = ("16UC1", "32FC1", "mono16")
_PNG_MAGIC = b"\x89PNG"


def read_image(path: Path, flags: int) -> np.ndarray | None:
    """An image file decoded by OpenCV, or None when it is missing or not an image. The bytes are
    read by Python, so any path works (cv2.imread crashes on some non-UTF-8 paths)."""
    try:
        data = np.fromfile(Path(path), dtype=np.uint8)
        return cv2.imdecode(data, flags) if data.size else None
    except (OSError, cv2.error):
        return None


def encode_image(ext: str, img: np.ndarray, params=()) -> bytes:
    """An image as PNG or JPEG bytes (written by Python: see read_image)."""
    ok, buf = cv2.imencode(ext, img, list(params))
    if not ok:
        raise InputError(f"cannot encode a {img.shape} {img.dtype} image as {ext}")
    return buf.tobytes()


def read_color_file(path: Path) -> np.ndarray:
    img = read_image(path, cv2.IMREAD_COLOR)
    if img is None:
        raise InputError(f"{path}: cannot read colour image")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def read_depth_file(path: Path, scale: float) -> np.ndarray:
    """A depth file in metres: uint16 PNG divided by `scale`, or float .npy / .exr / .tiff in metres."""
    path = Path(path)
    if path.suffix == ".npy":
        try:
            return np.load(path).astype(np.float32)
        except Exception as err:
            raise InputError(f"{path}: cannot read depth array ({err})") from None
    img = read_image(path, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise InputError(f"{path}: cannot read depth image")
    if img.ndim != 2:
        raise InputError(f"{path}: depth image has {img.shape[2]} channels; expected one (16-bit or float)")
    if img.dtype == np.uint16:
        return img.astype(np.float32) / np.float32(scale)
    if img.dtype in (np.float32, np.float64):
        return img.astype(np.float32)
    raise InputError(f"{path}: depth image is {img.dtype}; expected uint16 or float32")


def ros_color(msg, where: str) -> np.ndarray:
    """sensor_msgs Image or CompressedImage to RGB uint8."""
    if hasattr(msg, "format"):  # CompressedImage
        img = cv2.imdecode(np.frombuffer(bytes(msg.data), np.uint8), cv2.IMREAD_COLOR)
        if img is None:
            raise InputError(f"{where}: cannot decode compressed colour image (format '{msg.format}')")
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    enc = msg.encoding
    if enc not in COLOR_ENCODINGS:
        raise InputError(f"{where}: unsupported colour encoding '{enc}' (supported: {', '.join(COLOR_ENCODINGS)})")
    img = _raw_image(msg, where)
    conv = {
        "rgb8": None,
        "bgr8": cv2.COLOR_BGR2RGB,
        "rgba8": cv2.COLOR_RGBA2RGB,
        "bgra8": cv2.COLOR_BGRA2RGB,
        "mono8": cv2.COLOR_GRAY2RGB,
    }[enc]
    return np.ascontiguousarray(img if conv is None else cv2.cvtColor(img, conv))


def _raw_image(msg, where: str) -> np.ndarray:
    """Unpack a raw sensor_msgs/Image honouring `step` padding and byte order."""
    from rosbags.image.image import to_cvtype

    _, _, typestr, nchan = to_cvtype(msg.encoding)
    dtype = np.dtype(typestr)
    row_bytes = msg.width * nchan * dtype.itemsize
    data = np.frombuffer(bytes(msg.data), np.uint8)
    if msg.step < row_bytes or data.size < msg.step * msg.height:
        raise InputError(f"{where}: image data is {data.size} bytes; {msg.height}x{msg.step} expected")
    rows = data[: msg.step * msg.height].reshape(msg.height, msg.step)[:, :row_bytes]
    img = np.ascontiguousarray(rows).view(dtype.newbyteorder(">" if msg.is_bigendian else "<"))
    img = img.astype(dtype.newbyteorder("="))
    return img.reshape(msg.height, msg.width) if nchan == 1 else img.reshape(msg.height, msg.width, nchan)


def ros_depth(msg, where: str) -> np.ndarray:
    """Depth Image (16UC1 mm, 32FC1 m) or compressedDepth to float32 metres (NaN kept for cleaning)."""
    if hasattr(msg, "format"):
        return _compressed_depth(msg, where)
    enc = msg.encoding
    if enc not in DEPTH_ENCODINGS:
        raise InputError(f"{where}: unsupported depth encoding '{enc}' (supported: {', '.join(DEPTH_ENCODINGS)})")
    img = _raw_image(msg, where)
    if enc == "32FC1":
        return img.astype(np.float32)
    return img.astype(np.float32) / 1000.0


def _compressed_depth(msg, where: str) -> np.ndarray:
    """compressedDepth: a 12-byte header (format, depthQuantA, depthQuantB), then a PNG.

    16UC1 stores millimetres directly; 32FC1 stores quantised inverse depth:
    d = depthQuantA / (v - depthQuantB). The PNG is decoded unchanged (16-bit), which
    rosbags-image's decoder does not do.
    """
    fmt = msg.format.lower()
    if "compresseddepth" not in fmt:
        raise InputError(f"{where}: depth topic carries '{msg.format}', not compressedDepth")
    raw = bytes(msg.data)
    start = raw.find(_PNG_MAGIC)
    if start < 0:
        raise InputError(f"{where}: compressedDepth data holds no PNG (only PNG is supported)")
    img = cv2.imdecode(np.frombuffer(raw[start:], np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None or img.dtype != np.uint16:
        raise InputError(f"{where}: compressedDepth PNG does not decode to 16-bit")
    if fmt.startswith("32fc1"):
        if start < 12:
            raise InputError(f"{where}: compressedDepth 32FC1 lacks its quantisation header")
        _, qa, qb = struct.unpack("<iff", raw[start - 12 : start])
        v = img.astype(np.float32)
        with np.errstate(divide="ignore"):
            out = np.where(v > 0, qa / (v - qb), 0.0).astype(np.float32)
        return out
    return img.astype(np.float32) / 1000.0


def encode_compressed_depth_16u(depth_m: np.ndarray) -> bytes:
    """The inverse of the 16UC1 compressedDepth decoder (used to write fixture bags)."""
    mm = np.clip(np.round(depth_m * 1000.0), 0, 65535).astype(np.uint16)
    ok, png = cv2.imencode(".png", mm)
    assert ok
    return struct.pack("<iff", 0, 0.0, 0.0) + png.tobytes()
