"""The runtime's quaternion helpers (the MCAP reader's transforms): against the axis-angle formula, and
against scipy where it is installed (it is not, where lef-runtime is installed alone)."""

from __future__ import annotations

import numpy as np
import pytest
from lef_runtime.geometry import matrix_from_quaternion, quaternion_from_matrix, slerp


def axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues' rotation of `angle` about the unit `axis`."""
    x, y, z = axis
    k = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def random_axes(rng: np.random.Generator, n: int) -> np.ndarray:
    axes = rng.normal(size=(n, 3))
    return axes / np.linalg.norm(axes, axis=1, keepdims=True)


# angles near 0 and near pi reach each branch of quaternion_from_matrix (the trace, and each diagonal entry)
ANGLES = [0.0, 1e-7, 0.3, 1.5, 2.9, np.pi - 1e-6, np.pi]


@pytest.mark.parametrize("angle", ANGLES)
def test_a_quaternion_is_the_rotation_of_its_axis_and_angle(angle):
    for axis in random_axes(np.random.default_rng(1), 20):
        quat = np.append(np.sin(angle / 2) * axis, np.cos(angle / 2))
        np.testing.assert_allclose(matrix_from_quaternion(3.0 * quat), axis_angle(axis, angle), atol=1e-12)


@pytest.mark.parametrize("angle", ANGLES)
def test_quaternion_from_matrix_inverts_matrix_from_quaternion(angle):
    for axis in random_axes(np.random.default_rng(2), 20):
        rotation = axis_angle(axis, angle)
        quat = quaternion_from_matrix(rotation)
        assert quat[3] >= 0 and np.isclose(np.linalg.norm(quat), 1.0)
        np.testing.assert_allclose(matrix_from_quaternion(quat), rotation, atol=1e-9)


def test_slerp_turns_a_share_of_the_angle_about_a_common_axis():
    rng = np.random.default_rng(3)
    for axis in random_axes(rng, 20):
        a0, a1, share = rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(0, 1)
        q0 = quaternion_from_matrix(axis_angle(axis, a0))
        q1 = np.array(quaternion_from_matrix(axis_angle(axis, a1)))
        turn = (a1 - a0 + np.pi) % (2 * np.pi) - np.pi  # the shorter way from a0 to a1
        expected = axis_angle(axis, a0 + share * turn)
        np.testing.assert_allclose(matrix_from_quaternion(slerp(q0, q1, share)), expected, atol=1e-9)
        np.testing.assert_allclose(matrix_from_quaternion(slerp(q0, -q1, share)), expected, atol=1e-9)
    q = quaternion_from_matrix(axis_angle(axis, 0.4))
    np.testing.assert_allclose(slerp(q, q, 0.5), q)


def test_the_helpers_agree_with_scipy():
    rotation_cls = pytest.importorskip("scipy.spatial.transform",
                                       reason="scipy is not installed (lef-runtime alone)").Rotation
    slerp_cls = pytest.importorskip("scipy.spatial.transform").Slerp
    rng = np.random.default_rng(4)
    quats = rng.normal(size=(50, 4))
    for q0, q1, share in zip(quats[:25], quats[25:], rng.uniform(0, 1, 25), strict=True):
        theirs = rotation_cls.from_quat(q0)
        np.testing.assert_allclose(matrix_from_quaternion(q0), theirs.as_matrix(), atol=1e-12)
        np.testing.assert_allclose(quaternion_from_matrix(matrix_from_quaternion(q0)),
                                   theirs.as_quat(canonical=True), atol=1e-9)
        ours = matrix_from_quaternion(slerp(q0 / np.linalg.norm(q0), q1 / np.linalg.norm(q1), share))
        theirs = slerp_cls([0, 1], rotation_cls.from_quat([q0, q1]))([share]).as_matrix()[0]
        np.testing.assert_allclose(ours, theirs, atol=1e-9)
