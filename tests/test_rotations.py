"""Quaternions, Rz and the Ceres quaternion manifold against scipy and central differences."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from reconstruct.geometry.rotations import (quat_conjugate, quat_from_matrix, quat_from_rotvec,
                                   quat_from_scipy, quat_multiply, quat_normalize, quat_plus,
                                   quat_plus_jacobian, quat_to_matrix, quat_to_matrix_jacobian,
                                   quat_to_scipy, rotate, rotate_jacobian_quat, rz, rz_derivative,
                                   tilt_deg_of_quat)

# Central differences with step H have truncation error ~H^2 |f'''| ~ 1e-12 and rounding error
# ~eps |f| / H ~ 1e-10 for O(1) quantities, so 1e-8 separates a correct derivative from a wrong one
# (a wrong term is O(1)) with two orders of margin.
H = 1e-6
FD_TOL = 1e-8
# Closed-form rotations of O(1) entries agree with scipy to a few ulps.
EXACT_TOL = 1e-12


@pytest.fixture
def rng():
    return np.random.default_rng(20261212)


def central_difference(fun, x, h=H):
    """d fun / d x by central differences, appended as the last axis."""
    x = np.asarray(x, float)
    cols = []
    for k in range(x.shape[-1]):
        e = np.zeros(x.shape[-1])
        e[k] = h
        cols.append((fun(x + e) - fun(x - e)) / (2 * h))
    return np.stack(cols, axis=-1)


def test_matrix_matches_scipy_for_unnormalized_quaternions(rng):
    q = rng.normal(size=(50, 4)) * rng.uniform(0.2, 5.0, size=(50, 1))
    expected = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()
    np.testing.assert_allclose(quat_to_matrix(q), expected, atol=EXACT_TOL)
    np.testing.assert_allclose(quat_to_scipy(q).as_matrix(), expected, atol=EXACT_TOL)


def test_matrix_is_hamilton_active():
    # a quarter turn about +z takes +x to +y
    q = quat_from_rotvec([0.0, 0.0, np.pi / 2])
    np.testing.assert_allclose(quat_to_matrix(q) @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=EXACT_TOL)


def test_matrix_jacobian_central_difference(rng):
    for q in rng.normal(size=(5, 4)):
        np.testing.assert_allclose(quat_to_matrix_jacobian(q), central_difference(quat_to_matrix, q),
                                   atol=FD_TOL)


def test_rotate_matches_matrix_and_its_jacobian(rng):
    q = rng.normal(size=(20, 4))
    x = rng.normal(size=(20, 3))
    np.testing.assert_allclose(rotate(q, x), np.einsum("nij,nj->ni", quat_to_matrix(q), x),
                               atol=EXACT_TOL)
    J = rotate_jacobian_quat(q, x)
    assert J.shape == (20, 3, 4)
    for n in range(5):
        fd = central_difference(lambda qq: rotate(qq, x[n]), q[n])
        np.testing.assert_allclose(J[n], fd, atol=FD_TOL)
    # one quaternion broadcast against many points
    np.testing.assert_allclose(rotate_jacobian_quat(q[0], x), np.stack(
        [rotate_jacobian_quat(q[0], xi) for xi in x]), atol=EXACT_TOL)


def test_rz_matches_scipy_and_turns_counter_clockwise(rng):
    theta = rng.uniform(-4, 4, size=10)
    np.testing.assert_allclose(rz(theta), Rotation.from_euler("z", theta[:, None]).as_matrix(), atol=EXACT_TOL)
    np.testing.assert_allclose(rz(np.pi / 2) @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=EXACT_TOL)


def test_rz_derivative_central_difference(rng):
    theta = rng.uniform(-4, 4, size=7)
    fd = (rz(theta + H) - rz(theta - H)) / (2 * H)
    np.testing.assert_allclose(rz_derivative(theta), fd, atol=FD_TOL)


def test_multiply_composes_like_matrices_and_scipy(rng):
    a, b = quat_normalize(rng.normal(size=(2, 10, 4)))
    ab = quat_multiply(a, b)
    np.testing.assert_allclose(quat_to_matrix(ab), quat_to_matrix(a) @ quat_to_matrix(b), atol=EXACT_TOL)
    np.testing.assert_allclose(quat_to_matrix(ab), (quat_to_scipy(a) * quat_to_scipy(b)).as_matrix(),
                               atol=EXACT_TOL)
    identity = quat_multiply(a, quat_conjugate(a))
    np.testing.assert_allclose(identity, np.tile([1.0, 0, 0, 0], (10, 1)), atol=EXACT_TOL)


def test_scipy_and_matrix_round_trips(rng):
    q = quat_normalize(rng.normal(size=(30, 4)))
    assert np.all(q[:, 0] >= 0)
    np.testing.assert_allclose(quat_from_scipy(quat_to_scipy(q)), q, atol=EXACT_TOL)
    np.testing.assert_allclose(quat_from_matrix(quat_to_matrix(q)), q, atol=EXACT_TOL)


def test_rotvec_matches_scipy_including_zero(rng):
    v = np.vstack([np.zeros(3), rng.normal(size=(10, 3))])
    expected = quat_from_scipy(Rotation.from_rotvec(v))
    np.testing.assert_allclose(quat_normalize(quat_from_rotvec(v)), expected, atol=EXACT_TOL)


def test_tilt_follows_the_convention():
    # docs/conventions.md: 90 deg looking horizontally, 135 deg looking 45 deg down, 180 straight down
    looking_horizontally = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])
    assert tilt_deg_of_quat(quat_from_matrix(looking_horizontally)) == pytest.approx(90.0)
    down = np.diag([1.0, -1.0, -1.0])
    assert tilt_deg_of_quat(quat_from_matrix(down)) == pytest.approx(180.0)


def test_plus_is_ceres_left_multiplication(rng):
    q = quat_normalize(rng.normal(size=(10, 4)))
    delta = rng.normal(size=(10, 3)) * 0.3
    out = quat_plus(q, delta)
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), 1.0, atol=EXACT_TOL)
    # Ceres: a step d turns by the rotation vector 2 d, applied on the left
    expected = Rotation.from_rotvec(2 * delta) * quat_to_scipy(q)
    np.testing.assert_allclose(quat_to_matrix(out), expected.as_matrix(), atol=EXACT_TOL)
    np.testing.assert_allclose(quat_plus(q, np.zeros((10, 3))), q, atol=0)


def test_plus_jacobian_central_difference(rng):
    for q in quat_normalize(rng.normal(size=(5, 4))):
        fd = central_difference(lambda d: quat_plus(q, d), np.zeros(3))
        np.testing.assert_allclose(quat_plus_jacobian(q), fd, atol=FD_TOL)
        # tangent to the unit sphere
        np.testing.assert_allclose(q @ quat_plus_jacobian(q), 0.0, atol=EXACT_TOL)


@pytest.mark.parametrize("fun", [quat_to_matrix, quat_to_matrix_jacobian, quat_plus_jacobian,
                                 quat_normalize])
def test_bad_quaternion_shape_raises(fun):
    with pytest.raises(ValueError, match=r"\(\.\.\., 4\)"):
        fun(np.zeros((3, 3)))
