"""Image codecs for sensor_msgs/Image and sensor_msgs/CompressedImage.

Decoders take any object with the message's fields (rosbags messages of ROS 1 or ROS 2,
mcap_ros2 decoded messages, or `ImageFields`) and return `(array, encoding)`:

- colour and mono images come back in the message's own channel order as uint8
  (`rgb8`, `bgr8`, `rgba8`, `bgra8`: H x W x C; `mono8`: H x W) or uint16 (`mono16`: H x W);
- depth comes back as float32 metres, H x W, with 0 meaning invalid (never NaN or inf):
  `16UC1` is millimetres (0 = invalid), `32FC1` is metres (NaN, inf and negatives -> 0).

The returned `encoding` is the source encoding (for a CompressedImage, the original encoding
named before the `;` of its format string when there is one, e.g. `rgb8; jpeg compressed bgr8`
decodes to rgb8). Errors are `ImageError` with a one-line reason; the caller adds topic and stamp.

Encoders are deterministic (fixed codec parameters, no metadata): the same array gives the
same bytes on the same machine.
"""

from __future__ import annotations

import contextlib
import os
import re
import struct
import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Final, Protocol

import cv2
import numpy as np
from numpy.typing import NDArray

from dvnfc_cli.errors import ImageError

# OpenCV's decoders print their own diagnostics on stderr ("[ERROR:0@0.05] ... IHDR chunk shall
# be first") before returning None; every decode failure is reported here instead, as one line
# naming the file or topic, so OpenCV's logging is kept quiet.
cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)

DEPTH_ENCODINGS: Final = frozenset({"16UC1", "32FC1"})
COLOR_ENCODINGS: Final = frozenset({"rgb8", "bgr8", "rgba8", "bgra8", "mono8", "mono16"})

# encoding -> (numpy base dtype, channels)
_LAYOUT: Final[dict[str, tuple[type[np.generic], int]]] = {
    "rgb8": (np.uint8, 3),
    "bgr8": (np.uint8, 3),
    "rgba8": (np.uint8, 4),
    "bgra8": (np.uint8, 4),
    "mono8": (np.uint8, 1),
    "mono16": (np.uint16, 1),
    "16UC1": (np.uint16, 1),
    "32FC1": (np.float32, 1),
}
# camera encodings decoded to bgr8 on reading: encoding -> (bytes per pixel, cv2 conversion or
# None for a 16-bit one scaled to 8 bits; ROS's bayer_rggb8 is OpenCV's BayerBG, as in cv_bridge)
_TO_BGR: Final[dict[str, tuple[int, int | None]]] = {
    "yuv422": (2, cv2.COLOR_YUV2BGR_UYVY),
    "uyvy": (2, cv2.COLOR_YUV2BGR_UYVY),
    "yuv422_yuy2": (2, cv2.COLOR_YUV2BGR_YUY2),
    "yuyv": (2, cv2.COLOR_YUV2BGR_YUY2),
    "bayer_rggb8": (1, cv2.COLOR_BayerBG2BGR),
    "bayer_bggr8": (1, cv2.COLOR_BayerRG2BGR),
    "bayer_gbrg8": (1, cv2.COLOR_BayerGR2BGR),
    "bayer_grbg8": (1, cv2.COLOR_BayerGB2BGR),
    "rgb16": (6, cv2.COLOR_RGB2BGR),
    "bgr16": (6, None),
    "8UC3": (3, None),
    "8UC1": (1, None),
}
SUPPORTED_ENCODINGS: Final = frozenset(_LAYOUT)
"""Encodings written and read as they are."""
DECODED_TO_BGR: Final = frozenset(_TO_BGR)
"""Camera encodings read (not written): decoded to bgr8."""

PNG_LEVEL_DEFAULT: Final = 5
"""zlib level of the PNGs we write, with a fixed row filter per kind instead of OpenCV's
adaptive choice: colour images unfiltered, depth images with libpng's fast filters (sub, up).
On rendered 320x240 frames of the default scenario this is about as small as level 6 with
adaptive filters (default run 386 vs 383 MB) at 0.37x its encoding time (3.3 vs 8.9 ms a
camera frame), which keeps the default run both under 400 MB and above 1.5x real time."""


def _png_params(level: int, png_filter: int) -> list[int]:
    """cv2.imencode parameters of our PNGs: zlib `level`, one row filter (cv2.IMWRITE_PNG_FILTER_*)."""
    return [int(cv2.IMWRITE_PNG_COMPRESSION), int(level), int(cv2.IMWRITE_PNG_FILTER), int(png_filter)]


