"""Image / CompressedImage codecs: hand-built messages with known bytes, round trips, errors."""

from __future__ import annotations

import struct
from types import SimpleNamespace
from typing import Any

import cv2
import numpy as np
import pytest

from dvnfc_cli.errors import ImageError
from dvnfc_cli.io import images


def _img(h: int, w: int, enc: str, step: int, data: bytes, big: int = 0) -> SimpleNamespace:
    return SimpleNamespace(height=h, width=w, encoding=enc, is_bigendian=big, step=step, data=data)


def _cmp(fmt: str, data: bytes) -> SimpleNamespace:
    return SimpleNamespace(format=fmt, data=data)


RNG = np.random.default_rng(7)


def _sample(enc: str, h: int = 5, w: int = 7) -> np.ndarray[Any, Any]:
    if enc in ("rgb8", "bgr8"):
        return RNG.integers(0, 256, (h, w, 3), dtype=np.uint8)
    if enc in ("rgba8", "bgra8"):
        return RNG.integers(0, 256, (h, w, 4), dtype=np.uint8)
    if enc == "mono8":
        return RNG.integers(0, 256, (h, w), dtype=np.uint8)
    if enc == "mono16":
        return RNG.integers(0, 65536, (h, w), dtype=np.uint16)
    if enc == "16UC1":
        return RNG.integers(0, 65536, (h, w), dtype=np.uint16)
    return RNG.uniform(0.1, 40.0, (h, w)).astype(np.float32)


# ---------------------------------------------------------------- raw Image: known bytes


def test_rgb8_with_row_padding_ignores_padding_bytes() -> None:
    # 2x2 rgb8, step 8 (2 padding bytes per row filled with 0xEE)
    data = bytes([1, 2, 3, 4, 5, 6, 0xEE, 0xEE, 7, 8, 9, 10, 11, 12, 0xEE, 0xEE])
    arr, enc = images.decode_image_msg(_img(2, 2, "rgb8", 8, data))
    assert enc == "rgb8"
    assert arr.dtype == np.uint8 and arr.shape == (2, 2, 3)
    assert arr.tolist() == [[[1, 2, 3], [4, 5, 6]], [[7, 8, 9], [10, 11, 12]]]
    assert arr.flags.writeable and arr.flags.c_contiguous


@pytest.mark.parametrize(("big", "expected"), [(0, [0x0201, 0x0403]), (1, [0x0102, 0x0304])])
def test_mono16_byte_order(big: int, expected: list[int]) -> None:
    arr, enc = images.decode_image_msg(_img(1, 2, "mono16", 4, b"\x01\x02\x03\x04", big))
    assert enc == "mono16" and arr.dtype == np.uint16
    assert arr.reshape(-1).tolist() == expected


@pytest.mark.parametrize("big", [0, 1])
def test_16uc1_mm_to_float_metres_zero_invalid_and_byte_order(big: int) -> None:
    mm = [0, 1234, 65535]
    data = struct.pack((">" if big else "<") + "3H", *mm) + b"\x00\x00"  # step padded to 8
    arr, enc = images.decode_image_msg(_img(1, 3, "16UC1", 8, data, big))
    assert enc == "16UC1" and arr.dtype == np.float32 and arr.shape == (1, 3)
    assert arr[0, 0] == 0.0
    assert arr[0, 1] == np.float32(1.234)
    assert arr[0, 2] == np.float32(65.535)


@pytest.mark.parametrize("big", [0, 1])
def test_32fc1_metres_and_invalid_values_become_zero(big: int) -> None:
    vals = [2.5, float("nan"), float("inf"), -1.0]
    data = struct.pack((">" if big else "<") + "4f", *vals)
    arr, enc = images.decode_image_msg(_img(2, 2, "32FC1", 8, data, big))
    assert enc == "32FC1" and arr.dtype == np.float32
    assert arr.tolist() == [[2.5, 0.0], [0.0, 0.0]]


