"""Compiled kernels for the per-tick math: one decorator, numba's `njit`, typed for mypy.

The control loop runs its small fixed-size arithmetic (the tracker's ADMM iterations, the limit
filter, the SO(3) law, the rotor allocation) hundreds of times per simulated second; written with
numpy on 3-vectors, almost all of that time is per-call overhead. A kernel is a plain Python
function over floats and arrays, compiled on its first call and cached on disk (numba's
`cache=True`: next to the module, or in the user's cache directory if that is read-only), so
only the first run on a machine pays the compilation.

No fast-math: the kernels do IEEE arithmetic in the written order, so results are deterministic
on a machine, as the run log's payload identity requires. `NUMBA_DISABLE_JIT=1` runs them as
plain Python (for a debugger; slow).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import TypeVar, cast

import numba
from numba.core.errors import NumbaPerformanceWarning

# advice about a caller's non-contiguous array (a slice passed to `kalman.update`, say) is for
# the developer with a profiler, not a line on every user's stderr
warnings.filterwarnings("ignore", category=NumbaPerformanceWarning)

F = TypeVar("F", bound=Callable[..., object])


def kernel(fn: F) -> F:
    """Compile `fn` with numba (nopython, cached, releases the GIL)."""
    return cast(F, numba.njit(cache=True, nogil=True)(fn))