PNG_COLOUR_FILTER: Final = int(cv2.IMWRITE_PNG_FILTER_NONE)
PNG_DEPTH_FILTER: Final = int(cv2.IMWRITE_PNG_FAST_FILTERS)
JPEG_QUALITY_DEFAULT: Final = 90
COMPRESSED_DEPTH_HEADER_BYTES: Final = 12
"""compressed_depth_image_transport ConfigHeader: int32 format, float32 depthParam[2]."""
_PNG_MAGIC: Final = b"\x89PNG\r\n\x1a\n"


class ImageLike(Protocol):
    """The fields of a sensor_msgs/Image that the decoder reads."""

    @property
    def height(self) -> int: ...
    @property
    def width(self) -> int: ...
    @property
    def encoding(self) -> str: ...
    @property
    def is_bigendian(self) -> int: ...
    @property
    def step(self) -> int: ...
    @property
    def data(self) -> Any: ...


class CompressedLike(Protocol):
    """The fields of a sensor_msgs/CompressedImage that the decoder reads."""

    @property
    def format(self) -> str: ...
    @property
    def data(self) -> Any: ...


@dataclass(frozen=True, eq=False)
class ImageFields:
    """The payload fields of a sensor_msgs/Image (no header)."""

    height: int
    width: int
    encoding: str
    is_bigendian: int
    step: int
    data: NDArray[np.uint8]
    """Flat uint8 buffer of height * step bytes."""


def _as_bytes(data: Any) -> NDArray[np.uint8]:
    """Message data (bytes, memoryview, uint8 array or list of ints) as a flat uint8 array."""
    if isinstance(data, np.ndarray):
        return np.ascontiguousarray(data, dtype=np.uint8).reshape(-1)
    if isinstance(data, bytes | bytearray | memoryview):
        return np.frombuffer(data, dtype=np.uint8)
    try:
        return np.asarray(data, dtype=np.uint8).reshape(-1)
    except (TypeError, ValueError) as err:
        raise ImageError(f"image data of type {type(data).__name__} is not a byte buffer") from err


def depth_mm_to_m(raw_mm: NDArray[Any]) -> NDArray[np.float32]:
    """16UC1 millimetres -> float32 metres (0 stays 0 = invalid). The one conversion: the
    simulator feeds the stack exactly what a decoder of its log gives back."""
    return (raw_mm.astype(np.float32) / np.float32(1000.0)).astype(np.float32)


def _depth_to_m(raw: NDArray[Any], encoding: str) -> NDArray[np.float32]:
    if encoding == "16UC1":
        return depth_mm_to_m(raw)
    depth = raw.astype(np.float32, copy=True)
    depth[~np.isfinite(depth) | (depth < 0)] = 0.0
    return depth


def decode_image_msg(msg: ImageLike) -> tuple[NDArray[Any], str]:
    """sensor_msgs/Image -> (array, encoding); see the module docstring for dtypes and units."""
    encoding = str(msg.encoding)
    if encoding in _TO_BGR:
        return _decode_to_bgr(msg, encoding), "bgr8"
    layout = _LAYOUT.get(encoding)
    if layout is None:
        raise ImageError(
            f"unsupported image encoding {encoding!r} "
            f"(supported: {', '.join(sorted(SUPPORTED_ENCODINGS | DECODED_TO_BGR))})"
        )
    base, channels = layout
    height, width = int(msg.height), int(msg.width)
    itemsize = np.dtype(base).itemsize
    rows = _packed_rows(msg, encoding, channels * itemsize)
    dtype = np.dtype(base).newbyteorder(">" if msg.is_bigendian and itemsize > 1 else "<")
    pixels = rows.view(dtype).reshape((height, width, channels))
    shape = (height, width) if channels == 1 else (height, width, channels)
    native: NDArray[Any] = pixels.astype(np.dtype(base), copy=True).reshape(shape)  # native order, own memory
    if encoding in DEPTH_ENCODINGS:
        return _depth_to_m(native, encoding), encoding
    return native, encoding


def _packed_rows(msg: ImageLike, encoding: str, pixel_bytes: int) -> NDArray[np.uint8]:
    """The image's rows without their padding (height x width * pixel_bytes bytes)."""
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    if height <= 0 or width <= 0:
        raise ImageError(f"empty {encoding} image: {width}x{height}")
    row_bytes = width * pixel_bytes
    if step < row_bytes:
        raise ImageError(f"{encoding} image step {step} is smaller than width*{pixel_bytes} = {row_bytes}")
    buf = _as_bytes(msg.data)
    need = height * step
    if buf.size < need:
        raise ImageError(f"{encoding} image data has {buf.size} bytes, expected height*step = {need}")
    return np.ascontiguousarray(buf[:need].reshape(height, step)[:, :row_bytes])


