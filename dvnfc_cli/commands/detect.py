"""`dvnfc detect`: run the worker detector on image files (library side of the command).

Directories expand to their image files (png, jpg, jpeg, jpe, bmp, tif, tiff, webp, jp2, pbm,
pgm, ppm, pnm, gif; not recursive, sorted by name; hidden files such as macOS's `._name.jpg`
are skipped; a broken symbolic link with such a name is an error). A file that cannot be read
or decoded is reported in `errors` (one line naming it) and the others are still processed:
the JSON list holds every image, a bad one as `found: false` with an `error` field holding its
line, and the command exits 2 when any input was bad. Pixels that an alpha channel (PNG, WebP,
TIFF, GIF) makes transparent are blended onto black first, so what is invisible in the picture
is not detected; the alpha is turned by the image's EXIF orientation as its colour is.
With `annotate_dir`, each image is written there under its own file name with the blob's
contour (green), bounding box (blue) and centroid (red) drawn; two inputs with the same name
get `name-2.ext`, `name-3.ext`, ... instead of overwriting, and so does a copy whose name is
another input of the same call (`detect other/a.png mine --annotate mine` leaves `mine/a.png`
alone). A name OpenCV cannot encode in colour (no or an unknown suffix, .pgm, .pbm) gets `.png`
appended, and an input is never overwritten by its own annotated copy (`--annotate` naming the
input's directory: an error line for that image).

Options are checked before anything else (`--open-px` / `--close-px` in [0, MAX_MORPH_PX] =
255 px, `--min-area-px` >= 0), then the inputs; the detector is built only when there is an
image to run it on. Decoding is quiet: what libpng / libjpeg say about a corrupt file is part
of that file's one error line, or, when the image still decodes (a damaged JPEG segment), of one
`warnings` line (printed as `dvnfc: warning: ...` on stderr unless `on_warning` is given).
"""

from __future__ import annotations

import io
import os
import sys
import warnings
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from dvnfc_cli.config import DetectorConfig
from dvnfc_cli.core.detector import Detector, check_morph_sizes
from dvnfc_cli.errors import ImageError, InputError
from dvnfc_cli.io import atomic
from dvnfc_cli.io.images import imdecode_quiet
from dvnfc_cli.io.profiles import load_profile
from dvnfc_cli.records import Blob

IMAGE_SUFFIXES = frozenset(
    {
        ".png",
        ".jpg",
        ".jpeg",
        ".jpe",
        ".bmp",
        ".tif",
        ".tiff",
        ".webp",
        ".jp2",
        ".pbm",
        ".pgm",
        ".ppm",
        ".pnm",
        ".gif",
    }
)
_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
_TIFF_MAGICS = (b"II*\x00", b"MM\x00*")
_GIF_MAGICS = (b"GIF87a", b"GIF89a")
_GRAY_ONLY_SUFFIXES = frozenset({".pbm", ".pgm"})
"""Suffixes whose formats hold no colour: an annotated copy of such an input gets `.png` appended."""


@dataclass(frozen=True)
class DetectReport:
    """Per-image results (SPEC `detect --json` objects), one error line per unusable input and
    one warning line per image the decoder complained about but still decoded."""

    results: list[dict[str, Any]] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    stopped: KeyboardInterrupt | None = None
    """The Ctrl-C (or SIGTERM) that ended the run early: the results are those of the images
    done before it (their annotated copies are written); the caller re-raises it."""


def expand_inputs(inputs: Sequence[Path]) -> list[tuple[Path | None, str | None]]:
    """The inputs in order, directories expanded (sorted by name): `(file, None)` to process,
    `(file, line)` for a missing file or a broken link, `(None, line)` for a directory without
    images."""
    out: list[tuple[Path | None, str | None]] = []
    for p in inputs:
        path = Path(p)
        try:
            out += _expand_one(path)
        except OSError as err:  # a name too long, a directory above it that cannot be searched
            out.append((path, f"{path}: cannot read: {err.strerror or err}"))
    return out


