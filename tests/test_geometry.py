"""Quaternion <-> rotation matrix against scipy's Rotation (an independent implementation)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from dvnfc_cli.core.geometry import quat_to_rot, rot_to_quat

finite = st.floats(-1.0, 1.0, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(st.tuples(finite, finite, finite, finite).filter(lambda q: sum(c * c for c in q) > 1e-3))
def test_quat_to_rot_and_back_match_scipy(q: tuple[float, float, float, float]) -> None:
    q_xyzw = np.array(q)
    R = quat_to_rot(q_xyzw)
    np.testing.assert_allclose(R, Rotation.from_quat(q_xyzw).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    back = rot_to_quat(R)
    assert back[3] >= 0.0
    ref = q_xyzw / np.linalg.norm(q_xyzw)
    ref = ref if ref[3] >= 0 else -ref
    # w == 0 leaves the sign free: compare up to sign there
    assert np.allclose(back, ref, atol=1e-9) or (abs(ref[3]) < 1e-9 and np.allclose(back, -ref, atol=1e-9))


def test_rot_to_quat_every_branch_of_shepperd() -> None:
    """Trace > 0 and each of the three largest-diagonal branches (rotations by pi about x, y, z)."""
    for axis in np.eye(3):
        for angle in (0.3, np.pi - 1e-3, np.pi):
            R = Rotation.from_rotvec(angle * axis).as_matrix()
            np.testing.assert_allclose(quat_to_rot(rot_to_quat(R)), R, atol=1e-12)


def test_compiled_all_finite_agrees_with_numpy() -> None:
    from dvnfc_cli.core.finite import all_finite as compiled

    big = np.arange(36.0).reshape(6, 6)
    cases: list[object] = [np.zeros(3), big, big[0:3, 0:3], big.T, np.array([1e308, 1e308]), [1.0, 2.0]]
    for bad in (np.nan, np.inf, -np.inf):
        for shape in ((3,), (6, 6)):
            a = np.ones(shape)
            a.flat[-1] = bad
            cases.append(a)
            cases.append(a[..., ::-1])
    ro = np.ones(4)
    ro.setflags(write=False)
    cases += [ro, np.array([1, 2], dtype=np.int64), np.array([np.nan], dtype=np.float32), np.zeros(0)]
    for c in cases:
        assert compiled(c) == bool(np.isfinite(c).all()), c