def _decode_to_bgr(msg: ImageLike, encoding: str) -> NDArray[np.uint8]:
    """A YUV 4:2:2, Bayer, 16-bit colour or generic 8UCn camera image as bgr8 (H x W x 3)."""
    pixel_bytes, code = _TO_BGR[encoding]
    height, width = int(msg.height), int(msg.width)
    if encoding.startswith(("yuv", "uyvy")) and width % 2:
        raise ImageError(f"{encoding} image width {width} is odd (4:2:2 pairs pixels)")
    rows = _packed_rows(msg, encoding, pixel_bytes)
    if pixel_bytes == 6:  # 16-bit RGB / BGR: the top byte of each channel
        be = bool(msg.is_bigendian)
        wide = rows.view(np.dtype(">u2" if be else "<u2")).reshape(height, width, 3)
        eight = (wide >> 8).astype(np.uint8)
        return eight if code is None else np.ascontiguousarray(cv2.cvtColor(eight, code))
    if code is None:
        pixels = rows.reshape(height, width, pixel_bytes)
        return pixels.copy() if pixel_bytes == 3 else np.ascontiguousarray(np.repeat(pixels, 3, axis=2))
    shaped = rows.reshape(height, width, pixel_bytes) if pixel_bytes > 1 else rows.reshape(height, width)
    return np.ascontiguousarray(cv2.cvtColor(shaped, code))


def _mm_from_m(depth_m: NDArray[Any]) -> NDArray[np.uint16]:
    d = np.asarray(depth_m, dtype=np.float64)
    ok = np.isfinite(d) & (d > 0)
    mm = np.zeros(d.shape, dtype=np.float64)
    mm[ok] = np.rint(d[ok] * 1000.0)
    mm[mm > 65535.0] = 0.0  # beyond the 16UC1 range reads as invalid, like a real sensor
    return mm.astype(np.uint16)


def _check_shape(array: NDArray[Any], encoding: str) -> tuple[int, int, int]:
    channels = _LAYOUT[encoding][1]
    a = np.asarray(array)
    if channels == 1:
        if a.ndim == 3 and a.shape[2] == 1:
            a = a[:, :, 0]
        if a.ndim != 2:
            raise ImageError(f"{encoding} image must be H x W, got shape {a.shape}")
    elif a.ndim != 3 or a.shape[2] != channels:
        raise ImageError(f"{encoding} image must be H x W x {channels}, got shape {a.shape}")
    if a.shape[0] == 0 or a.shape[1] == 0:
        raise ImageError(f"empty {encoding} image: shape {a.shape}")
    return int(a.shape[0]), int(a.shape[1]), channels


def encode_image(array: NDArray[Any], encoding: str, *, is_bigendian: bool = False) -> ImageFields:
    """Array -> Image fields, rows packed (step = width * bytes per pixel).

    `16UC1` takes float metres (rounded to mm; 0, negative, non-finite or > 65.535 m -> 0) or
    uint16 millimetres as they are; `32FC1` takes metres (cast to float32); the others take
    uint8 (uint16 for mono16) arrays in that channel order.
    """
    if encoding not in _LAYOUT:
        raise ImageError(f"unsupported image encoding {encoding!r} (supported: {', '.join(sorted(_LAYOUT))})")
    height, width, channels = _check_shape(array, encoding)
    base, _ = _LAYOUT[encoding]
    a = np.asarray(array).reshape(height, width, channels)
    if encoding == "16UC1":
        if np.issubdtype(a.dtype, np.integer) and a.dtype != np.uint16:
            raise ImageError(f"16UC1 depth must be uint16 millimetres or float metres, got {a.dtype}")
        pix: NDArray[Any] = a if a.dtype == np.uint16 else _mm_from_m(a)
    elif encoding == "32FC1":
        if not np.issubdtype(a.dtype, np.floating):
            raise ImageError(f"32FC1 depth must be a float array in metres, got {a.dtype}")
        pix = a.astype(np.float32)
    else:
        if a.dtype != np.dtype(base):
            raise ImageError(f"{encoding} image must be {np.dtype(base).name}, got {a.dtype}")
        pix = a
    itemsize = np.dtype(base).itemsize
    big = bool(is_bigendian) and itemsize > 1
    out = np.ascontiguousarray(pix, dtype=np.dtype(base).newbyteorder(">" if big else "<"))
    data = out.reshape(-1).view(np.uint8).copy()
    return ImageFields(height, width, encoding, int(big), width * channels * itemsize, data)


# ---------------------------------------------------------------- CompressedImage


