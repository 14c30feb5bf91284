"""`dvnfc detect`: the library function over files and directories, profiles, and the CLI."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from dvnfc_cli.cli import app
from dvnfc_cli.commands.detect import DetectReport, detect_images, format_report
from dvnfc_cli.config import DetectorConfig, HsvRange
from dvnfc_cli.core.detector import PROFILES
from dvnfc_cli.errors import InputError
from dvnfc_cli.io.profiles import load_profile

ORANGE_BGR = (0, 100, 255)  # cv2.imwrite takes BGR


def write_worker(path: Path, *, size: tuple[int, int] = (320, 240)) -> tuple[float, float]:
    """A striped orange rectangle on grey; returns its true centroid (stripes included)."""
    w, h = size
    img = np.full((h, w, 3), 110, np.uint8)
    img[60:160, 140:171] = ORANGE_BGR  # 31 x 100 px
    for y in (80, 110, 135):
        img[y : y + 3, 140:171] = (240, 240, 240)
    assert cv2.imwrite(str(path), img)
    return 155.0, 109.5


def write_empty(path: Path) -> None:
    assert cv2.imwrite(str(path), np.full((120, 160, 3), 90, np.uint8))


def test_directory_with_good_corrupt_and_non_image_files(tmp_path: Path) -> None:
    shots = tmp_path / "shots"
    shots.mkdir()
    u, v = write_worker(shots / "b_worker.png")
    (shots / "a_corrupt.png").write_bytes(b"\x89PNG\r\n\x1a\n this is not a png")
    (shots / "notes.txt").write_text("not an image, and not an image name: skipped")
    report = detect_images([shots])
    assert isinstance(report, DetectReport)
    assert [Path(r["file"]).name for r in report.results] == ["a_corrupt.png", "b_worker.png"]
    bad, r = report.results
    # the corrupt one is listed as not found, with its error line
    assert bad["found"] is False and bad["error"] == report.errors[0]
    assert bad["centroid_px"] is None and bad["bbox_px"] is None and bad["area_px"] == 0
    assert set(r) == {"file", "found", "centroid_px", "bbox_px", "area_px"}
    assert r["file"] == str(shots / "b_worker.png") and r["found"] is True
    # read as BGR: the orange is found and its centroid is right
    assert r["centroid_px"] == pytest.approx([u, v], abs=0.05)
    assert r["bbox_px"] == [140, 60, 31, 100]
    assert r["area_px"] == 3100 and isinstance(r["area_px"], int)  # a pixel count
    assert len(report.errors) == 1 and "a_corrupt.png" in report.errors[0]
    json.dumps(report.results)  # the SPEC JSON is plain data


def test_explicit_files_missing_and_empty_directories(tmp_path: Path) -> None:
    write_worker(tmp_path / "w.jpg")
    write_empty(tmp_path / "nothing.bmp")
    (tmp_path / "notes.txt").write_text("hello")
    (tmp_path / "empty").mkdir()
    report = detect_images(
        [
            tmp_path / "w.jpg",
            tmp_path / "nothing.bmp",
            tmp_path / "notes.txt",
            tmp_path / "gone.png",
            tmp_path / "empty",
        ]
    )
    # in input order, the unreadable ones too (with their error line); not the empty directory
    names = [Path(r["file"]).name for r in report.results]
    assert names == ["w.jpg", "nothing.bmp", "notes.txt", "gone.png"]
    assert [r["found"] for r in report.results] == [True, False, False, False]
    assert ["error" in r for r in report.results] == [False, False, True, True]
    missed = report.results[1]
    assert missed["centroid_px"] is None and missed["bbox_px"] is None and missed["area_px"] == 0
    assert len(report.errors) == 3
    assert any("notes.txt" in e and "decode" in e for e in report.errors)
    assert any("gone.png" in e and "no such file" in e for e in report.errors)
    assert any("empty" in e and "no image files" in e for e in report.errors)


def test_directory_expansion_is_sorted_and_by_suffix(tmp_path: Path) -> None:
    for name in ("c.PNG", "a.jpeg", "b.tif"):
        write_worker(tmp_path / name)
    (tmp_path / "z.svg").write_bytes(b"<svg/>")  # not an image suffix OpenCV reads
    write_worker(tmp_path / "._c.PNG")  # hidden (macOS resource forks): skipped
    (tmp_path / "sub").mkdir()
    write_worker(tmp_path / "sub" / "deep.png")  # not recursive
    report = detect_images([tmp_path])
    assert [Path(r["file"]).name for r in report.results] == ["a.jpeg", "b.tif", "c.PNG"]
    assert report.errors == []


def test_annotate_writes_each_image_under_its_name(tmp_path: Path) -> None:
    src = tmp_path / "in"
    src.mkdir()
    u, v = write_worker(src / "w.png")
    write_empty(src / "e.png")
    (src / "bad.png").write_bytes(b"junk")
    other = tmp_path / "other"
    other.mkdir()
    write_worker(other / "w.png")  # same name from another directory: not overwritten
    out = tmp_path / "annotated" / "deep"
    report = detect_images([src, other / "w.png"], annotate_dir=out)
    assert sorted(p.name for p in out.iterdir()) == ["e.png", "w-2.png", "w.png"]
    original = cv2.imread(str(src / "w.png"))
    drawn = cv2.imread(str(out / "w.png"))
    assert drawn.shape == original.shape
    changed = np.any(drawn != original, axis=2)
    assert changed.any()
    # the centroid marker is drawn at the centroid, the contour (green) or the box (yellow) on the outline
    assert tuple(drawn[round(v), round(u)]) == (255, 0, 255)  # the magenta centroid cross (BGR)
    assert tuple(drawn[60, 150]) in ((0, 255, 0), (0, 255, 255))
    assert not changed[5:50, 5:120].any()  # far from the blob nothing is touched
    assert len(report.errors) == 1 and "bad.png" in report.errors[0]


def test_min_area_and_profile_options(tmp_path: Path) -> None:
    write_worker(tmp_path / "w.png")
    assert detect_images([tmp_path], min_area_px=3101).results[0]["found"] is False
    assert detect_images([tmp_path], min_area_px=3100).results[0]["found"] is True
    assert detect_images([tmp_path], profile="blue").results[0]["found"] is False
    with pytest.raises(InputError, match="unknown profile"):
        detect_images([tmp_path], profile="purple")


def test_format_report(tmp_path: Path) -> None:
    write_worker(tmp_path / "w.png")
    write_empty(tmp_path / "e.png")
    (tmp_path / "x.png").write_bytes(b"junk")
    text = format_report(detect_images([tmp_path]))
    lines = text.splitlines()
    assert lines[0].split()[:2] == ["file", "found"]
    assert any("w.png" in ln and "yes" in ln and "155.0" in ln and "109.5" in ln for ln in lines)
    assert any("e.png" in ln and " no " in ln for ln in lines)
    assert lines[-1] == "2 image(s), 1 with a blob, 1 error(s)"


def test_load_profile_builtin_and_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    assert load_profile("orange") == PROFILES["orange"]
    assert load_profile("Gray") == PROFILES["gray"]
    monkeypatch.chdir(tmp_path)
    Path("vest.yaml").write_text(
        "name: red_vest\nranges:\n  - {h: [170, 8], s: [120, 255], v: [80, 255]}\n"
        "  - {h: [9, 20], s: [160, 255], v: [100, 255]}\n"
    )
    assert load_profile("vest.yaml") == (
        HsvRange(170, 8, 120, 255, 80, 255),
        HsvRange(9, 20, 160, 255, 100, 255),
    )
    assert load_profile(tmp_path / "vest.yaml") == load_profile("vest.yaml")


@pytest.mark.parametrize(
    "text, message",
    [
        (
            "ranges:\n  - {h: [0, 180], s: [0, 255], v: [0, 255]}\n",
            "ranges[0].h: expected two integers in [0, 180)",
        ),
        (
            "ranges:\n  - {h: [0, 10], s: [0, 256], v: [0, 255]}\n",
            "ranges[0].s: expected two integers in [0, 255]",
        ),
        ("ranges:\n  - {h: [0, 10], s: [0, 255], v: [0]}\n", "ranges[0].v: expected two integers"),
        ("ranges:\n  - {h: [0, 10], s: [0, 255], v: [1.5, 255]}\n", "ranges[0].v: expected two integers"),
        ("ranges:\n  - {h: [true, 10], s: [0, 255], v: [0, 255]}\n", "ranges[0].h: expected two integers"),
        ("ranges:\n  - {h: [0, 10], s: [200, 100], v: [0, 255]}\n", "ranges[0].s: lower bound 200"),
        (
            "ranges:\n  - {h: [0, 10], s: [0, 255], v: [0, 255]}\n  - {h: [5, 9], s: [0, 255]}\n",
            "ranges[1].v: missing",
        ),
        ("ranges:\n  - {h: [0, 10], s: [0, 255], v: [0, 255], x: 1}\n", "ranges[0].x: unknown key"),
        ("ranges: []\n", "ranges: expected a non-empty list"),
        ("colours: []\n", "colours: unknown key"),
        ("- 1\n- 2\n", "expected a mapping"),
        ("ranges: [\n", "not valid YAML at line"),
    ],
)
def test_load_profile_errors_name_file_and_field(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, text: str, message: str
) -> None:
    monkeypatch.chdir(tmp_path)
    Path("custom.yaml").write_text(text)
    with pytest.raises(InputError) as info:
        load_profile("custom.yaml")
    assert str(info.value).startswith("profile custom.yaml: ")
    assert message in str(info.value)
    assert "\n" not in str(info.value)


def test_load_profile_missing(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"profile .*nope\.yaml: no such file"):
        load_profile(str(tmp_path / "nope.yaml"))
    with pytest.raises(InputError, match="unknown profile 'purple'"):
        load_profile("purple")


def test_cli_detect_json_and_exit_codes(tmp_path: Path) -> None:
    u, v = write_worker(tmp_path / "w.png")
    runner = CliRunner()
    ok = runner.invoke(app, ["detect", str(tmp_path / "w.png"), "--json"])
    assert ok.exit_code == 0, ok.output
    doc = json.loads(ok.stdout)
    assert isinstance(doc, list) and doc[0]["found"] is True
    assert doc[0]["centroid_px"] == pytest.approx([u, v], abs=0.05)
    (tmp_path / "bad.png").write_bytes(b"junk")
    bad = runner.invoke(app, ["detect", str(tmp_path), "--json"])
    assert bad.exit_code == 2
    listed = json.loads(bad.stdout)  # the good image is still reported, the bad one as an error
    assert [(Path(o["file"]).name, o["found"], "error" in o) for o in listed] == [
        ("bad.png", False, True),
        ("w.png", True, False),
    ]
    assert "bad.png" in bad.stderr
    missing_profile = runner.invoke(app, ["detect", str(tmp_path), "--profile", "nope.yaml"])
    assert missing_profile.exit_code == 2
    assert "nope.yaml" in missing_profile.stderr and "Traceback" not in missing_profile.output


def test_corrupt_image_gives_exactly_one_stderr_line(tmp_path: Path) -> None:
    """OpenCV's own decoder diagnostics (written to fd 2, past CliRunner) stay quiet: the user
    sees the one line naming the file, and exit 2."""
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"\x89PNG\r\n\x1a\nnot really a png")
    proc = subprocess.run(
        [sys.executable, "-m", "dvnfc_cli.cli", "detect", str(bad)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert str(bad) in lines[0] and "cannot decode" in lines[0]


def test_pixel_sizes_scale_with_the_image_short_side() -> None:
    from dvnfc_cli.core.detector import scaled_config as scaled_detector_config

    base = DetectorConfig()  # 3 / 7 px, 20 px^2, stated for 320x240 frames
    assert scaled_detector_config(base, 240, 320) == base
    assert scaled_detector_config(base, 120, 160) == base  # never below the stated sizes
    # s = 2: the closing by s to the nearest odd size, the smallest blob by s, the speckle
    # opening as it is (speckle is per pixel)
    big = scaled_detector_config(base, 480, 640)
    assert (big.open_px, big.close_px, big.min_area_px) == (3, 15, 40)
    assert big.reference_short_side_px is None  # stated for this size now
    photo = scaled_detector_config(base, 3000, 4000)  # s = 12.5
    assert (photo.open_px, photo.close_px, photo.min_area_px) == (3, 87, 250)
    fixed = DetectorConfig(reference_short_side_px=None)
    assert scaled_detector_config(fixed, 3000, 4000) is fixed


def test_a_small_striped_worker_in_a_12_megapixel_photo_is_found_whole(tmp_path: Path) -> None:
    """A worker 162 px tall in a 4000x3000 photo (5% of its height): the bands between his
    stripes are 17-32 px and his legs 22 px wide. The speckle opening (3 px, not scaled) keeps
    them (scaled by s it would be 37 px and erase him), the closing bridges the stripes and
    the gap between the legs: one blob, torso and legs."""
    img = np.full((3000, 4000, 3), (40, 130, 60), np.uint8)  # grass green (BGR)
    x, y = 2400, 1700
    img[y : y + 72, x : x + 56] = ORANGE_BGR  # torso
    for yy in (y + 32, y + 54):
        img[yy : yy + 6, x : x + 56] = (245, 245, 245)  # reflective stripes
    img[y + 72 : y + 162, x + 7 : x + 29] = ORANGE_BGR  # legs
    img[y + 72 : y + 162, x + 34 : x + 56] = ORANGE_BGR
    path = tmp_path / "worker_far.png"
    assert cv2.imwrite(str(path), img)
    found = detect_images([path]).results[0]
    assert found["found"] is True
    assert found["bbox_px"] == [x, y, 56, 162]
    orange = (img == np.array(ORANGE_BGR, np.uint8)).all(axis=2)
    vs, us = np.nonzero(orange)
    assert found["centroid_px"][0] == pytest.approx(us.mean(), abs=2.0)
    assert found["centroid_px"][1] == pytest.approx(vs.mean(), abs=3.0)
    assert detect_images([path], open_px=37, close_px=87, min_area_px=3125).results[0]["found"] is False


def test_a_worker_60_px_tall_in_a_12_megapixel_photo_is_found_and_speckle_is_not(tmp_path: Path) -> None:
    """2% of the image height: 2-px stripes cut his torso into 6-8 px bands, his arms are 4 px
    and legs 6 px wide. An opening scaled with the image (sqrt(s): 11 px) erased all of it; the
    3 px one keeps him, and the scaled closing makes him one blob. Orange speckle (single pixels,
    2% of the frame) is still rejected."""
    rng = np.random.default_rng(3)
    img = np.full((3000, 4000, 3), (40, 130, 60), np.uint8)
    x, y = 1500, 900
    img[y : y + 21, x : x + 15] = ORANGE_BGR  # torso
    for yy in (y + 7, y + 14):
        img[yy : yy + 2, x : x + 15] = (245, 245, 245)
    img[y : y + 20, x - 4 : x] = ORANGE_BGR  # arms
    img[y : y + 20, x + 15 : x + 19] = ORANGE_BGR
    img[y + 21 : y + 48, x : x + 6] = ORANGE_BGR  # legs
    img[y + 21 : y + 48, x + 9 : x + 15] = ORANGE_BGR
    orange = (img == np.array(ORANGE_BGR, np.uint8)).all(axis=2)
    speckle = rng.random(img.shape[:2]) < 0.02
    speckle[y - 200 : y + 250, x - 200 : x + 220] = False
    img[speckle] = ORANGE_BGR
    path = tmp_path / "far.png"
    assert cv2.imwrite(str(path), img)
    found = detect_images([path]).results[0]
    assert found["found"] is True
    assert found["bbox_px"] == [x - 4, y, 23, 48]
    vs, us = np.nonzero(orange)
    assert found["centroid_px"][0] == pytest.approx(us.mean(), abs=1.0)
    assert found["centroid_px"][1] == pytest.approx(vs.mean(), abs=3.0)
    assert detect_images([path], open_px=11, close_px=87, min_area_px=250).results[0]["found"] is False
    img[y : y + 48, x - 4 : x + 19] = (40, 130, 60)  # the worker gone: the speckle is no blob
    assert cv2.imwrite(str(path), img)
    assert detect_images([path]).results[0]["found"] is False


def test_a_photograph_sized_uniform_cut_by_wide_stripes_is_one_blob(tmp_path: Path) -> None:
    """The white stripes of a 12-megapixel photo are tens of pixels wide: with the 240-row
    closing (7 px) the uniform falls apart into its pieces, with the scaled one it is one blob
    whose centroid is the uniform's centre."""
    h, w = 3000, 4000
    img = np.full((h, w, 3), 110, np.uint8)
    x0, y0, bw, bh = 2300, 1200, 260, 700
    img[y0 : y0 + bh, x0 : x0 + bw] = ORANGE_BGR
    for y in (y0 + 250, y0 + 500):
        img[y : y + 30, x0 : x0 + bw] = (240, 240, 240)
    path = tmp_path / "photo.png"
    assert cv2.imwrite(str(path), img)
    whole = detect_images([path]).results[0]
    assert whole["found"] is True
    assert whole["bbox_px"] == [x0, y0, bw, bh]
    assert whole["centroid_px"] == pytest.approx([x0 + (bw - 1) / 2, y0 + (bh - 1) / 2], abs=0.05)
    assert whole["area_px"] == bw * bh  # stripes bridged, nothing eaten by the opening
    piece = detect_images([path], open_px=3, close_px=7).results[0]
    assert piece["bbox_px"] == [x0, y0, bw, 250]  # the largest piece: above the first stripe
    cli = CliRunner().invoke(app, ["detect", str(path), "--close-px", "7", "--open-px", "3", "--json"])
    assert cli.exit_code == 0, cli.output
    assert json.loads(cli.stdout)[0]["bbox_px"] == [x0, y0, bw, 250]
    bad = CliRunner().invoke(app, ["detect", str(path), "--close-px", "-1"])
    assert bad.exit_code == 2 and "--close-px" in bad.stderr


