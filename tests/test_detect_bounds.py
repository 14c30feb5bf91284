"""`dvnfc detect` input robustness: bounded morphology sizes (checked before any input is read,
the detector built only when there is an image), and quiet image decoding (libpng / libjpeg
messages become part of dvnfc's one error or warning line, never raw lines on stderr)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from dvnfc_cli.commands import detect as detect_mod
from dvnfc_cli.commands.detect import blob_result, detect_images
from dvnfc_cli.config import DetectorConfig
from dvnfc_cli.core.detector import MAX_MORPH_PX, PROFILES, Detector
from dvnfc_cli.errors import ImageError, InputError
from dvnfc_cli.io import images

ORANGE_BGR = (0, 100, 255)


def _worker_image() -> np.ndarray:
    img = np.full((240, 320, 3), 110, np.uint8)
    img[60:160, 140:171] = ORANGE_BGR
    return img


def _png(tmp_path: Path) -> Path:
    path = tmp_path / "worker.png"
    assert cv2.imwrite(str(path), _worker_image())
    return path


def _cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "dvnfc_cli.cli", "detect", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
        env={**os.environ, "MUJOCO_GL": "egl"},
    )


def _one_error_line(proc: subprocess.CompletedProcess[str]) -> str:
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    return lines[0]


# -- morphology bounds ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "option, value",
    [
        ("--close-px", "1000000000"),  # was numpy _ArrayMemoryError, exit 1
        ("--close-px", "99999999999999999999"),  # was ValueError: Maximum allowed dimension exceeded
        ("--open-px", "30000"),  # was 1.8 GB of kernels
        ("--open-px", str(MAX_MORPH_PX + 1)),
        ("--close-px", "-1"),
    ],
)
def test_out_of_range_kernel_options_exit_2_naming_the_option(
    tmp_path: Path, option: str, value: str
) -> None:
    start = time.perf_counter()
    line = _one_error_line(_cli(str(_png(tmp_path)), option, value))
    assert time.perf_counter() - start < 60
    assert line.startswith(f"dvnfc: error: {option}: ")
    assert f"[0, {MAX_MORPH_PX}]" in line and value in line


def test_the_bound_itself_is_accepted(tmp_path: Path) -> None:
    report = detect_images([_png(tmp_path)], open_px=MAX_MORPH_PX, close_px=MAX_MORPH_PX)
    assert report.errors == [] and len(report.results) == 1


def test_options_are_checked_before_the_inputs_and_the_detector_is_built_only_for_images(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    missing = tmp_path / "missing.png"
    with pytest.raises(InputError, match=r"^--close-px: must be in \[0, 255\]"):
        detect_images([missing], close_px=10**9)

    def no_detector(*_a: object, **_k: object) -> None:
        raise AssertionError("the detector must not be built without an image")

    monkeypatch.setattr(detect_mod, "Detector", no_detector)
    report = detect_images([missing], close_px=MAX_MORPH_PX)
    assert report.errors == [f"{missing}: no such file or directory"]
    assert report.results == [{**blob_result(str(missing), None), "error": report.errors[0]}]


def test_the_detector_bounds_configured_sizes_for_every_caller() -> None:
    for name in ("open_px", "close_px"):
        with pytest.raises(InputError, match=rf"^detector\.{name}: must be in \[0, 255\] px"):
            Detector(PROFILES["orange"], DetectorConfig(**{name: MAX_MORPH_PX + 1}))
    with pytest.raises(InputError, match=r"^detector\.close_px: must be >= 0"):
        Detector(PROFILES["orange"], DetectorConfig(close_px=-1))


def test_scaled_kernels_of_a_large_frame_may_exceed_the_bound() -> None:
    """The bound is on the configured size; the copy scaled for a larger frame grows with it."""
    det = Detector(PROFILES["orange"], DetectorConfig(close_px=MAX_MORPH_PX, min_area_px=0))
    img = np.full((480, 640, 3), 110, np.uint8)
    img[100:300, 200:300] = ORANGE_BGR
    assert det.find_blob(img, "bgr8") is not None  # no InputError for the scaled copy
    assert [c.close_px for c in det._scaled] == [2 * MAX_MORPH_PX + 1]  # 255 px at 240 rows, 511 at 480


def test_a_missing_file_is_reported_at_once(tmp_path: Path) -> None:
    start = time.perf_counter()
    line = _one_error_line(_cli(str(tmp_path / "nope.png"), "--close-px", str(MAX_MORPH_PX)))
    assert time.perf_counter() - start < 60
    assert line == f"dvnfc: error: {tmp_path / 'nope.png'}: no such file or directory"


# -- quiet decoding ------------------------------------------------------------------------------


def _truncated_png(tmp_path: Path) -> Path:
    rng = np.random.default_rng(0)
    ok, buf = cv2.imencode(".png", rng.integers(0, 256, (240, 320, 3), dtype=np.uint8))
    assert ok
    path = tmp_path / "trunc.png"
    path.write_bytes(buf.tobytes()[: buf.size // 2])
    return path


def _damaged_jpeg(tmp_path: Path) -> Path:
    """The first half of a JPEG and an end marker: libjpeg decodes it with a warning."""
    ok, buf = cv2.imencode(".jpg", _worker_image())
    assert ok
    data = buf.tobytes()
    path = tmp_path / "damaged.jpg"
    path.write_bytes(data[: len(data) // 2] + b"\xff\xd9")
    return path


def test_a_truncated_png_gives_one_line_with_the_decoder_message(tmp_path: Path) -> None:
    path = _truncated_png(tmp_path)
    line = _one_error_line(_cli(str(path)))
    assert line.startswith(f"dvnfc: error: {path}: cannot decode image (libpng error: ")
    assert "PNG input buffer is incomplete" in line


def test_a_damaged_jpeg_that_decodes_gives_one_warning_line(tmp_path: Path) -> None:
    path = _damaged_jpeg(tmp_path)
    proc = _cli(str(path), "--json")
    assert proc.returncode == 0, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith(
        f"dvnfc: warning: {path}: decoded, but the decoder reported: Corrupt JPEG data"
    )
    report = detect_images([path], on_warning=None)
    assert len(report.results) == 1 and report.errors == []
    assert len(report.warnings) == 1 and "Corrupt JPEG data" in report.warnings[0]
    # the JSON result carries it too (what was found may be the damage's)
    (result,) = json.loads(proc.stdout)
    assert result["warning"] == report.warnings[0] == lines[0].removeprefix("dvnfc: warning: ")
    good = tmp_path / "good.png"
    cv2.imwrite(str(good), np.full((40, 40, 3), 90, np.uint8))
    assert "warning" not in detect_images([good, path], on_warning=None).results[0]


def test_library_decode_errors_and_warnings_carry_the_decoder_message(
    tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    data = np.frombuffer(_truncated_png(tmp_path).read_bytes(), np.uint8)
    with pytest.raises(ImageError, match=r"^cannot decode frame data \(\d+ bytes\): libpng error: PNG input"):
        images.imdecode(data, "frame")
    got: list[str] = []
    jpeg = np.frombuffer(_damaged_jpeg(tmp_path).read_bytes(), np.uint8)
    img = images.imdecode(jpeg, "frame", cv2.IMREAD_COLOR, on_warning=got.append)
    assert img.shape == (240, 320, 3)
    assert len(got) == 1 and got[0].startswith("frame: decoder warning: Corrupt JPEG data")
    assert capfd.readouterr().err == ""  # nothing raw on the real stderr


def _fd2_identity() -> tuple[int, int]:
    st = os.fstat(2)
    return st.st_dev, st.st_ino


def test_fd2_is_restored_and_other_output_passes_through(
    monkeypatch: pytest.MonkeyPatch, capfd: pytest.CaptureFixture[str]
) -> None:
    before = _fd2_identity()

    def noisy(_data: object, _flags: int) -> None:
        os.write(2, b"libpng error: fake\nsome other thread's line\n")
        return None

    monkeypatch.setattr(images.cv2, "imdecode", noisy)
    img, diag = images.imdecode_quiet(np.zeros(4, np.uint8))
    assert img is None and diag == "libpng error: fake"
    assert _fd2_identity() == before
    assert capfd.readouterr().err == "some other thread's line\n"

    def line_end_only(_data: object, _flags: int) -> None:  # another thread's print() ends its line
        os.write(2, b"\n")
        return None

    os.write(2, b"a line whose end comes during the decode")
    monkeypatch.setattr(images.cv2, "imdecode", line_end_only)
    images.imdecode_quiet(np.zeros(4, np.uint8))
    os.write(2, b"the next line\n")
    assert capfd.readouterr().err == "a line whose end comes during the decode\nthe next line\n"

    def failing(_data: object, _flags: int) -> None:
        os.write(2, b"libpng error: before the exception\n")
        raise cv2.error("boom")

    monkeypatch.setattr(images.cv2, "imdecode", failing)
    with pytest.raises(cv2.error):
        images.imdecode_quiet(np.zeros(4, np.uint8))
    assert _fd2_identity() == before
    os.write(2, b"still the real stderr\n")
    assert capfd.readouterr().err == "still the real stderr\n"


def test_concurrent_decodes_keep_their_own_messages(
    tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    before = _fd2_identity()
    bad = np.frombuffer(_truncated_png(tmp_path).read_bytes(), np.uint8)
    ok, good_buf = cv2.imencode(".png", _worker_image())
    assert ok
    good = np.asarray(good_buf).ravel()
    out: list[tuple[bool, str]] = []
    lock = threading.Lock()

    def work(k: int) -> None:
        for _ in range(20):
            img, diag = images.imdecode_quiet(bad if k % 2 else good, cv2.IMREAD_COLOR)
            with lock:
                out.append((img is None, diag))

    threads = [threading.Thread(target=work, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(out) == 80
    assert sum(1 for failed, _ in out if failed) == 40
    assert all(("PNG input buffer is incomplete" in d) == failed for failed, d in out)
    assert _fd2_identity() == before
    assert capfd.readouterr().err == ""