def _parse_format(fmt: str) -> tuple[str | None, str]:
    """`"rgb8; jpeg compressed bgr8"` -> ("rgb8", "jpeg compressed bgr8"); `"png"` -> (None, "png")."""
    if ";" in fmt:
        head, tail = fmt.split(";", 1)
        return head.strip(), tail.strip().lower()
    text = fmt.strip()
    if text in _LAYOUT:
        return text, ""
    return None, text.lower()


# -- quiet decoding ------------------------------------------------------------------------------
#
# libpng and libjpeg (inside cv2.imdecode) print their diagnostics with fprintf(stderr) - "libpng
# error: PNG input buffer is incomplete", "Corrupt JPEG data: premature end of data segment" -
# which OpenCV's log level does not reach. `imdecode_quiet` points the C-level stderr (fd 2) at a
# pipe for the duration of one cv2.imdecode call and returns what the decoder printed, so that
# the caller can put it into its own one-line error or warning. Only decoding is wrapped (the
# run-log writer's encoding is not). The redirection is process-wide, so:
# - one lock serialises the redirecting decodes (two overlapping redirections would restore the
#   wrong fd 2);
# - fd 2 is restored in a `finally`, also when cv2 raises;
# - both pipe ends are non-blocking: a decoder that prints more than the pipe holds loses the
#   rest instead of blocking, and an fd 2 inherited by a child started meanwhile cannot hang the
#   read;
# - another thread may write to fd 2 during the (millisecond) decode: what it wrote is captured
#   too, so only lines that are decoder messages (`_DECODER_LINE`) are kept, and every other
#   line is written back to the real stderr unchanged right after the decode.
# Without a usable fd 2 (closed) the decode simply runs unwrapped.

_FD2_LOCK: Final = threading.Lock()
_DECODER_LINE: Final = re.compile(
    r"^(libpng (error|warning)|Corrupt JPEG data|Premature end of JPEG file|Invalid SOS parameters"
    r"|Inconsistent progression sequence|Unknown Adobe color transform|Warning: unknown JFIF"
    r"|Application transferred too many scanlines)"
)
"""Lines that libpng (`png_default_error`, `png_default_warning`) and libjpeg(-turbo)'s warnings
(jerror.h JWRN_*, the only messages OpenCV's libjpeg setup prints) start with."""
_DIAGNOSTIC_MAX_CHARS: Final = 300
_DEFAULT_WARNINGS_MAX: Final = 10
_default_warnings = [0]


def _redirect_fd2() -> tuple[int, int] | None:
    """(saved fd 2, read end of the pipe now on fd 2), or None when fd 2 cannot be redirected."""
    with contextlib.suppress(OSError, ValueError, AttributeError):
        sys.stderr.flush()  # Python's pending text goes to the real stderr first (None: no stderr)
    try:
        saved = os.dup(2)
    except OSError:
        return None
    try:
        r, w = os.pipe()
    except OSError:
        os.close(saved)
        return None
    try:
        os.set_blocking(r, False)
        os.set_blocking(w, False)
        os.dup2(w, 2)
    except OSError:
        for fd in (r, w, saved):
            os.close(fd)
        return None
    os.close(w)
    return saved, r


def _restore_fd2(saved: int, r: int) -> bytes:
    """Put the saved fd 2 back, close the pipe; what was written to fd 2 meanwhile."""
    chunks: list[bytes] = []
    try:
        os.dup2(saved, 2)
    finally:
        os.close(saved)
        try:
            while True:
                try:
                    chunk = os.read(r, 65536)
                except BlockingIOError:
                    break
                if not chunk:
                    break
                chunks.append(chunk)
        finally:
            os.close(r)
    return b"".join(chunks)


def _split_captured(raw: bytes) -> str:
    """The decoder's messages in `raw` as one line; any other text goes back to the real stderr."""
    if not raw:
        return ""
    ours: list[str] = []
    other: list[str] = []
    for line in raw.decode("utf-8", "replace").splitlines(keepends=True):
        text = line.strip()
        if _DECODER_LINE.match(text):
            ours.append(text)
        else:  # a bare "\n" too: print() writes a line's end apart from its text, and another
            other.append(line)  # thread's line cut there lost it (two lines ran together)
    if other:
        with contextlib.suppress(OSError):
            os.write(2, "".join(other).encode("utf-8", "replace"))
    diag = "; ".join(dict.fromkeys(ours))  # in order, each message once
    if len(diag) > _DIAGNOSTIC_MAX_CHARS:
        diag = diag[: _DIAGNOSTIC_MAX_CHARS - 3] + "..."
    return diag


