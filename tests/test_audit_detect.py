"""`dvnfc detect` on the files users have: every common format, alpha, EXIF orientation, broken
links, annotation targets that cannot be written or would overwrite the input, real camera JPEGs."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from dvnfc_cli.cli import app
from dvnfc_cli.commands.detect import detect_images, read_image_bgr
from dvnfc_cli.errors import InputError

ORANGE_BGR = (0, 110, 255)
SKY_BGR = (230, 200, 150)
BAGS = Path(__file__).resolve().parents[2] / "shared" / "realdata" / "fiducials_raspicam"


def scene(w: int = 320, h: int = 240) -> np.ndarray:
    """Sky with an orange worker (torso x 100..139, y 60..179): a 40 x 120 block."""
    img = np.full((h, w, 3), SKY_BGR, np.uint8)
    img[60:180, 100:140] = ORANGE_BGR
    return img


def only(report_results: list[dict[str, object]]) -> dict[str, object]:
    assert len(report_results) == 1
    return report_results[0]


@pytest.mark.parametrize("name", ["w.webp", "w.jpe", "w.jp2", "w.ppm", "w.PNG", "w.tiff", "w.bmp"])
def test_directory_expansion_takes_every_format_opencv_reads(tmp_path: Path, name: str) -> None:
    params = [int(cv2.IMWRITE_WEBP_QUALITY), 101] if name.endswith(".webp") else []
    assert cv2.imwrite(str(tmp_path / name), scene(), params)
    report = detect_images([tmp_path])
    r = only(report.results)
    assert report.errors == [] and r["found"] is True
    assert r["bbox_px"] == [100, 60, 40, 120]


def test_transparent_pixels_are_not_detected(tmp_path: Path) -> None:
    img = cv2.cvtColor(scene(), cv2.COLOR_BGR2BGRA)
    img[:, :, 3] = 255
    img[20:200, 200:300] = (*ORANGE_BGR, 0)  # an invisible orange block larger than the worker
    for name in ("a.png", "a.webp", "a.tif"):
        params = [int(cv2.IMWRITE_WEBP_QUALITY), 101] if name.endswith(".webp") else []
        assert cv2.imwrite(str(tmp_path / name), img, params)
    report = detect_images([tmp_path])
    assert report.errors == []
    assert [r["bbox_px"] for r in report.results] == [[100, 60, 40, 120]] * 3
    out = read_image_bgr(tmp_path / "a.png")
    assert tuple(out[100, 250]) == (0, 0, 0) and tuple(out[100, 120]) == ORANGE_BGR


def test_sixteen_bit_alpha_and_opaque_alpha(tmp_path: Path) -> None:
    img = cv2.cvtColor(scene(), cv2.COLOR_BGR2BGRA).astype(np.uint16) * 257
    img[:, :, 3] = 65535
    assert cv2.imwrite(str(tmp_path / "opaque16.png"), img)
    img[:, :150, 3] = 0  # the worker is in the transparent half
    assert cv2.imwrite(str(tmp_path / "hidden16.png"), img)
    found = {Path(str(r["file"])).name: r["found"] for r in detect_images([tmp_path]).results}
    assert found == {"hidden16.png": False, "opaque16.png": True}


def test_alpha_follows_the_exif_orientation(tmp_path: Path) -> None:
    pil = pytest.importorskip("PIL.Image")
    shown = cv2.cvtColor(scene(), cv2.COLOR_BGR2RGBA)
    shown[:, :, 3] = 255
    shown[20:200, 200:300] = (255, 110, 0, 0)  # invisible orange (RGBA order)
    exif = pil.Exif()
    exif[0x0112] = 6  # stored turned 90 degrees; the viewer turns it back clockwise
    pil.fromarray(shown).transpose(pil.Transpose.ROTATE_90).save(tmp_path / "turned.png", exif=exif.tobytes())
    out = read_image_bgr(tmp_path / "turned.png")
    assert out.shape == (240, 320, 3)
    assert tuple(out[100, 250]) == (0, 0, 0)
    r = only(detect_images([tmp_path / "turned.png"]).results)
    assert r["bbox_px"] == [100, 60, 40, 120]


def test_broken_symlinks_are_errors(tmp_path: Path) -> None:
    assert cv2.imwrite(str(tmp_path / "good.png"), scene())
    (tmp_path / "gone.png").symlink_to(tmp_path / "nowhere.png")
    report = detect_images([tmp_path, tmp_path / "gone.png"])
    assert [(Path(r["file"]).name, "error" in r) for r in report.results] == [
        ("gone.png", True),
        ("good.png", False),
        ("gone.png", True),
    ]
    assert report.errors == [f"{tmp_path / 'gone.png'}: broken symbolic link"] * 2


def test_annotate_never_overwrites_the_input(tmp_path: Path) -> None:
    assert cv2.imwrite(str(tmp_path / "w.png"), scene())
    before = (tmp_path / "w.png").read_bytes()
    report = detect_images([tmp_path], annotate_dir=tmp_path)
    assert (tmp_path / "w.png").read_bytes() == before
    assert len(report.errors) == 1 and "it is the input image itself" in report.errors[0]
    assert only(report.results)["found"] is True


def test_annotate_names_opencv_cannot_encode_get_png(tmp_path: Path) -> None:
    ok, buf = cv2.imencode(".png", scene())
    assert ok
    (tmp_path / "noext").write_bytes(buf.tobytes())
    (tmp_path / "shot.dat").write_bytes(buf.tobytes())
    out = tmp_path / "ann"
    report = detect_images([tmp_path / "noext", tmp_path / "shot.dat"], annotate_dir=out)
    assert report.errors == []
    assert sorted(p.name for p in out.iterdir()) == ["noext.png", "shot.dat.png"]
    assert cv2.imread(str(out / "noext.png")).shape == (240, 320, 3)


def test_annotate_onto_a_file_is_a_bad_option(tmp_path: Path) -> None:
    assert cv2.imwrite(str(tmp_path / "w.png"), scene())
    (tmp_path / "afile").write_text("x")
    with pytest.raises(InputError, match=r"--annotate .*afile: exists and is not a directory"):
        detect_images([tmp_path / "w.png"], annotate_dir=tmp_path / "afile")
    r = CliRunner().invoke(app, ["detect", str(tmp_path / "w.png"), "--annotate", str(tmp_path / "afile")])
    assert r.exit_code == 2 and r.stdout == ""
    assert r.stderr.strip().count("\n") == 0 and "afile" in r.stderr


def test_annotate_write_failure_names_the_reason(tmp_path: Path) -> None:
    assert cv2.imwrite(str(tmp_path / "w.png"), scene())
    out = tmp_path / "ann"
    (out / "w.png").mkdir(parents=True)  # the target name is taken by a directory
    report = detect_images([tmp_path / "w.png"], annotate_dir=out)
    assert len(report.errors) == 1
    assert report.errors[0].startswith(f"{out / 'w.png'}: cannot write the annotated image: ")


def test_cli_partial_failure_keeps_good_results_and_exits_2(tmp_path: Path) -> None:
    assert cv2.imwrite(str(tmp_path / "a.png"), scene())
    (tmp_path / "b.jpg").write_bytes(b"")
    data = cv2.imencode(".jpg", scene())[1].tobytes()
    (tmp_path / "c.jpg").write_bytes(data[: len(data) // 2])
    r = CliRunner().invoke(app, ["detect", str(tmp_path), "--json"])
    assert r.exit_code == 2
    doc = json.loads(r.stdout)
    assert [Path(o["file"]).name for o in doc] == ["a.png", "b.jpg", "c.jpg"]
    assert [o["found"] for o in doc] == [True, False, False]
    assert [o.get("error") for o in doc[1:]] == [
        line.removeprefix("dvnfc: error: ") for line in r.stderr.strip().splitlines()
    ]
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 2 and "b.jpg" in lines[0] and "c.jpg" in lines[1]


def _bag_jpegs(tmp_path: Path) -> list[Path]:
    if not BAGS.is_dir():
        pytest.skip("no ../shared/realdata/fiducials_raspicam")
    rosbag1 = pytest.importorskip("rosbags.rosbag1")
    typesys = pytest.importorskip("rosbags.typesys")
    store = typesys.get_typestore(typesys.Stores.ROS1_NOETIC)
    out: list[Path] = []
    for bag in sorted(BAGS.glob("*.bag")):
        with rosbag1.Reader(bag) as reader:
            for conn, _, raw in reader.messages():
                if conn.msgtype == "sensor_msgs/msg/CompressedImage":
                    msg = store.deserialize_ros1(raw, conn.msgtype)
                    path = tmp_path / f"{bag.stem}_{len(out)}.jpg"
                    path.write_bytes(bytes(msg.data))
                    out.append(path)
    if not out:
        pytest.skip("no CompressedImage in the bags")
    return out


def test_real_camera_frames_cardboard_is_not_the_worker(tmp_path: Path) -> None:
    frames = _bag_jpegs(tmp_path)
    report = detect_images(frames)
    assert report.errors == [] and len(report.results) == len(frames)
    assert not any(r["found"] for r in report.results)
    # the same frame with an orange worker pasted in: found where he was drawn
    img = cv2.imread(str(frames[0]))
    img[300:600, 500:600] = ORANGE_BGR
    assert cv2.imwrite(str(tmp_path / "pasted.png"), img)
    r = only(detect_images([tmp_path / "pasted.png"]).results)
    assert r["bbox_px"] == [500, 300, 100, 300]
    assert r["centroid_px"] == pytest.approx([549.5, 449.5], abs=0.05)


def test_annotate_never_overwrites_another_input(tmp_path: Path) -> None:
    """`detect other/a.png mine --annotate mine`: other's copy would be named mine/a.png, an input
    of the same call; it was written over it, and mine/a.png was then read back as other's."""
    (tmp_path / "other").mkdir()
    (tmp_path / "mine").mkdir()
    small = np.full((120, 160, 3), SKY_BGR, np.uint8)
    small[10:50, 10:50] = ORANGE_BGR
    assert cv2.imwrite(str(tmp_path / "other" / "a.png"), small)
    assert cv2.imwrite(str(tmp_path / "mine" / "a.png"), scene())
    before = (tmp_path / "mine" / "a.png").read_bytes()
    report = detect_images([tmp_path / "other" / "a.png", tmp_path / "mine"], annotate_dir=tmp_path / "mine")
    assert (tmp_path / "mine" / "a.png").read_bytes() == before
    assert [r["bbox_px"] for r in report.results] == [[10, 10, 40, 40], [100, 60, 40, 120]]
    written = [Path(str(r["annotated"])) for r in report.results]
    assert all(p.parent == tmp_path / "mine" and p.name != "a.png" and p.is_file() for p in written)


