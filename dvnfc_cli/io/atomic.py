"""Output files replaced whole: a reader, a crash or a Ctrl-C never sees half of one.

Every file a command writes goes to a hidden temporary next to it (`.NAME.PID.tmp`, on the same
file system) and is renamed over the target only once complete (`os.replace`, atomic on POSIX).
An existing file is therefore either left as it was or replaced by the whole new one, and a
failed write removes its temporary.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
from collections.abc import Iterator
from pathlib import Path

NAME_MAX = 255
"""Longest file name (bytes) of Linux's file systems."""


@contextlib.contextmanager
def replacing(path: Path) -> Iterator[Path]:
    """The temporary path to write `path`'s new content into; it becomes `path` when the block
    ends normally and is removed when it raises (anything, KeyboardInterrupt too)."""
    target = Path(path)
    tmp = target.with_name(_temporary_name(target.name))
    try:
        yield tmp
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def _temporary_name(name: str) -> str:
    """`.NAME.PID.tmp`, or a short hashed name where that would pass the 255-byte name limit."""
    tmp = f".{name}.{os.getpid()}.tmp"
    if len(tmp.encode()) <= NAME_MAX:
        return tmp
    return f".dvnfc-{hashlib.sha256(name.encode()).hexdigest()[:16]}.{os.getpid()}.tmp"


def write_bytes(path: Path, data: bytes) -> None:
    with replacing(path) as tmp:
        tmp.write_bytes(data)


def write_text(path: Path, text: str, *, newline: str | None = None) -> None:
    """`Path.write_text(text, encoding="utf-8", newline=newline)`, replacing the file whole."""
    with replacing(path) as tmp:
        tmp.write_text(text, encoding="utf-8", newline=newline)
