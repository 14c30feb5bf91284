"""Compiled kernels for the per-tick math: one decorator, numba's `njit`, typed for mypy.

The control loop runs its small fixed-size arithmetic (the tracker's ADMM iterations, the limit
filter, the SO(3) law, the rotor allocation) hundreds of times per simulated second; written with
numpy on 3-vectors, almost all of that time is per-call overhead. A kernel is a plain Python
function over floats and arrays, compiled on its first call and cached on disk (numba's
`cache=True`, in ~/.cache/dvnfc/numba-<hash of the kernels' sources>, see `_cache_dir`), so
only the first run of a version on a machine pays the compilation.

No fast-math: the kernels do IEEE arithmetic in the written order, so results are deterministic
on a machine, as the run log's payload identity requires. `NUMBA_DISABLE_JIT=1` runs them as
plain Python (for a debugger; slow).
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar, cast


def _cache_dir() -> str | None:
    """Where the compiled kernels are cached: a directory of the user's cache named by a hash of
    the package's modules that define kernels, or None (numba's own choice) if it cannot be made.

    numba checks a cached kernel against its own file only: a kernel that calls a kernel of
    another module (the flight controller's tick calls the tracker's) kept running the old
    callee after an edit of the callee's file, until the cache was deleted by hand. A directory
    per version of the kernels' sources cannot hold a stale one (a kernel calls kernels only)."""
    package = Path(__file__).resolve().parents[1]
    digest = hashlib.sha256()
    for path in sorted(package.rglob("*.py")):
        text = path.read_bytes()
        if b"@kernel" in text or path.name == "jit.py":
            digest.update(path.relative_to(package).as_posix().encode())
            digest.update(text)
    name = "numba-" + digest.hexdigest()[:16]
    user_cache = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    # a home that cannot be written (a container's HOME=/, a read-only install): the machine's
    # temporary directory, one per user, so a run still compiles once, not every time
    shared_tmp = os.path.join(tempfile.gettempdir(), f"dvnfc-{os.getuid()}")
    for root in (os.path.join(user_cache, "dvnfc"), shared_tmp):
        cache = os.path.join(root, name)
        try:
            os.makedirs(cache, mode=0o700, exist_ok=True)
            st = os.stat(root)
        except OSError:
            continue
        if root == shared_tmp and (st.st_uid != os.getuid() or st.st_mode & 0o022):
            continue  # made by someone else in a shared /tmp: its cached code is not to be loaded
        if os.access(cache, os.W_OK):
            return cache
    return None


_DIR = os.environ.get("NUMBA_CACHE_DIR") or _cache_dir()
if "NUMBA_CACHE_DIR" not in os.environ and _DIR is not None:
    os.environ["NUMBA_CACHE_DIR"] = _DIR  # read by numba when it is imported, just below
CACHE = _DIR is not None
"""Whether compiled kernels are cached on disk: with nowhere to write them, numba's cache=True
fails at the first kernel ("no locator available"), so they are compiled in every run instead."""

import numba  # noqa: E402
from numba.core.errors import NumbaPerformanceWarning  # noqa: E402

# advice about a caller's non-contiguous array (a slice passed to `kalman.update`, say) is for
# the developer with a profiler, not a line on every user's stderr
warnings.filterwarnings("ignore", category=NumbaPerformanceWarning)

F = TypeVar("F", bound=Callable[..., object])


def kernel(fn: F) -> F:
    """Compile `fn` with numba (nopython, cached, releases the GIL)."""
    return cast(F, numba.njit(cache=CACHE, nogil=True)(fn))