def _expand_one(path: Path) -> list[tuple[Path | None, str | None]]:
    """`expand_inputs` of one input (OSError: it cannot even be looked at)."""
    if path.is_file():
        return [(path, None)]
    if _broken_link(path):
        return [(path, f"{path}: broken symbolic link")]
    if not path.is_dir():
        if path.exists():
            return [(path, f"{path}: not a regular file (a device, pipe or socket)")]
        return [(path, f"{path}: no such file or directory")]
    try:
        named = sorted(
            (c for c in path.iterdir() if c.suffix.lower() in IMAGE_SUFFIXES and not c.name.startswith(".")),
            key=lambda c: c.name,
        )
    except OSError as err:
        return [(None, f"{path}: cannot list the directory: {err.strerror or err}")]
    out: list[tuple[Path | None, str | None]] = []
    for c in named:
        try:
            if c.is_file():
                out.append((c, None))
            elif _broken_link(c):
                out.append((c, f"{c}: broken symbolic link"))
            elif not c.is_dir():  # a pipe, device or socket with an image's name
                out.append((c, f"{c}: not a regular file (a device, pipe or socket)"))
        except OSError as err:
            out.append((c, f"{c}: cannot read: {err.strerror or err}"))
    if not out:
        out.append((None, f"{path}: no image files ({', '.join(sorted(IMAGE_SUFFIXES))}) in this directory"))
    return out


def _broken_link(path: Path) -> bool:
    return path.is_symlink() and not path.exists()


def _may_have_alpha(data: NDArray[np.uint8]) -> bool:
    """Whether the encoded image can carry transparency: a PNG with an alpha colour type (4, 6)
    or a tRNS chunk, any WebP, TIFF or GIF. Other formats (JPEG, BMP, ...) are decoded once."""
    head = data[:16].tobytes()
    if head.startswith(_PNG_MAGIC):
        if data.size > 25 and int(data[25]) in (4, 6):
            return True
        raw = data.tobytes()
        idat = raw.find(b"IDAT")
        return raw.find(b"tRNS", 0, idat if idat >= 0 else len(raw)) >= 0
    return (
        (head[:4] == b"RIFF" and head[8:12] == b"WEBP") or head[:4] in _TIFF_MAGICS or head[:6] in _GIF_MAGICS
    )


def _oriented_alpha(
    raw: NDArray[Any], image: NDArray[np.uint8], data: NDArray[np.uint8]
) -> NDArray[np.float32] | None:
    """The alpha channel of the unchanged decode `raw` (H x W x 4) of the file's bytes `data` as
    0..1, turned the way the colour decode `image` was (IMREAD_COLOR applies the EXIF
    orientation, IMREAD_UNCHANGED does not); None when it is fully opaque or no turn of the
    colour channels matches `image`."""
    if raw.dtype == np.uint8:
        full, colour = 255.0, raw[:, :, :3]
    elif raw.dtype == np.uint16:
        full, colour = 65535.0, (raw[:, :, :3] >> 8).astype(np.uint8)
    else:
        return None
    alpha = raw[:, :, 3]
    if int(alpha.min()) == int(full):
        return None
    # EXIF's turn first: a picture that looks the same turned (a symmetric one) matches every
    # turn, and only its alpha tells them apart
    first = _EXIF_TURN.get(_exif_orientation(data), 0)
    for i in (first, *(j for j in range(len(_TURNS)) if j != first)):
        c = _TURNS[i](colour)
        if c.shape == image.shape and int(np.abs(c.astype(np.int16) - image).max(initial=0)) <= 1:
            return (_TURNS[i](alpha).astype(np.float32) / np.float32(full)).astype(np.float32)
    return None


