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
    return data.decode("utf-8")