@pytest.mark.parametrize("suffix", [".pgm", ".pbm"])
def test_annotate_of_a_grey_format_is_a_colour_png(tmp_path: Path, suffix: str) -> None:
    """OpenCV writes no colour image as PGM or PBM: the copy was refused (exit 2)."""
    grey = np.full((120, 160), 255 if suffix == ".pbm" else 90, np.uint8)
    assert cv2.imwrite(str(tmp_path / f"frame{suffix}"), grey)
    report = detect_images([tmp_path / f"frame{suffix}"], profile="gray", annotate_dir=tmp_path / "ann")
    assert report.errors == []
    annotated = Path(str(only(report.results)["annotated"]))
    assert annotated.name == f"frame{suffix}.png"
    assert cv2.imread(str(annotated), cv2.IMREAD_UNCHANGED).shape == (120, 160, 3)


def test_gif_transparency_is_blended_out(tmp_path: Path) -> None:
    """A GIF whose transparent palette entry is orange (entry 0, which OpenCV's colour decode
    shows there): the invisible block is not the worker."""
    pil = pytest.importorskip("PIL.Image")
    index = np.ones((240, 320), np.uint8)  # entry 1: sky
    index[60:180, 100:140] = 2  # entry 2: the worker's orange
    index[20:200, 200:300] = 0  # entry 0: orange too, transparent
    gif = pil.fromarray(index, "P")
    gif.putpalette([255, 111, 0, *SKY_BGR[::-1], *ORANGE_BGR[::-1]])
    gif.save(tmp_path / "w.gif", transparency=0)
    assert tuple(cv2.imread(str(tmp_path / "w.gif"))[100, 250]) == (0, 111, 255)  # orange, decoded
    assert only(detect_images([tmp_path / "w.gif"]).results)["bbox_px"] == [100, 60, 40, 120]