def imdecode_quiet(
    data: NDArray[np.uint8], flags: int = cv2.IMREAD_UNCHANGED
) -> tuple[NDArray[Any] | None, str]:
    """cv2.imdecode with the decoder's stderr output captured: (image or None, what libpng /
    libjpeg printed as one line, "" when nothing). cv2.error propagates (fd 2 restored)."""
    with _FD2_LOCK:
        redirected = _redirect_fd2()
        if redirected is None:
            return cv2.imdecode(data, flags), ""
        try:
            img = cv2.imdecode(data, flags)
        finally:
            raw = _restore_fd2(*redirected)
            diag = _split_captured(raw)
    return img, diag


def _default_warning(text: str) -> None:
    """A decoder warning with nobody to hand it to: one `dvnfc: warning:` line on stderr (the
    first `_DEFAULT_WARNINGS_MAX` of a process, then a note that the rest are not shown)."""
    n = _default_warnings[0]
    _default_warnings[0] = n + 1
    if n < _DEFAULT_WARNINGS_MAX:
        print(f"dvnfc: warning: {text}", file=sys.stderr)
    elif n == _DEFAULT_WARNINGS_MAX:
        print("dvnfc: warning: further image decoder warnings are not shown", file=sys.stderr)


def imdecode(
    data: NDArray[np.uint8],
    what: str,
    flags: int = cv2.IMREAD_UNCHANGED,
    *,
    on_warning: Callable[[str], None] | None = None,
) -> NDArray[Any]:
    """cv2.imdecode of encoded bytes; ImageError with a one-line reason naming `what` (the
    decoder's own message when it printed one). An image that decodes although the decoder
    complained (a corrupt JPEG segment, a libpng warning) is returned, and the complaint goes to
    `on_warning` as one line naming `what` (default: a `dvnfc: warning:` line on stderr)."""
    if data.size == 0:
        raise ImageError(f"{what} data is empty")
    try:
        img, diag = imdecode_quiet(data, flags)
    except cv2.error as err:
        reason = " ".join(str(err).split())
        raise ImageError(f"cannot decode {what} data ({data.size} bytes): {reason}") from err
    if img is None:
        raise ImageError(f"cannot decode {what} data ({data.size} bytes): {diag or 'not a readable image'}")
    if diag:
        (on_warning or _default_warning)(f"{what}: decoder warning: {diag}")
    return np.asarray(img)


def _natural_encoding(img: NDArray[Any]) -> str:
    if img.ndim == 2:
        return "mono16" if img.dtype == np.uint16 else "mono8"
    return {3: "bgr8", 4: "bgra8"}.get(int(img.shape[2]), "bgr8")


_CVT: Final[dict[tuple[str, str], int]] = {
    ("bgr8", "rgb8"): cv2.COLOR_BGR2RGB,
    ("bgr8", "rgba8"): cv2.COLOR_BGR2RGBA,
    ("bgr8", "bgra8"): cv2.COLOR_BGR2BGRA,
    ("bgr8", "mono8"): cv2.COLOR_BGR2GRAY,
    ("bgra8", "rgba8"): cv2.COLOR_BGRA2RGBA,
    ("bgra8", "rgb8"): cv2.COLOR_BGRA2RGB,
    ("bgra8", "bgr8"): cv2.COLOR_BGRA2BGR,
    ("bgra8", "mono8"): cv2.COLOR_BGRA2GRAY,
    ("mono8", "rgb8"): cv2.COLOR_GRAY2RGB,
    ("mono8", "bgr8"): cv2.COLOR_GRAY2BGR,
    ("mono8", "rgba8"): cv2.COLOR_GRAY2RGBA,
    ("mono8", "bgra8"): cv2.COLOR_GRAY2BGRA,
}


def as_rgb8(img: NDArray[Any], encoding: str) -> NDArray[np.uint8] | None:
    """A decoded colour or grey image (`decode_image_msg`, `decode_compressed`) as HxWx3 RGB for a
    viewer; None for what has no such view (depth, 16-bit)."""
    if encoding == "rgb8":
        return img
    if encoding == "rgba8":
        return np.asarray(cv2.cvtColor(img, cv2.COLOR_RGBA2RGB))
    code = _CVT.get((encoding, "rgb8"))
    return None if code is None else np.asarray(cv2.cvtColor(img, code))


def _to_encoding(img: NDArray[Any], have: str, want: str) -> NDArray[Any]:
    if have == want:
        return img
    if want in DEPTH_ENCODINGS or "mono16" in (have, want):
        raise ImageError(f"compressed image decodes to {have}, cannot convert it to {want}")
    code = _CVT.get((have, want))
    if code is None:
        raise ImageError(f"compressed image decodes to {have}, cannot convert it to {want}")
    return np.asarray(cv2.cvtColor(img, code))


