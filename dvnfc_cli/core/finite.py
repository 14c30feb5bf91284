"""`all_finite` compiled: the onboard stack checks every message, estimate and command with it.

On the 3- to 36-element arrays the stack checks, numpy's `np.isfinite(a).all()` costs ~2 us,
nearly all dispatch; the compiled loop ~0.3 us. `core.geometry.all_finite` is the numpy form
for the modules that should not load numba (file readers, scoring).
"""

from __future__ import annotations

import math

import numpy as np

from dvnfc_cli.core.geometry import all_finite as _numpy_all_finite
from dvnfc_cli.core.jit import kernel
from dvnfc_cli.records import FloatArray


def all_finite(a: FloatArray) -> bool:
    """np.all(np.isfinite(a)): compiled for float64 arrays, numpy's for anything else."""
    if type(a) is np.ndarray and a.dtype == np.float64:
        return bool(_all_finite(a))
    return _numpy_all_finite(a)


@kernel
def _all_finite(a: FloatArray) -> bool:
    for x in a.flat:  # noqa: SIM110 (a loop numba compiles; all() of a generator it may not)
        if not math.isfinite(x):
            return False
    return True