_TURNS: tuple[Callable[[NDArray[Any]], NDArray[Any]], ...] = (
    lambda a: a,
    lambda a: np.rot90(a, -1),
    lambda a: np.rot90(a, 2),
    lambda a: np.rot90(a, 1),
    lambda a: a[:, ::-1],
    lambda a: a[::-1],
    lambda a: np.swapaxes(a, 0, 1),
    lambda a: np.rot90(a, 2).swapaxes(0, 1),
)
"""The eight ways a decoder may have turned the stored pixels to show them (EXIF orientations)."""
_EXIF_TURN = {1: 0, 6: 1, 3: 2, 8: 3, 2: 4, 4: 5, 5: 6, 7: 7}
"""EXIF orientation tag value -> index into _TURNS of the turn it asks for."""


def _exif_orientation(data: NDArray[np.uint8]) -> int:
    """The EXIF orientation (1..8) the encoded image states, 1 when it states none or cannot be
    read. Pillow reads EXIF from PNG, WebP, TIFF and JPEG alike, without decoding the pixels."""
    from PIL import Image

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # a decompression-bomb warning: the pixels are not read
            with Image.open(io.BytesIO(data.tobytes())) as im:
                value = im.getexif().get(0x0112)
    except Exception:  # Pillow raises many kinds on a file OpenCV reads; then no orientation is known
        return 1
    return value if isinstance(value, int) and 1 <= value <= 8 else 1


def _max_image_pixels() -> int:
    """OpenCV's limit on an image's pixels (its default, 2^30, unless the environment sets it)."""
    text = os.environ.get("OPENCV_IO_MAX_IMAGE_PIXELS", "")
    return int(text) if text.isdigit() else 1 << 30


def _float_image_bgr(data: NDArray[np.uint8]) -> NDArray[np.uint8] | None:
    """A float image (1, 3 or 4 channels, values 0..1 as float TIFFs hold them; outside that
    range clipped, NaN black) as 8-bit BGR; None if the file is not one."""
    try:
        raw, _ = imdecode_quiet(data, cv2.IMREAD_UNCHANGED)
    except cv2.error:
        return None
    if raw is None or not np.issubdtype(raw.dtype, np.floating):
        return None
    if raw.ndim == 3 and raw.shape[2] == 1:
        raw = raw[:, :, 0]
    if raw.ndim == 2:
        raw = np.repeat(raw[:, :, None], 3, axis=2)
    if raw.ndim != 3 or raw.shape[2] not in (3, 4):
        return None
    f = np.nan_to_num(raw[:, :, :3].astype(np.float32), nan=0.0, posinf=1.0, neginf=0.0)
    return np.ascontiguousarray(np.rint(np.clip(f, 0.0, 1.0) * np.float32(255.0)).astype(np.uint8))


def read_image_bgr(path: Path, on_warning: Callable[[str], None] | None = None) -> NDArray[np.uint8]:
    """Decode an image file to 8-bit BGR (OpenCV's order); ImageError naming the file (with the
    decoder's message when it printed one). A file that decodes although the decoder complained
    is returned, and `on_warning` gets one line naming the file and the complaint."""
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except OSError as err:
        raise ImageError(f"cannot read: {err.strerror or err}", path=path) from err
    if data.size == 0:
        raise ImageError("empty file", path=path)
    try:
        image, diag = imdecode_quiet(data, cv2.IMREAD_COLOR)
    except cv2.error as err:
        image, diag = None, " ".join(str(err).split())
        if "CV_IO_MAX_IMAGE_PIXELS" in diag:  # its header says more pixels than OpenCV reads
            raise ImageError(
                f"image too large: OpenCV reads at most {_max_image_pixels()} pixels "
                "(environment variable OPENCV_IO_MAX_IMAGE_PIXELS)",
                path=path,
            ) from err
    if image is None:  # OpenCV's colour decode takes no float samples (32-bit float TIFF)
        floats = _float_image_bgr(data)
        if floats is not None:  # decoded unchanged already: its alpha, if any, is not blended
            return floats
        raise ImageError(f"cannot decode image ({diag or 'not an image or a corrupt one'})", path=path)
    if diag and on_warning is not None:
        on_warning(f"{path}: decoded, but the decoder reported: {diag}")
    out = np.asarray(image, dtype=np.uint8)
    if _may_have_alpha(data):
        try:
            raw, _ = imdecode_quiet(data, cv2.IMREAD_UNCHANGED)
        except cv2.error:
            raw = None
        if raw is not None and raw.ndim == 3 and raw.shape[2] == 4:
            alpha = _oriented_alpha(raw, out, data)
            if alpha is not None:  # blend onto black: transparent pixels are not the worker
                out = np.rint(out.astype(np.float32) * alpha[:, :, None]).astype(np.uint8)
    return out