def test_float_tiff_is_read_as_0_to_1_and_detected_like_the_8_bit_image(tmp_path: Path) -> None:
    """OpenCV's colour decode refuses 32-bit float samples; dvnfc reads them as 0..1 (clipped)."""
    u, v = write_worker(tmp_path / "worker.png")
    bgr = cv2.imread(str(tmp_path / "worker.png"))
    f = bgr.astype(np.float32) / np.float32(255.0)
    f[0, 0] = (np.nan, 2.0, -1.0)  # NaN black, out of range clipped
    assert cv2.imwrite(str(tmp_path / "worker.tiff"), f)
    assert cv2.imwrite(str(tmp_path / "gray.tiff"), f[:, :, 1])
    report = detect_images([tmp_path / "worker.tiff", tmp_path / "gray.tiff"])
    assert report.errors == [] and report.warnings == []
    colour, gray = report.results
    assert colour["found"] is True and colour["centroid_px"] == pytest.approx([u, v], abs=0.05)
    assert colour["bbox_px"] == [140, 60, 31, 100]
    assert gray["found"] is False  # no colour, no orange


def test_an_image_larger_than_opencv_reads_is_one_plain_line(tmp_path: Path) -> None:
    """A PNG whose header says 40000 x 40000 px (a decompression bomb): no OpenCV assertion text."""
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    ihdr = struct.pack(">IIBBBBB", 40000, 40000, 8, 2, 0, 0, 0)
    bomb = tmp_path / "bomb.png"
    bomb.write_bytes(
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", ihdr)
        + chunk(b"IDAT", zlib.compress(b"\0" * 64))
        + chunk(b"IEND", b"")
    )
    u, v = write_worker(tmp_path / "worker.png")
    report = detect_images([bomb, tmp_path / "worker.png"])
    (err,) = report.errors
    assert err.startswith(f"{bomb}: image too large: OpenCV reads at most") and "Assertion" not in err
    assert report.results[1]["centroid_px"] == pytest.approx([u, v], abs=0.05)  # the rest is kept