def decode_compressed_msg(
    msg: CompressedLike, *, on_warning: Callable[[str], None] | None = None
) -> tuple[NDArray[Any], str]:
    """sensor_msgs/CompressedImage -> (array, encoding).

    Formats: `jpeg`, `png` (or anything cv2 reads), image_transport's
    `"<enc>; <jpeg|png> compressed <enc2>"`, and compressed_depth_image_transport's
    `"16UC1; compressedDepth [png|rvl]"` / `"32FC1; compressedDepth [png|rvl]"`
    (12-byte header, 32FC1 as quantised inverse depth with depthQuantA/B). A decoder's
    complaint about an image that still decodes goes to `on_warning` (see `imdecode`).
    """
    return decode_compressed(str(msg.format), msg.data, on_warning=on_warning)


def decode_compressed(
    fmt: str, data_in: Any, *, on_warning: Callable[[str], None] | None = None
) -> tuple[NDArray[Any], str]:
    """`decode_compressed_msg` of a CompressedImage's two fields: its format and data (bytes or
    a uint8 array), e.g. the pair `encode_compressed` returns."""
    original, codec = _parse_format(fmt)
    data = _as_bytes(data_in)
    if "compresseddepth" in codec or "compresseddepth" in fmt.lower():
        return _decode_compressed_depth(data, original or "16UC1", codec, fmt, on_warning)
    if original is not None and original not in _LAYOUT:
        raise ImageError(f"unsupported compressed image encoding {original!r} in format {fmt!r}")
    img = imdecode(data, f"compressed image (format {fmt!r})", on_warning=on_warning)
    have = _natural_encoding(img)
    if original in DEPTH_ENCODINGS:
        if original != "16UC1" or img.ndim != 2 or img.dtype != np.uint16:
            raise ImageError(f"format {fmt!r} says {original} but the data decodes to {have}")
        return _depth_to_m(img, original), original
    want = original or have
    return np.ascontiguousarray(_to_encoding(img, have, want)), want


def _decode_compressed_depth(
    data: NDArray[np.uint8],
    encoding: str,
    codec: str,
    fmt: str,
    on_warning: Callable[[str], None] | None = None,
) -> tuple[NDArray[np.float32], str]:
    if encoding not in DEPTH_ENCODINGS:
        raise ImageError(f"compressedDepth needs 16UC1 or 32FC1, format {fmt!r} says {encoding!r}")
    method = "rvl" if "compresseddepth rvl" in codec else "png"
    if "compresseddepth " in codec and method == "png" and "compresseddepth png" not in codec:
        raise ImageError(f"unsupported compressedDepth method in format {fmt!r}")
    raw = data.tobytes()
    quant_a = quant_b = 0.0
    if method == "png" and raw.startswith(_PNG_MAGIC):
        payload = raw  # very old compressed_depth_image_transport: no ConfigHeader
    else:
        if len(raw) <= COMPRESSED_DEPTH_HEADER_BYTES:
            raise ImageError(
                f"compressedDepth data has {len(raw)} bytes, not more than its "
                f"{COMPRESSED_DEPTH_HEADER_BYTES}-byte header"
            )
        _, quant_a, quant_b = struct.unpack_from("<iff", raw, 0)
        payload = raw[COMPRESSED_DEPTH_HEADER_BYTES:]
    if method == "rvl":
        inv = _rvl_image(payload)
    else:
        img = imdecode(
            np.frombuffer(payload, dtype=np.uint8),
            f"compressedDepth png (format {fmt!r})",
            on_warning=on_warning,
        )
        if img.ndim != 2 or img.dtype != np.uint16:
            raise ImageError(
                f"compressedDepth png holds a {img.dtype} image of shape {img.shape}, not 16-bit mono"
            )
        inv = img
    if encoding == "16UC1":
        return _depth_to_m(inv, "16UC1"), encoding
    if not (np.isfinite(quant_a) and np.isfinite(quant_b)) or quant_a == 0.0:
        raise ImageError(f"compressedDepth 32FC1 header has unusable depthQuantA/B = {quant_a}, {quant_b}")
    q = inv.astype(np.float32)
    depth = np.zeros(inv.shape, dtype=np.float32)
    ok = inv != 0
    with np.errstate(divide="ignore", invalid="ignore"):
        depth[ok] = np.float32(quant_a) / (q[ok] - np.float32(quant_b))
    depth[~np.isfinite(depth) | (depth < 0)] = 0.0
    return depth, encoding


