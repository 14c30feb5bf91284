"""Output files and directories replaced whole: a reader, a crash or a Ctrl-C never sees half.

Every file a command writes goes to a hidden temporary next to it (`.NAME.PID.tmp`, on the same
file system) and is renamed over the target only once complete (`os.replace`, atomic on POSIX).
An existing file is therefore either left as it was or replaced by the whole new one, and a
failed write removes its temporary. A directory of files that belong together (a golden) is
rebuilt in a hidden staging copy and swapped in with two renames (`replacing_dir`).
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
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
    if len(os.fsencode(tmp)) <= NAME_MAX:  # the bytes on disk (a non-UTF-8 name's included)
        return tmp
    return f".dvnfc-{hashlib.sha256(os.fsencode(name)).hexdigest()[:16]}.{os.getpid()}.tmp"


def write_bytes(path: Path, data: bytes) -> None:
    with replacing(path) as tmp:
        tmp.write_bytes(data)


def write_text(path: Path, text: str, *, newline: str | None = None) -> None:
    """`Path.write_text(text, encoding="utf-8", newline=newline)`, replacing the file whole."""
    with replacing(path) as tmp:
        tmp.write_text(text, encoding="utf-8", newline=newline)


@contextlib.contextmanager
def replacing_dir(path: Path) -> Iterator[Path]:
    """A staging copy of directory `path` to build its new content in: a writable copy of it (so
    files the block does not rewrite are kept), or empty if it does not exist. When the block
    ends normally the copy replaces `path` with two renames (the old one is then removed; if the
    second rename fails it is put back); when the block raises, `path` is as it was. Either way
    no copy is left, and copies that a killed process left (`.NAME.new-PID`, `.NAME.old-PID` of
    a PID that is gone) are removed first."""
    target = Path(path)
    _remove_leftovers(target)
    staging = target.parent / f"{_copy_prefix(target)}new-{os.getpid()}"
    try:
        if target.is_dir():
            shutil.copytree(target, staging, symlinks=True)
            _make_writable(staging)  # the old files' modes are the user's, not the staging copy's
        else:
            staging.mkdir(parents=True)
        yield staging
        _swap_in(staging, target)
    finally:
        _remove_tree(staging)


def _copy_prefix(target: Path) -> str:
    """`.NAME.`: the staging and old copies of NAME are hidden siblings of it."""
    return f".{target.name}."


def _remove_leftovers(target: Path) -> None:
    prefix = _copy_prefix(target)
    if not target.parent.is_dir():
        return
    for p in target.parent.iterdir():
        kind, _, pid = p.name.removeprefix(prefix).partition("-")
        if p.name.startswith(prefix) and kind in ("new", "old") and pid.isdigit() and not _alive(int(pid)):
            _remove_tree(p)


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return False  # this process's own leftover (of an earlier step interrupted hard)
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _make_writable(root: Path) -> None:
    for p in (root, *root.rglob("*")):
        if not p.is_symlink():
            p.chmod(p.stat().st_mode | 0o200)


def _remove_tree(path: Path) -> None:
    """rmtree that also removes read-only entries; quiet if `path` is gone or cannot go."""
    if not path.exists():
        return
    with contextlib.suppress(OSError):
        _make_writable(path)
    shutil.rmtree(path, ignore_errors=True)


def _swap_in(staging: Path, target: Path) -> None:
    if not target.exists():
        staging.rename(target)
        return
    old = target.parent / f"{_copy_prefix(target)}old-{os.getpid()}"
    _remove_tree(old)
    target.rename(old)
    try:
        staging.rename(target)
    except BaseException:
        old.rename(target)
        raise
    _remove_tree(old)