def test_odd_inputs_each_get_their_own_line(tmp_path: Path) -> None:
    """A pipe is not a missing file; an empty --profile is not the current directory; a file
    name that is not UTF-8 is annotated (OpenCV crashed on it: only the suffix goes to it), and
    each annotated copy is named in the JSON (two inputs called x.png become x.png, x-2.png)."""
    import os

    fifo = tmp_path / "pipe.png"
    os.mkfifo(fifo)
    report = detect_images([fifo])
    assert report.errors == [f"{fifo}: not a regular file (a device, pipe or socket)"]
    with pytest.raises(InputError, match="empty profile name"):
        detect_images([fifo], profile=" ")
    long_name = tmp_path / ("a" * 300 + ".png")  # stat fails with ENAMETOOLONG, not ENOENT
    assert detect_images([long_name]).errors == [f"{long_name}: cannot read: File name too long"]
    for d in ("a", "b"):
        (tmp_path / d).mkdir()
        write_worker(tmp_path / d / "x.png")
    odd = os.fsdecode(os.fsencode(str(tmp_path / "a")) + b"/c\xff.png")
    write_worker(tmp_path / "plain.png")  # (cv2.imwrite itself crashes on the odd name)
    (tmp_path / "plain.png").rename(odd)
    out = tmp_path / "ann"
    report = detect_images([tmp_path / "a", tmp_path / "b"], annotate_dir=out)
    assert report.errors == []
    assert [Path(r["annotated"]).name for r in report.results] == [Path(odd).name, "x.png", "x-2.png"]
    assert all(
        cv2.imdecode(np.fromfile(r["annotated"], np.uint8), cv2.IMREAD_COLOR) is not None
        for r in report.results
    )


def test_ctrl_c_keeps_the_images_done(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Ctrl-C in the third image: the two done are in the report (and printed by the CLI, which
    then exits 130), their annotated copies written."""
    from dvnfc_cli.core.detector import Detector

    for i in range(4):
        write_worker(tmp_path / f"w{i}.png")
    real = Detector.find_blob
    calls = [0]

    def find_blob(self: Detector, *args: object, **kw: object) -> object:
        calls[0] += 1
        if calls[0] == 3:
            raise KeyboardInterrupt
        return real(self, *args, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(Detector, "find_blob", find_blob)
    report = detect_images([tmp_path], annotate_dir=tmp_path / "ann")
    assert isinstance(report.stopped, KeyboardInterrupt)
    assert [Path(r["file"]).name for r in report.results] == ["w0.png", "w1.png"]
    assert sorted(p.name for p in (tmp_path / "ann").iterdir()) == ["w0.png", "w1.png"]
    calls[0] = 0
    result = CliRunner().invoke(app, ["detect", str(tmp_path), "--json"])
    assert result.exit_code == 130, result.output
    assert [Path(r["file"]).name for r in json.loads(result.stdout)] == ["w0.png", "w1.png"]
    assert "dvnfc: interrupted" in result.stderr