def _rvl_image(payload: bytes) -> NDArray[np.uint16]:
    if len(payload) < 8:
        raise ImageError(f"compressedDepth rvl data has {len(payload)} bytes, too short for its size header")
    cols, rows = struct.unpack_from("<II", payload, 0)
    if rows == 0 or cols == 0 or rows * cols > 5 * len(payload) + 64:
        raise ImageError(f"compressedDepth rvl data reports an implausible size {cols}x{rows}")
    return rvl_decode(payload[8:], rows * cols).reshape(rows, cols)


def rvl_decode(data: bytes, n_pixels: int) -> NDArray[np.uint16]:
    """Decode RVL (Wilson 2017, as in compressed_depth_image_transport) into n_pixels uint16."""
    usable = len(data) - len(data) % 4
    words = np.frombuffer(data[:usable], dtype="<u4")
    shifts = np.arange(28, -1, -4, dtype=np.uint32)
    nibbles = ((words[:, None] >> shifts) & 0xF).reshape(-1).astype(np.int64)
    ends = np.flatnonzero((nibbles & 0x8) == 0)
    if ends.size == 0:
        raise ImageError("compressedDepth rvl data holds no values")
    starts = np.concatenate(([0], ends[:-1] + 1))
    used = int(ends[-1]) + 1
    pos = np.arange(used) - np.repeat(starts, ends - starts + 1)
    if int(pos.max(initial=0)) > 10:
        raise ImageError("compressedDepth rvl data is corrupt (overlong value)")
    contrib = (nibbles[:used] & 0x7) << (3 * pos)
    values = np.add.reduceat(contrib, starts)
    out = np.zeros(n_pixels, dtype=np.uint16)
    deltas: list[NDArray[np.int64]] = []
    where: list[NDArray[np.int64]] = []
    i, filled, n_values = 0, 0, values.size
    while filled < n_pixels:
        if i + 1 >= n_values:
            raise ImageError(f"compressedDepth rvl data ends after {filled} of {n_pixels} pixels")
        zeros, nonzeros = int(values[i]), int(values[i + 1])
        i += 2
        filled += zeros
        if filled + nonzeros > n_pixels:
            raise ImageError(f"compressedDepth rvl data overruns the image ({n_pixels} pixels)")
        if i + nonzeros > n_values:
            raise ImageError(f"compressedDepth rvl data ends after {filled} of {n_pixels} pixels")
        deltas.append(values[i : i + nonzeros])
        where.append(np.arange(filled, filled + nonzeros))
        i += nonzeros
        filled += nonzeros
    if deltas:
        zig = np.concatenate(deltas)
        delta = (zig >> 1) ^ -(zig & 1)
        out[np.concatenate(where)] = (np.cumsum(delta) & 0xFFFF).astype(np.uint16)
    return out


def rvl_encode(pixels: NDArray[np.uint16]) -> bytes:
    """Encode uint16 pixels with RVL (reference implementation; slow, for tests and small images)."""
    flat = [int(v) for v in np.asarray(pixels, dtype=np.uint16).reshape(-1)]
    out = bytearray()
    word, nibbles = 0, 0

    def vle(value: int) -> None:
        nonlocal word, nibbles
        while True:
            nibble = value & 0x7
            value >>= 3
            if value:
                nibble |= 0x8
            word = ((word << 4) | nibble) & 0xFFFFFFFF
            nibbles += 1
            if nibbles == 8:
                out.extend(struct.pack("<I", word))
                word, nibbles = 0, 0
            if not value:
                break

    i, n, previous = 0, len(flat), 0
    while i < n:
        zeros = 0
        while i < n and flat[i] == 0:
            zeros += 1
            i += 1
        vle(zeros)
        j = i
        while j < n and flat[j] != 0:
            j += 1
        vle(j - i)
        for k in range(i, j):
            delta = flat[k] - previous
            vle(delta << 1 if delta >= 0 else -2 * delta - 1)  # zigzag
            previous = flat[k]
        i = j
    if nibbles:
        out.extend(struct.pack("<I", (word << (4 * (8 - nibbles))) & 0xFFFFFFFF))
    return bytes(out)


