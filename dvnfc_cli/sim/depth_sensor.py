"""The simulated depth sensor's output: rendered metres -> 16UC1 millimetres.

A stereo camera measures disparity, proportional to inverse depth, in whole (sub)pixel steps,
so its depth readings come in steps that grow with the square of the depth. The sensor here
does the same with `camera.depth_step_b_per_m` = b: the reading of depth d is the nearest value
1 / (b n) for a whole n (neighbouring readings b d^2 apart), then rounded to millimetres.
b = 0 keeps every millimetre.

The stack sees exactly these values (through `images.depth_mm_to_m`), and `/K/camera/depth`
logs them, so a replay of the log feeds the stack the same depth. The steps also make the raw
depth log compress: neighbouring pixels of a surface share a reading. Invalid pixels (0: the sky,
beyond `camera.max_depth_m`) stay 0; a valid reading never rounds to 0 (that would make it
invalid) and none exceeds 65535 mm.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def depth_to_mm(depth_m: NDArray[np.floating], step_b_per_m: float) -> NDArray[np.uint16]:
    """Depth in metres (0 = invalid) -> uint16 millimetres in the sensor's inverse-depth steps."""
    if not step_b_per_m >= 0.0:
        raise ValueError(f"step_b_per_m must be >= 0, got {step_b_per_m}")
    d = np.asarray(depth_m, dtype=np.float64)
    valid = d > 0.0
    reading = np.where(valid, d, 1.0)
    if step_b_per_m > 0.0:
        n = np.maximum(np.rint(1.0 / (step_b_per_m * reading)), 1.0)
        reading = 1.0 / (step_b_per_m * n)
    mm = np.clip(np.rint(reading * 1000.0), 1.0, 65535.0)
    mm[~valid] = 0.0
    return mm.astype(np.uint16)