def test_alpha_of_a_symmetric_picture_follows_the_exif_orientation(tmp_path: Path) -> None:
    """Flat orange whose shape is only in its alpha: every turn of the colour matches the colour
    decode, so the turn came out as none; EXIF says which (6: shown turned 90 degrees clockwise)."""
    pil = pytest.importorskip("PIL.Image")
    stored = np.zeros((200, 200, 4), np.uint8)
    stored[:, :, :3] = (255, 110, 0)
    stored[20:180, 30:70, 3] = 255  # a vertical bar as stored, horizontal as shown
    exif = pil.Exif()
    exif[0x0112] = 6
    pil.fromarray(stored, "RGBA").save(tmp_path / "bar.png", exif=exif.tobytes())
    shown = np.rot90(stored[:, :, 3], -1)
    ys, xs = np.nonzero(shown)
    r = only(detect_images([tmp_path / "bar.png"]).results)
    assert r["bbox_px"] == [int(xs.min()), int(ys.min()), 160, 40]


def test_a_pipe_in_a_directory_is_an_error_line(tmp_path: Path) -> None:
    import os

    assert cv2.imwrite(str(tmp_path / "a.png"), scene())
    os.mkfifo(tmp_path / "b.png")
    report = detect_images([tmp_path])
    assert report.errors == [f"{tmp_path / 'b.png'}: not a regular file (a device, pipe or socket)"]
    assert [r["found"] for r in report.results] == [True, False]