def encode_compressed(
    array: NDArray[Any],
    fmt: str = "png",
    *,
    encoding: str = "rgb8",
    quality: int = JPEG_QUALITY_DEFAULT,
    png_level: int = PNG_LEVEL_DEFAULT,
) -> tuple[str, bytes]:
    """Colour/mono array -> (CompressedImage.format, data) as image_transport's compressed plugin.

    `fmt` is `png` or `jpeg`; the format string is `"<encoding>; <fmt> compressed <bgr8|mono8|...>"`.
    """
    fmt = str(fmt)  # a str Enum member works too
    if fmt not in ("png", "jpeg"):
        raise ImageError(f"compressed format must be png or jpeg, got {fmt!r}")
    if encoding not in COLOR_ENCODINGS:
        raise ImageError(f"encode_compressed takes {', '.join(sorted(COLOR_ENCODINGS))}, got {encoding!r}")
    height, width, _ = _check_shape(array, encoding)
    base, _ = _LAYOUT[encoding]
    a = np.asarray(array)
    if a.dtype != np.dtype(base):
        raise ImageError(f"{encoding} image must be {np.dtype(base).name}, got {a.dtype}")
    if fmt == "jpeg" and encoding == "mono16":
        raise ImageError("jpeg cannot hold mono16; use png")
    if encoding in ("rgb8", "bgr8"):
        target = "bgr8"
        # cvtColor's swap is the same bytes as copying a[:, :, ::-1], at 1/50 of its time
        img = cv2.cvtColor(np.ascontiguousarray(a), cv2.COLOR_RGB2BGR) if encoding == "rgb8" else a
    elif encoding in ("rgba8", "bgra8"):
        if fmt == "jpeg":
            target = "bgr8"
            img = cv2.cvtColor(
                np.ascontiguousarray(a), cv2.COLOR_RGBA2BGR if encoding == "rgba8" else cv2.COLOR_BGRA2BGR
            )
        else:
            target = "bgra8"
            img = cv2.cvtColor(np.ascontiguousarray(a), cv2.COLOR_RGBA2BGRA) if encoding == "rgba8" else a
    else:
        target = encoding
        img = a.reshape(height, width)
    if fmt == "jpeg":
        params = [int(cv2.IMWRITE_JPEG_QUALITY), int(quality), int(cv2.IMWRITE_JPEG_OPTIMIZE), 0]
        ext = ".jpg"
    else:
        params = _png_params(png_level, PNG_COLOUR_FILTER)
        ext = ".png"
    ok, buf = cv2.imencode(ext, np.ascontiguousarray(img), params)
    if not ok:
        raise ImageError(f"cv2 could not encode a {encoding} image of shape {a.shape} as {fmt}")
    return f"{encoding}; {fmt} compressed {target}", bytes(np.asarray(buf).tobytes())


def encode_compressed_depth(
    depth_m: NDArray[Any],
    *,
    encoding: str = "16UC1",
    method: str = "png",
    depth_max_m: float = 10.0,
    depth_quantization: float = 100.0,
    png_level: int = PNG_LEVEL_DEFAULT,
) -> tuple[str, bytes]:
    """Depth in metres (0 = invalid) -> (format, data) as compressed_depth_image_transport.

    `16UC1`: millimetres, values beyond `depth_max_m` -> 0. `32FC1`: inverse depth quantised
    with depthQuantA = q (q + 1), depthQuantB = 1 - A / depth_max (q = `depth_quantization`).
    """
    method = str(method)
    if encoding not in DEPTH_ENCODINGS:
        raise ImageError(f"compressedDepth takes 16UC1 or 32FC1, got {encoding!r}")
    if method not in ("png", "rvl"):
        raise ImageError(f"compressedDepth method must be png or rvl, got {method!r}")
    _check_shape(depth_m, encoding)
    d = np.asarray(depth_m)
    d = d.reshape(d.shape[0], d.shape[1])
    quant_a = quant_b = 0.0
    if encoding == "16UC1":
        mm = d if d.dtype == np.uint16 else _mm_from_m(d)
        inv = mm.copy()
        inv[inv > np.uint16(min(65535, round(depth_max_m * 1000.0)))] = 0
    else:
        z0 = np.float32(depth_quantization)
        qa = np.float32(z0 * (z0 + np.float32(1.0)))
        qb = np.float32(np.float32(1.0) - qa / np.float32(depth_max_m))
        f = d.astype(np.float32)
        ok = np.isfinite(f) & (f > 0) & (f < np.float32(depth_max_m))
        invf = np.zeros(f.shape, dtype=np.float32)
        invf[ok] = qa / f[ok] + qb
        inv = np.clip(np.trunc(invf), 0, 65535).astype(np.uint16)
        quant_a, quant_b = float(qa), float(qb)
    header = struct.pack("<iff", 0, quant_a, quant_b)
    if method == "rvl":
        payload = struct.pack("<II", inv.shape[1], inv.shape[0]) + rvl_encode(inv)
    else:
        ok_enc, buf = cv2.imencode(
            ".png", np.ascontiguousarray(inv), _png_params(png_level, PNG_DEPTH_FILTER)
        )
        if not ok_enc:
            raise ImageError(f"cv2 could not encode a {inv.shape} depth image as png")
        payload = bytes(np.asarray(buf).tobytes())
    return f"{encoding}; compressedDepth {method}", header + payload
