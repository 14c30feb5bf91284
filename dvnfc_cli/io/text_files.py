"""Reading the text files a user names (scenarios, topic maps, profiles, tolerances, TUM files)
with a bound on their size.

`Path.read_text` reads to the end of what it is given: `/dev/zero`, a FIFO fed forever or a
multi-gigabyte file named by mistake takes the machine's memory (the OOM killer, exit 137) before
any parser can say it is not what was asked for. Here a file is read up to its bound; one byte
more is `FileTooLarge`, an OSError whose `strerror` says so, which every caller already turns
into its one-line error naming the file.
"""

from __future__ import annotations

import errno
import fcntl
import os
from pathlib import Path

MAX_CONFIG_BYTES = 16 << 20
"""Scenarios, topic maps, detector profiles, golden tolerances: kilobytes in practice."""
MAX_TRAJECTORY_BYTES = 512 << 20
"""TUM files and golden trajectory CSVs: 512 MiB is about 6 million poses (17 hours at 100 Hz)."""


class FileTooLarge(OSError):
    """The file holds more than the bound of its kind."""

    def __init__(self, path: Path, max_bytes: int) -> None:
        super().__init__(errno.EFBIG, f"larger than {max_bytes >> 20} MiB, which no such file is", str(path))


def read_text(path: Path, *, max_bytes: int) -> str:
    """The file's UTF-8 text (UnicodeDecodeError if it is not), FileTooLarge past `max_bytes`.

    Opened without blocking, then read blocking: a FIFO nobody writes to reads as empty instead
    of waiting forever for a writer (one that is fed, `<(command)`, reads as usual)."""
    with os.fdopen(os.open(path, os.O_RDONLY | os.O_NONBLOCK), "rb") as f:
        fcntl.fcntl(f.fileno(), fcntl.F_SETFL, fcntl.fcntl(f.fileno(), fcntl.F_GETFL) & ~os.O_NONBLOCK)
        data = f.read(max_bytes + 1)
    if len(data) > max_bytes:
        raise FileTooLarge(Path(path), max_bytes)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as err:
        kind = next((k for magic, k in _BINARY_KINDS if data.startswith(magic)), None)
        if kind is None:
            raise
        raise UnicodeDecodeError("utf-8", data, 0, 1, kind) from err


_BINARY_KINDS: tuple[tuple[bytes, str], ...] = (
    (b"\x1f\x8b", "gzip-compressed: decompress it first"),
    (b"BZh", "bzip2-compressed: decompress it first"),
    (b"\xfd7zXZ\x00", "xz-compressed: decompress it first"),
    (b"\x28\xb5\x2f\xfd", "zstd-compressed: decompress it first"),
    (b"PK\x03\x04", "a zip archive: extract it first"),
    (b"\xff\xfe", "UTF-16 text: save it as UTF-8"),
    (b"\xfe\xff", "UTF-16 text: save it as UTF-8"),
)
"""Files people name by mistake for a text file, by their first bytes, and what to do."""


def not_text(err: UnicodeDecodeError) -> str:
    """Why `read_text` found no UTF-8 text, for an error line: what the file is, if it is one of
    the known kinds (`gzip-compressed: decompress it first`), else where the decoding failed."""
    if err.reason in {kind for _magic, kind in _BINARY_KINDS}:
        return f"not a text file ({err.reason})"
    return f"not UTF-8 text ({err.reason} at byte {err.start})"