def _print_warning(line: str) -> None:
    print(f"dvnfc: warning: {line}", file=sys.stderr)


def check_detect_options(
    min_area_px: int | None = None, open_px: int | None = None, close_px: int | None = None
) -> None:
    """InputError naming the option: `--min-area-px` >= 0, `--open-px` / `--close-px` in
    [0, MAX_MORPH_PX] (255) px."""
    if min_area_px is not None and min_area_px < 0:
        raise InputError(f"--min-area-px: must be >= 0, got {min_area_px}")
    check_morph_sizes(
        0 if open_px is None else open_px, 0 if close_px is None else close_px, ("--open-px", "--close-px")
    )


def blob_result(file: str, blob: Blob | None) -> dict[str, Any]:
    """The SPEC JSON object of one image (`area_px`: the blob's pixel count, 0 without one)."""
    if blob is None:
        return {"file": file, "found": False, "centroid_px": None, "bbox_px": None, "area_px": 0}
    u, v = blob.centroid_px
    return {
        "file": file,
        "found": True,
        "centroid_px": [round(u, 3), round(v, 3)],
        "bbox_px": [int(c) for c in blob.bbox_px],
        "area_px": round(blob.area_px),
    }


def failed_result(file: str, error: str) -> dict[str, Any]:
    """The JSON object of an image that could not be read or decoded: not found, with the error
    line printed for it."""
    return {**blob_result(file, None), "error": error}


def annotate(image_bgr: NDArray[np.uint8], blob: Blob | None) -> NDArray[np.uint8]:
    """A copy of the image with the blob's bounding box (yellow), contour (green) and centroid
    (magenta cross), each over a black outline so that it shows on any background, the orange
    uniform included."""
    out = image_bgr.copy()
    h, w = out.shape[:2]
    thick = max(1, round(min(h, w) / 240))
    halo = thick + 2
    if blob is None:
        org, scale = (5, 15 * thick), 0.4 * thick
        cv2.putText(out, "no blob", org, cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), halo)
        cv2.putText(out, "no blob", org, cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), thick)
        return out
    x, y, bw, bh = blob.bbox_px
    u, v = round(blob.centroid_px[0]), round(blob.centroid_px[1])
    size = 6 * thick + 4
    black = (0, 0, 0)
    yellow, green, magenta = (0, 255, 255), (0, 255, 0), (255, 0, 255)  # BGR
    for width, (box, contour, cross) in ((halo, (black, black, black)), (thick, (yellow, green, magenta))):
        cv2.rectangle(out, (x, y), (x + bw - 1, y + bh - 1), box, width)
        cv2.drawContours(out, [blob.contour], -1, contour, width)
        cv2.drawMarker(out, (u, v), cross, cv2.MARKER_CROSS, size, width)
    return out