def test_bgra8_and_mono8_shapes() -> None:
    arr, _ = images.decode_image_msg(_img(1, 1, "bgra8", 4, bytes([9, 8, 7, 6])))
    assert arr.shape == (1, 1, 4) and arr.reshape(-1).tolist() == [9, 8, 7, 6]
    arr, _ = images.decode_image_msg(_img(2, 1, "mono8", 3, bytes([5, 0, 0, 6, 0, 0])))
    assert arr.shape == (2, 1) and arr.reshape(-1).tolist() == [5, 6]


def test_decoder_accepts_numpy_and_list_data() -> None:
    a, _ = images.decode_image_msg(_img(1, 2, "mono8", 2, np.array([3, 4], dtype=np.uint8)))  # type: ignore[arg-type]
    b, _ = images.decode_image_msg(_img(1, 2, "mono8", 2, [3, 4]))  # type: ignore[arg-type]
    assert a.tolist() == b.tolist() == [[3, 4]]


# ---------------------------------------------------------------- raw Image: round trips


@pytest.mark.parametrize("enc", sorted(images.SUPPORTED_ENCODINGS))
@pytest.mark.parametrize("big", [False, True])
def test_encode_decode_round_trip_every_encoding(enc: str, big: bool) -> None:
    src = _sample(enc)
    f = images.encode_image(src, enc, is_bigendian=big)
    bpp = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1, "mono16": 2, "16UC1": 2, "32FC1": 4}[enc]
    assert f.step == src.shape[1] * bpp and f.data.size == f.height * f.step
    assert f.is_bigendian == (1 if big and bpp in (2, 4) and enc not in ("rgba8", "bgra8") else 0)
    out, enc_out = images.decode_image_msg(f)
    assert enc_out == enc
    if enc == "16UC1":
        np.testing.assert_array_equal(out, src.astype(np.float32) / np.float32(1000.0))
        # metres -> mm again is exact: 16UC1 survives a decode/encode cycle bit for bit
        again = images.encode_image(out, "16UC1", is_bigendian=big)
        np.testing.assert_array_equal(again.data, f.data)
    else:
        np.testing.assert_array_equal(out, src)
        assert out.dtype == src.dtype


def test_16uc1_from_metres_rounds_to_mm_and_marks_invalid() -> None:
    depth = np.array([[1.2344, 1.2346, 0.0, -3.0, np.nan, 70.0]], dtype=np.float64)
    f = images.encode_image(depth, "16UC1")
    assert np.frombuffer(f.data.tobytes(), "<u2").tolist() == [1234, 1235, 0, 0, 0, 0]


def test_encode_rejects_wrong_shape_and_dtype() -> None:
    with pytest.raises(ImageError, match=r"rgb8 image must be H x W x 3"):
        images.encode_image(np.zeros((4, 4), np.uint8), "rgb8")
    with pytest.raises(ImageError, match=r"must be uint8"):
        images.encode_image(np.zeros((4, 4, 3), np.float32), "rgb8")
    with pytest.raises(ImageError, match=r"uint16 millimetres or float metres"):
        images.encode_image(np.zeros((4, 4), np.int32), "16UC1")
    with pytest.raises(ImageError, match=r"unsupported image encoding 'yuv422'"):
        images.encode_image(np.zeros((4, 4), np.uint8), "yuv422")


# ---------------------------------------------------------------- raw Image: malformed


