"""image_transport's compressed images <-> numpy, with OpenCV (image_transport and its plugins
are not in the pip wheels, so the cell writes and reads their formats itself).

- `compressed` (colour): `format` "rgb8; jpeg compressed bgr8", `data` a JPEG (or PNG) of the image,
  as image_transport's compressed publisher writes for an rgb8 image.
- `compressedDepth` (compressed_depth_image_transport): `format` "32FC1; compressedDepth png" or
  "16UC1; compressedDepth png", `data` a 12-byte header (int32 format = 0, the inverse-depth coding,
  then two float32 quantisation parameters A and B, little-endian) followed by a PNG of 16-bit
  values. 32FC1 metres d are stored as round(A / d + B) with A = q (q + 1), B = 1 - A / depth_max
  (q = depth_quantization), 0 for NaN and beyond depth_max, and read back as A / (v - B): the step
  is d^2 / A, 0.05 mm at 0.7 m. 16UC1 millimetres are stored as they are (A = B = 0).
"""

from __future__ import annotations

import struct

import cv2
import numpy as np
from sensor_msgs.msg import CompressedImage

from .images import ImageFormatError

JPEG_FORMAT = "rgb8; jpeg compressed bgr8"
DEPTH_FORMAT_SUFFIX = "; compressedDepth png"
# compressed_depth_image_transport's defaults
DEPTH_MAX_M = 10.0
DEPTH_QUANTIZATION = 100.0
INV_DEPTH = 0
_HEADER = struct.Struct("<iff")
MAX_COMPRESSED_PIXELS = 4096 * 4096


def jpeg_bytes(rgb: np.ndarray, quality: int = 95) -> bytes:
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ImageFormatError(f"expected an (H, W, 3) uint8 RGB image, got {rgb.dtype} {rgb.shape}")
    ok, encoded = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ImageFormatError("OpenCV could not encode the JPEG")
    return encoded.tobytes()


def compressed_color(rgb: np.ndarray, stamp=None, frame_id: str = "", quality: int = 95) -> CompressedImage:
    msg = CompressedImage(format=JPEG_FORMAT, data=jpeg_bytes(rgb, quality))
    if stamp is not None:
        msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    return msg


def _decode(data: bytes, flags: int) -> np.ndarray:
    buffer = np.frombuffer(bytes(data), np.uint8)
    if buffer.size == 0:
        raise ImageFormatError("compressed image has no data")
    header = buffer[:32].tobytes()
    if not (header.startswith(b"\xff\xd8") or header.startswith(b"\x89PNG")):
        raise ImageFormatError("compressed data is neither a JPEG nor a PNG")
    try:
        image = cv2.imdecode(buffer, flags)
    except cv2.error as error:
        raise ImageFormatError(f"OpenCV could not decode the image: {error}") from error
    if image is None:
        raise ImageFormatError("OpenCV could not decode the image")
    if image.shape[0] * image.shape[1] > MAX_COMPRESSED_PIXELS:
        raise ImageFormatError(f"decoded image {image.shape[1]}x{image.shape[0]} is too large")
    return image


def decode_color(msg: CompressedImage) -> np.ndarray:
    """A `compressed` image (JPEG or PNG; any colour `format` image_transport writes) -> (H, W, 3) uint8 RGB."""
    if "compressedDepth" in msg.format:
        raise ImageFormatError(f"format {msg.format!r} is a compressedDepth image, not a colour one")
    return cv2.cvtColor(_decode(msg.data, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def depth_png_bytes(depth: np.ndarray, encoding: str = "32FC1", png_level: int = 3,
                    depth_max: float = DEPTH_MAX_M, depth_quantization: float = DEPTH_QUANTIZATION) -> bytes:
    """The `data` of a compressedDepth image: header + PNG (see the module docstring)."""
    if depth.ndim != 2:
        raise ImageFormatError(f"expected an (H, W) depth image, got shape {depth.shape}")
    if encoding == "32FC1":
        a = np.float32(depth_quantization * (depth_quantization + 1.0))
        b = np.float32(1.0 - a / depth_max)
        metres = np.asarray(depth, dtype=np.float32)
        valid = np.isfinite(metres) & (metres > 0) & (metres < depth_max)
        with np.errstate(divide="ignore", invalid="ignore"):
            inverse = np.where(valid, a / np.where(valid, metres, 1.0) + b, 0.0)
        # below A / (65535 - B) (0.15 m with the defaults) the code saturates
        values = np.clip(np.rint(inverse), 0, 65535).astype(np.uint16)
        header = _HEADER.pack(INV_DEPTH, float(a), float(b))
    elif encoding == "16UC1":
        values = np.asarray(depth, dtype=np.uint16).copy()
        values[values > np.uint16(min(65535, int(depth_max * 1000.0)))] = 0
        header = _HEADER.pack(INV_DEPTH, 0.0, 0.0)
    else:
        raise ImageFormatError(f"compressedDepth takes 32FC1 or 16UC1, not {encoding!r}")
    ok, encoded = cv2.imencode(".png", values, [cv2.IMWRITE_PNG_COMPRESSION, int(png_level)])
    if not ok:
        raise ImageFormatError("OpenCV could not encode the PNG")
    return header + encoded.tobytes()


def compressed_depth(depth: np.ndarray, stamp=None, frame_id: str = "", encoding: str = "32FC1",
                     png_level: int = 3) -> CompressedImage:
    msg = CompressedImage(format=encoding + DEPTH_FORMAT_SUFFIX, data=depth_png_bytes(depth, encoding, png_level))
    if stamp is not None:
        msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    return msg


def decode_depth(msg: CompressedImage) -> tuple[np.ndarray, str]:
    """A compressedDepth image -> (32FC1 metres with NaN invalid, or 16UC1 millimetres with 0 invalid; encoding)."""
    encoding, _, transport = msg.format.partition(";")
    encoding = encoding.strip()
    if "compressedDepth" not in transport or ("rvl" in transport):
        raise ImageFormatError(f"format {msg.format!r} is not a PNG compressedDepth image")
    data = bytes(msg.data)
    if len(data) <= _HEADER.size:
        raise ImageFormatError(f"compressedDepth data of {len(data)} bytes has no image after its header")
    _, a, b = _HEADER.unpack_from(data)
    values = _decode(data[_HEADER.size:], cv2.IMREAD_UNCHANGED)
    if values.dtype != np.uint16 or values.ndim != 2:
        raise ImageFormatError(f"compressedDepth PNG holds {values.dtype} {values.shape}, expected 16-bit single channel")
    if encoding == "32FC1":
        if not (np.isfinite(a) and np.isfinite(b)) or a <= 0:
            raise ImageFormatError(f"compressedDepth quantisation parameters A={a}, B={b} are unusable")
        with np.errstate(divide="ignore", invalid="ignore"):
            metres = (np.float32(a) / (values.astype(np.float32) - np.float32(b))).astype(np.float32)
        metres[values == 0] = np.nan
        return metres, encoding
    if encoding == "16UC1":
        return values, encoding
    raise ImageFormatError(f"compressedDepth encoding {encoding!r} is not 32FC1 or 16UC1")