def detect_images(
    inputs: Sequence[Path],
    *,
    profile: str = "orange",
    min_area_px: int | None = None,
    open_px: int | None = None,
    close_px: int | None = None,
    annotate_dir: Path | None = None,
    on_warning: Callable[[str], None] | None = _print_warning,
    progress: Callable[[int, int], None] | None = None,
) -> DetectReport:
    """Detect the worker blob in each image. Bad option or profile -> InputError naming it (before
    any input is read); bad images -> `errors`; decoder complaints about images that still
    decoded -> `warnings` (each also passed to `on_warning`, default: printed on stderr).

    With all three pixel sizes None, the onboard ones are used, scaled with each image's short
    side (`DetectorConfig.reference_short_side_px`). Giving any of them turns the scaling off:
    the given sizes and the onboard defaults for the others are used as they are, at any size.
    `open_px` and `close_px` are at most MAX_MORPH_PX (255). `progress(done, total)` is called
    before each input and once at the end. A KeyboardInterrupt (Ctrl-C, SIGTERM) ends the run
    with what is done so far, the report's `stopped`."""
    check_detect_options(min_area_px, open_px, close_px)
    if annotate_dir is not None and annotate_dir.exists() and not annotate_dir.is_dir():
        raise InputError(f"--annotate {annotate_dir}: exists and is not a directory")
    ranges = load_profile(profile)
    cfg = DetectorConfig(profile=profile)
    if min_area_px is not None or open_px is not None or close_px is not None:
        cfg = replace(
            cfg,
            min_area_px=cfg.min_area_px if min_area_px is None else min_area_px,
            open_px=cfg.open_px if open_px is None else open_px,
            close_px=cfg.close_px if close_px is None else close_px,
            reference_short_side_px=None,
        )
    items = expand_inputs(inputs)
    errors: list[str] = []
    results: list[dict[str, Any]] = []
    warnings: list[str] = []

    def warn(line: str) -> None:
        warnings.append(line)
        if on_warning is not None:
            on_warning(line)

    def fail(path: Path | None, line: str) -> None:
        errors.append(line)
        if path is not None:  # an image (not a directory without any): listed, with its error
            results.append(failed_result(str(path), line))

    inputs_seen = _file_ids(path for path, failed in items if failed is None and path is not None)
    """The input files, as (device, inode): no annotated copy is written over one of them."""
    detector: Detector | None = None  # built for the first image there is
    used_names: set[str] = set()
    stopped: KeyboardInterrupt | None = None
    try:
        for done, (path, failed) in enumerate(items):
            if progress is not None:
                progress(done, len(items))
            if failed is not None or path is None:
                fail(path, failed or "")
                continue
            if detector is None:
                detector = Detector(ranges, cfg)
                if annotate_dir is not None:
                    try:
                        annotate_dir.mkdir(parents=True, exist_ok=True)
                    except OSError as err:
                        errors.append(
                            f"{annotate_dir}: cannot create the annotation directory: {err.strerror or err}"
                        )
                        annotate_dir = None
            complaints = len(warnings)
            try:
                image = read_image_bgr(path, warn)
                blob = detector.find_blob(image, "bgr8")
            except ImageError as err:
                fail(path, str(err) if str(err).startswith(str(path)) else f"{path}: {err}")
                continue
            result = blob_result(str(path), blob)
            if len(warnings) > complaints:  # decoded, though damaged: the blob may be the damage's
                result["warning"] = warnings[-1]
            if annotate_dir is not None:
                name = path.name if _has_colour_writer(path.suffix) else f"{path.name}.png"
                target = _unique_target(annotate_dir, name, used_names)
                while target != path and _is_one_of(target, inputs_seen):  # another input of this call
                    target = _unique_target(annotate_dir, name, used_names)
                error = _write_annotated(target, path, annotate(image, blob))
                if error is not None:
                    errors.append(error)
                else:  # which copy is whose, when two inputs share a name (x.png, x-2.png)
                    result["annotated"] = str(target)
            results.append(result)
        if progress is not None:
            progress(len(items), len(items))
    except KeyboardInterrupt as err:  # what is done so far is reported; the image being read is not
        stopped = err
    return DetectReport(results=results, errors=errors, warnings=warnings, stopped=stopped)