@pytest.mark.parametrize(
    ("msg", "parts"),
    [
        (_img(2, 2, "rgb8", 6, bytes(11)), ["rgb8", "11 bytes", "height*step = 12"]),
        (_img(2, 2, "rgb8", 5, bytes(12)), ["step 5", "smaller", "= 6"]),
        (_img(2, 2, "yuv420", 4, bytes(8)), ["unsupported image encoding 'yuv420'", "yuv422"]),
        (_img(3, 2, "yuv422", 4, bytes(11)), ["yuv422", "11 bytes", "height*step = 12"]),
        (_img(2, 3, "yuv422", 6, bytes(12)), ["yuv422 image width 3 is odd"]),
        (_img(0, 2, "mono8", 2, b""), ["empty mono8 image"]),
        (_img(1, 2, "32FC1", 8, bytes(7)), ["7 bytes", "= 8"]),
    ],
)
def test_malformed_image_raises_image_error_naming_the_problem(
    msg: SimpleNamespace, parts: list[str]
) -> None:
    with pytest.raises(ImageError) as info:
        images.decode_image_msg(msg)
    for part in parts:
        assert part in str(info.value)
    assert "\n" not in str(info.value)


# ---------------------------------------------------------------- CompressedImage: colour


@pytest.mark.parametrize("enc", ["rgb8", "bgr8", "rgba8", "bgra8", "mono8", "mono16"])
def test_png_round_trip_is_exact_and_deterministic(enc: str) -> None:
    src = _sample(enc, 12, 16)
    fmt, data = images.encode_compressed(src, "png", encoding=enc)
    assert fmt.startswith(f"{enc}; png compressed ")
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert images.encode_compressed(src, "png", encoding=enc) == (fmt, data)
    out, enc_out = images.decode_compressed_msg(_cmp(fmt, data))
    assert enc_out == enc
    np.testing.assert_array_equal(out, src)


