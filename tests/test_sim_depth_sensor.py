"""The simulated depth sensor (sim/depth_sensor.py) against hand-worked values."""

from __future__ import annotations

import numpy as np
import pytest

from dvnfc_cli.config import CameraConfig
from dvnfc_cli.io.images import depth_mm_to_m
from dvnfc_cli.sim.depth_sensor import depth_to_mm

B = 0.0008  # 1 / (b d) = 250 at d = 5 m


def test_readings_are_the_nearest_inverse_depth_step() -> None:
    # 5 m is n = 250; its neighbours n = 249 and 251 are 5.0201 and 4.9801 m (b d^2 = 20 mm apart)
    d = np.array([5.0, 5.0099, 5.0101, 4.9901, 4.9899])
    assert depth_to_mm(d, B).tolist() == [5000, 5000, 5020, 5000, 4980]


def test_steps_grow_with_the_square_of_the_depth() -> None:
    for d_m in (2.0, 5.0, 10.0, 20.0):
        fine = np.linspace(d_m * 0.97, d_m * 1.03, 20001)
        levels = np.unique(depth_to_mm(fine, B)).astype(np.float64) / 1000.0
        gaps = np.diff(levels)
        assert np.allclose(np.median(gaps), B * d_m**2, rtol=0.03, atol=0.0011), d_m


def test_zero_b_keeps_every_millimetre() -> None:
    d = np.array([[4.9974, 4.9976, 5.0, 5.0024, 5.0026]], dtype=np.float32)
    assert depth_to_mm(d, 0.0).tolist() == [[4997, 4998, 5000, 5002, 5003]]


def test_invalid_stays_invalid_and_a_valid_reading_never_becomes_invalid() -> None:
    d = np.array([0.0, np.nan, -1.0, 0.0004, 0.002, 70.0])
    assert depth_to_mm(d, B).tolist() == [0, 0, 0, 1, 2, 65535]
    assert depth_to_mm(d, 0.0).tolist() == [0, 0, 0, 1, 2, 65535]


def test_rounding_error_is_small_against_the_default_depth_noise() -> None:
    cam = CameraConfig()
    rng = np.random.default_rng(0)
    for d_m in (1.0, 3.0, 5.0, 10.0, 20.0):
        d = rng.uniform(d_m * 0.9, d_m * 1.1, size=100_000)
        err = depth_mm_to_m(depth_to_mm(d, cam.depth_step_b_per_m)).astype(np.float64) - d
        sigma = cam.depth_sigma_a_m + cam.depth_sigma_b_per_m * d_m**2
        assert abs(err.mean()) < 0.01 * sigma
        assert err.std() < 0.12 * sigma, d_m


def test_a_negative_b_is_refused() -> None:
    with pytest.raises(ValueError, match="step_b_per_m"):
        depth_to_mm(np.ones((2, 2)), -1.0)