def _write_annotated(target: Path, source: Path, image: NDArray[np.uint8]) -> str | None:
    """Write `image` to `target` (encoded by its suffix); an error line, or None when written.
    The source image itself is never overwritten."""
    try:
        if target.exists() and target.samefile(source):
            return (
                f"{target}: not annotated: it is the input image itself (give --annotate another directory)"
            )
    except OSError:
        pass
    try:
        ok, buf = cv2.imencode(target.suffix, image)
    except cv2.error as err:
        ok, buf = False, None
        reason = " ".join(str(err).split())
    else:
        reason = "the encoder failed"
    if not ok or buf is None:
        return f"{target}: cannot write the annotated image ({reason})"
    try:
        atomic.write_bytes(target, np.asarray(buf).tobytes())
    except OSError as err:
        return f"{target}: cannot write the annotated image: {err.strerror or err}"
    return None


def _has_colour_writer(suffix: str) -> bool:
    """Can OpenCV encode a colour image by this file suffix (not PGM or PBM, which are grey or
    black and white)? Only the suffix goes to OpenCV, and only an ASCII one: a file name that is
    not valid UTF-8 (held as surrogate escapes) crashed it."""
    return (
        suffix.isascii()
        and len(suffix) > 1
        and suffix.lower() not in _GRAY_ONLY_SUFFIXES
        and bool(cv2.haveImageWriter(f"x{suffix}"))
    )


def _file_ids(paths: Iterable[Path]) -> set[tuple[int, int]]:
    """(device, inode) of each file that can be looked at."""
    ids = set()
    for p in paths:
        try:
            st = p.stat()
        except OSError:
            continue
        ids.add((st.st_dev, st.st_ino))
    return ids


def _is_one_of(path: Path, ids: set[tuple[int, int]]) -> bool:
    """Is `path` an existing file among `ids` (a hard or symbolic link to one counts)?"""
    try:
        st = path.stat()
    except OSError:
        return False
    return (st.st_dev, st.st_ino) in ids


def _unique_target(directory: Path, name: str, used: set[str]) -> Path:
    candidate, n = name, 1
    stem, suffix = Path(name).stem, Path(name).suffix
    while candidate in used:
        n += 1
        candidate = f"{stem}-{n}{suffix}"
    used.add(candidate)
    return directory / candidate


def progress_bar(enabled: bool) -> tuple[Callable[[int, int], None] | None, Callable[[], None]]:
    """A progress bar on stderr for `detect_images(progress=...)`: (update, close). Drawn from
    the second input on (one image needs none); (None, no-op) when not enabled."""
    if not enabled:
        return None, lambda: None
    from tqdm import tqdm

    bars: list[Any] = []

    def update(done: int, total: int) -> None:
        if not bars and total >= 2:
            bars.append(
                tqdm(
                    total=total,
                    unit="image",
                    file=sys.stderr,
                    dynamic_ncols=True,
                    leave=False,
                    bar_format="{percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} images  {elapsed}<{remaining}",
                )
            )
        if bars:
            bars[0].update(done - bars[0].n)

    def close() -> None:
        if bars:
            bars[0].close()

    return update, close


def format_report(report: DetectReport) -> str:
    """A human table of the results (errors are not included: the CLI prints them on stderr)."""
    header = ("file", "found", "u_px", "v_px", "bbox_px (x y w h)", "area_px")
    rows = [header]
    for r in report.results:
        if r["found"]:
            u, v = r["centroid_px"]
            rows.append(
                (
                    r["file"],
                    "yes",
                    f"{u:.1f}",
                    f"{v:.1f}",
                    " ".join(str(c) for c in r["bbox_px"]),
                    f"{r['area_px']:.0f}",
                )
            )
        else:
            rows.append((r["file"], "error" if "error" in r else "no", "-", "-", "-", "-"))
    widths = [max(len(row[i]) for row in rows) for i in range(len(header))]
    lines = [
        "  ".join(cell.ljust(widths[i]) if i == 0 else cell.rjust(widths[i]) for i, cell in enumerate(row))
        for row in rows
    ]
    found = sum(1 for r in report.results if r["found"])
    read = sum(1 for r in report.results if "error" not in r)
    summary = f"{read} image(s), {found} with a blob"
    if report.errors:
        summary += f", {len(report.errors)} error(s)"
    return "\n".join([*lines, summary])
