"""The depth edges of a blob, compiled (`Detector` with a depth image: `depth_jump_ratio`).

One pass over the blob's bounding box instead of some fifteen array operations on it: this runs
for every onboard frame, and most frames have no edge at all. A module of its own so that
`dvnfc detect` on photographs, which has no depth, does not load numba.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from dvnfc_cli.core.jit import kernel


@kernel
def cut_depth_edges(
    filled: NDArray[np.uint8],
    coloured: NDArray[np.uint8],
    depth_m: NDArray[Any],
    ratio: float,
    kept: NDArray[np.uint8],
) -> int:
    """Mark in `kept` (0 / 1, the shape of `filled`) the pixels of the blob (`filled` set) with a
    finite depth > 0 that stay once the far pixel of every edge has left; return the number of
    edges between two pixels of the colour (`coloured` nonzero). An edge: two 4-neighbours of
    the blob whose depths differ by more than `ratio` times the nearer one. (A lone worker's
    edges are those of the ground seen between his legs: none of them has colour on both sides.)"""
    h, w = filled.shape
    valid = np.zeros((h, w), np.bool_)
    for i in range(h):
        for j in range(w):
            z = depth_m[i, j]
            ok = filled[i, j] != 0 and z > 0.0 and z < np.inf  # NaN fails both
            valid[i, j] = ok
            kept[i, j] = 1 if ok else 0
    edges = 0
    for i in range(h):
        for j in range(w):
            if not valid[i, j]:
                continue
            a = depth_m[i, j]
            if j + 1 < w and valid[i, j + 1]:
                b = depth_m[i, j + 1]
                if abs(a - b) > ratio * min(a, b):
                    if coloured[i, j] != 0 and coloured[i, j + 1] != 0:
                        edges += 1
                    if b > a:
                        kept[i, j + 1] = 0
                    else:
                        kept[i, j] = 0
            if i + 1 < h and valid[i + 1, j]:
                b = depth_m[i + 1, j]
                if abs(a - b) > ratio * min(a, b):
                    if coloured[i, j] != 0 and coloured[i + 1, j] != 0:
                        edges += 1
                    if b > a:
                        kept[i + 1, j] = 0
                    else:
                        kept[i, j] = 0
    return edges
