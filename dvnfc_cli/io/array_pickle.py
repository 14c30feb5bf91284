"""Pickling for the log writer's pipe with a compact form of numpy arrays.

numpy's own reduce (protocol 5, pickle buffers) costs ~15 us per array, mostly fixed overhead;
a batch of ten control ticks holds ~150 small arrays (estimates, covariances, camera mounts),
so the main loop spent ~1.5 ms per batch pickling. Here an array is its bytes, dtype string and
shape (~2 us), rebuilt writable and C-ordered on the other side, with the same values.

The run log sink sends its per-tick records as plain values (run_log.PackedCameraTick): the
records themselves, pickled by class and state dict, were most of what the loop paid.
"""

from __future__ import annotations

import copyreg
import io
import pickle
from typing import Any

import numpy as np


def rebuild_array(data: bytes, dtype: str, shape: tuple[int, ...]) -> np.ndarray[Any, Any]:
    return np.frombuffer(bytearray(data), dtype=np.dtype(dtype)).reshape(shape)


def _reduce_array(a: np.ndarray[Any, Any]) -> str | tuple[Any, ...]:
    if a.dtype.hasobject or a.dtype.fields is not None:  # objects and records: numpy's way
        return a.__reduce_ex__(pickle.HIGHEST_PROTOCOL)
    return rebuild_array, (a.tobytes(), a.dtype.str, a.shape)


_DISPATCH = copyreg.dispatch_table.copy()
_DISPATCH[np.ndarray] = _reduce_array  # exact type only: subclasses keep numpy's reduce


def dumps(obj: object) -> bytes:
    """pickle.dumps(obj, HIGHEST_PROTOCOL) with compact arrays; read back with pickle.loads."""
    buf = io.BytesIO()
    p = pickle.Pickler(buf, protocol=pickle.HIGHEST_PROTOCOL)
    p.dispatch_table = _DISPATCH
    p.dump(obj)
    return buf.getvalue()
