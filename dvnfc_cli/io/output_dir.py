"""A command's output directory (`--out`): created, and held by one process.

Two sweeps into one directory would run the same jobs into the same run directories at once and
overwrite each other's tables; two simulations (or replays) into one run directory would write
one run.mcap, summary and trajectories from both runs. The directory is locked (an advisory
`flock` on the directory itself, so no lock file is left behind) for as long as the command
writes into it; a second command gets one line instead. The lock goes with the process, however it ends.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
from collections.abc import Iterator
from pathlib import Path

from dvnfc_cli.errors import InputError
from dvnfc_cli.io.paths import why_unwritable


@contextlib.contextmanager
def claimed_output_dir(
    out_dir: Path,
    *,
    holders: str = "dvnfc sweep or compare",
    what: str = "output directory",
    owned: tuple[str, ...] = (),
) -> Iterator[None]:
    """Create `out_dir` (and its parents) and hold it for the block; InputError if it is not a
    directory, cannot be created, or another process holds it. `holders` names the commands
    that take this kind of directory, `what` the directory, in that message. `owned`: the files
    the command writes there, its marker first (sweep.json): a directory without the marker but
    with one of the others holds someone else's file of that name, and is refused rather than
    written over."""
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError(f"cannot create the {what} (--out): it is not a directory", path=out_dir)
    if owned and out_dir.is_dir() and not (out_dir / owned[0]).exists():
        theirs = [name for name in owned[1:] if (out_dir / name).exists()]
        if theirs:
            raise InputError(
                f"holds {theirs[0]} but no {owned[0]}: not a directory that {holders} wrote, and "
                f"its {theirs[0]} would be replaced; choose another --out",
                path=out_dir,
            )
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        fd = os.open(out_dir, os.O_RDONLY | os.O_DIRECTORY)
    except OSError as err:
        why = why_unwritable(out_dir, err)
        raise InputError(f"cannot create the {what} (--out): {why}", path=out_dir) from err
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise InputError(  # the holder may be the other command: both claim their --out
                f"another {holders} is writing into this {what} (--out): "
                "wait for it to finish, or choose another --out",
                path=out_dir,
            ) from None
        except OSError as err:  # a file system without locks (some network mounts): go on unlocked
            if err.errno not in (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS):
                raise
        yield
    finally:
        os.close(fd)