def _smooth_rgb(h: int = 32, w: int = 48) -> np.ndarray[Any, Any]:
    yy, xx = np.mgrid[0:h, 0:w]
    return np.stack([xx * 255 // (w - 1), yy * 255 // (h - 1), np.full_like(xx, 60)], axis=-1).astype(
        np.uint8
    )


@pytest.mark.parametrize("enc", ["rgb8", "bgr8", "mono8"])
def test_jpeg_round_trip_close_and_deterministic(enc: str) -> None:
    rgb = _smooth_rgb()
    src = rgb if enc == "rgb8" else rgb[:, :, ::-1].copy() if enc == "bgr8" else rgb[:, :, 0].copy()
    fmt, data = images.encode_compressed(src, "jpeg", encoding=enc, quality=95)
    assert data[:2] == b"\xff\xd8"
    assert images.encode_compressed(src, "jpeg", encoding=enc, quality=95)[1] == data
    out, enc_out = images.decode_compressed_msg(_cmp(fmt, data))
    assert enc_out == enc and out.shape == src.shape
    assert float(np.abs(out.astype(float) - src.astype(float)).mean()) < 2.0


def test_plain_format_decodes_in_opencv_order_and_original_encoding_is_restored() -> None:
    red_rgb = np.zeros((8, 8, 3), np.uint8)
    red_rgb[:, :, 0] = 255
    ok, buf = cv2.imencode(".png", red_rgb[:, :, ::-1])  # what a ROS node encodes: bgr
    assert ok
    out, enc = images.decode_compressed_msg(_cmp("png", buf.tobytes()))
    assert enc == "bgr8" and out[0, 0].tolist() == [0, 0, 255]
    out, enc = images.decode_compressed_msg(_cmp("rgb8; png compressed bgr8", buf.tobytes()))
    assert enc == "rgb8" and out[0, 0].tolist() == [255, 0, 0]
    out, enc = images.decode_compressed_msg(_cmp("mono8; png compressed bgr8", buf.tobytes()))
    assert enc == "mono8" and out.shape == (8, 8) and out[0, 0] == 76  # 0.299 * 255


@pytest.mark.parametrize(
    ("fmt", "data", "parts"),
    [
        ("png", b"not an image at all", ["cannot decode", "png"]),
        ("jpeg", b"", ["data is empty"]),
        (
            "yuv422; png compressed yuv422",
            b"\x89PNG\r\n\x1a\n",
            ["unsupported compressed image encoding 'yuv422'"],
        ),
        ("16UC1; compressedDepth png", b"\x00" * 10, ["10 bytes", "12-byte header"]),
        ("16UC1; compressedDepth png", b"\x00" * 12 + b"junkjunk", ["cannot decode", "compressedDepth"]),
        ("8UC3; compressedDepth png", b"\x00" * 20, ["16UC1 or 32FC1"]),
        ("16UC1; compressedDepth zzz", b"\x00" * 20, ["unsupported compressedDepth method"]),
    ],
)
def test_undecodable_compressed_raises_image_error(fmt: str, data: bytes, parts: list[str]) -> None:
    with pytest.raises(ImageError) as info:
        images.decode_compressed_msg(_cmp(fmt, data))
    for part in parts:
        assert part in str(info.value)


# ---------------------------------------------------------------- compressedDepth


def _png16(a: np.ndarray[Any, Any]) -> bytes:
    ok, buf = cv2.imencode(".png", a.astype(np.uint16))
    assert ok
    return bytes(buf.tobytes())


def test_compressed_depth_16uc1_png_hand_built_with_header() -> None:
    mm = np.array([[0, 500, 1234], [4000, 65535, 7]], dtype=np.uint16)
    data = struct.pack("<iff", 0, 0.0, 0.0) + _png16(mm)
    out, enc = images.decode_compressed_msg(_cmp("16UC1; compressedDepth png", data))
    assert enc == "16UC1" and out.dtype == np.float32
    np.testing.assert_array_equal(out, mm.astype(np.float32) / np.float32(1000.0))
    # the header-less form of very old compressed_depth_image_transport
    out2, _ = images.decode_compressed_msg(_cmp("16UC1; compressedDepth", _png16(mm)))
    np.testing.assert_array_equal(out2, out)


def test_compressed_depth_32fc1_uses_the_quantisation_params_of_its_header() -> None:
    # compressed_depth_image_transport: A = q (q + 1), B = 1 - A / depth_max;
    # inv = (ushort)(A / d + B) for d < depth_max else 0; decode d = A / (inv - B), 0 -> invalid
    q, dmax = 50.0, 20.0
    A = np.float32(q * (q + 1.0))
    B = np.float32(1.0 - A / np.float32(dmax))
    depth = np.array([[0.7, 3.3, 12.0], [19.5, 25.0, 1.0]], dtype=np.float32)
    inv = np.where(depth < dmax, np.trunc(A / depth + B), 0).astype(np.uint16)
    data = struct.pack("<iff", 0, float(A), float(B)) + _png16(inv)
    out, enc = images.decode_compressed_msg(_cmp("32FC1; compressedDepth png", data))
    assert enc == "32FC1" and out.dtype == np.float32
    expected = np.where(inv > 0, A / (inv.astype(np.float32) - B), 0.0)
    np.testing.assert_allclose(out, expected, rtol=1e-6)
    assert out[1, 1] == 0.0  # beyond depth_max: invalid
    valid = inv > 0
    step = depth**2 / A  # one quantisation step of inverse depth, in metres
    assert np.all(np.abs(out - depth)[valid] <= 1.01 * step[valid] + 1e-6)


@pytest.mark.parametrize("method", ["png", "rvl"])
@pytest.mark.parametrize("enc", ["16UC1", "32FC1"])
def test_encode_compressed_depth_round_trip(method: str, enc: str) -> None:
    depth = RNG.uniform(0.3, 9.5, (9, 11)).astype(np.float32)
    depth[0, :3] = 0.0
    fmt, data = images.encode_compressed_depth(depth, encoding=enc, method=method, depth_max_m=10.0)
    assert fmt == f"{enc}; compressedDepth {method}"
    assert struct.unpack_from("<i", data, 0)[0] == 0  # INV_DEPTH
    out, enc_out = images.decode_compressed_msg(_cmp(fmt, data))
    assert enc_out == enc and out.shape == depth.shape
    assert np.all(out[0, :3] == 0.0)
    tol = 0.0005 + 1e-6 if enc == "16UC1" else float((depth**2).max()) / (100.0 * 101.0) * 1.01
    assert float(np.abs(out - depth).max()) <= tol


def test_rvl_matches_a_hand_computed_stream() -> None:
    # [0, 0, 5]: VLE(zeros=2) -> 0x2, VLE(nonzeros=1) -> 0x1, zigzag(5)=10 -> 0xA (2|8), 0x1;
    # nibbles 2 1 A 1 packed from the top of a little-endian 32-bit word: 0x21A10000
    data = images.rvl_encode(np.array([0, 0, 5], dtype=np.uint16))
    assert data == struct.pack("<I", 0x21A10000)
    assert images.rvl_decode(data, 3).tolist() == [0, 0, 5]


def test_rvl_round_trip_with_runs_and_negative_deltas() -> None:
    px = RNG.integers(0, 65536, 500).astype(np.uint16)
    px[RNG.random(500) < 0.4] = 0
    px[:17] = 0
    px[-9:] = 0
    assert images.rvl_decode(images.rvl_encode(px), px.size).tolist() == px.tolist()


def test_rvl_truncated_stream_raises() -> None:
    px = RNG.integers(1, 65536, 64).astype(np.uint16)
    data = images.rvl_encode(px)
    with pytest.raises(ImageError, match=r"rvl data ends after"):
        images.rvl_decode(data[: len(data) // 2], px.size)


@pytest.mark.parametrize(
    "encoding",
    [
        "yuv422",
        "uyvy",
        "yuv422_yuy2",
        "yuyv",
        "bayer_rggb8",
        "bayer_bggr8",
        "bayer_gbrg8",
        "bayer_grbg8",
        "rgb16",
        "bgr16",
        "8UC3",
        "8UC1",
    ],
)
def test_camera_encodings_decode_to_bgr8(encoding: str) -> None:
    """USB (YUV 4:2:2), machine-vision (Bayer) and 16-bit cameras: read as bgr8 (they were
    'unsupported', every frame a warning and no detection)."""
    h, w = 8, 12
    bgr = np.zeros((h, w, 3), np.uint8)
    bgr[:] = (0, 100, 255)  # the uniform's orange (BGR)
    if encoding in ("yuv422", "uyvy"):
        data, step = cv2.cvtColor(bgr, cv2.COLOR_BGR2YUV_UYVY).tobytes(), 2 * w
    elif encoding in ("yuv422_yuy2", "yuyv"):
        data, step = cv2.cvtColor(bgr, cv2.COLOR_BGR2YUV_YUY2).tobytes(), 2 * w
    elif encoding.startswith("bayer_"):
        order = encoding[6:10]  # e.g. rggb: the 2x2 tile's colours, row by row
        channel = {"r": 2, "g": 1, "b": 0}
        mosaic = np.zeros((h, w), np.uint8)
        for k, c in enumerate(order):
            dy, dx = divmod(k, 2)
            mosaic[dy::2, dx::2] = bgr[dy::2, dx::2, channel[c]]
        data, step = mosaic.tobytes(), w
    elif encoding in ("rgb16", "bgr16"):
        px = bgr[:, :, ::-1] if encoding == "rgb16" else bgr
        data, step = (px.astype(np.uint16) * 257).astype("<u2").tobytes(), 6 * w
    elif encoding == "8UC3":
        data, step = bgr.tobytes(), 3 * w
    else:
        bgr[:] = 77
        data, step = bgr[:, :, 0].tobytes(), w
    array, got = images.decode_image_msg(_img(h, w, encoding, step, data))
    assert got == "bgr8" and array.shape == (h, w, 3) and array.dtype == np.uint8
    centre = array[2 : h - 2, 2 : w - 2].reshape(-1, 3).astype(int)  # demosaicing edges aside
    assert np.abs(centre - bgr[0, 0].astype(int)).max() <= 3, (encoding, centre[0])
