"""Projection stages P1 / P2 / radial distortion: central differences, P1 <-> P2, OpenCV."""

import cv2
import numpy as np
import pytest

from reconstruct.geometry.projection import (p1_normalize, p1_normalize_jacobian, p2_normalize,
                                    p2_normalize_jacobian, project_p1, project_p1_jacobian,
                                    project_p2, project_p2_jacobian, radial_scale,
                                    radial_scale_jacobian)

# Central differences (step H) of O(1..1000)-sized values: rounding ~eps |f| / H <= 1e-7 relative,
# truncation ~H^2 |f'''|; comparisons are relative to the derivative's magnitude with 1e-6, far
# below any error in a term (O(1) relative).
H = 1e-6
FD_RTOL = 1e-6
# Two closed forms of the same pixel (about 1000 px): a few ulps of 1000.
PIXEL_TOL = 1e-9


@pytest.fixture
def rng():
    return np.random.default_rng(7)


def points_in_front(rng, n=20):
    x = rng.normal(size=(n, 3))
    x[:, 2] = rng.uniform(2.0, 6.0, size=n)
    return x


def fd(fun, x, h=H):
    """Central differences of ``fun`` with respect to the last axis of ``x`` (per row)."""
    x = np.asarray(x, float)
    cols = []
    for k in range(x.shape[-1]):
        e = np.zeros(x.shape[-1])
        e[k] = h
        cols.append((fun(x + e) - fun(x - e)) / (2 * h))
    return np.stack(cols, axis=-1)


def fd_scalar(fun, a, h=H):
    return (fun(a + h) - fun(a - h)) / (2 * h)


def assert_derivative(analytic, numeric):
    scale = max(np.abs(numeric).max(), 1.0)
    np.testing.assert_allclose(analytic, numeric, atol=FD_RTOL * scale)


def test_p1_normalize_jacobian(rng):
    x = points_in_front(rng)
    assert_derivative(p1_normalize_jacobian(x), fd(p1_normalize, x))


def test_p2_normalize_jacobians(rng):
    x = points_in_front(rng)
    x[:, 2] -= 4.0  # intermediate frame: z around 0
    eta = 0.2
    J_x, J_eta = p2_normalize_jacobian(x, eta)
    assert_derivative(J_x, fd(lambda xx: p2_normalize(xx, eta), x))
    assert_derivative(J_eta, fd_scalar(lambda e: p2_normalize(x, e), eta))


@pytest.mark.parametrize("k", [(0.0, 0.0), (-0.3, 0.12)])
def test_radial_scale_jacobians(rng, k):
    m = rng.normal(size=(20, 2)) * 0.5
    scale, beta = 700.0, 0.8
    k = np.array(k)
    du_dm, du_da, du_db, du_dk = radial_scale_jacobian(m, scale, beta, k)
    assert_derivative(du_dm, fd(lambda mm: radial_scale(mm, scale, beta, k), m))
    assert_derivative(du_da, fd_scalar(lambda a: radial_scale(m, a, beta, k), scale))
    assert_derivative(du_db, fd_scalar(lambda b: radial_scale(m, scale, b, k), beta))
    assert_derivative(du_dk, fd(lambda kk: radial_scale(m, scale, beta, kk), np.broadcast_to(k, (20, 2))))


@pytest.mark.parametrize("k", [(0.0, 0.0), (-0.2, 0.05)])
def test_project_p1_jacobians(rng, k):
    x, f, pp = points_in_front(rng), 800.0, np.array([320.0, 240.0])
    du_dx, du_df, du_dk = project_p1_jacobian(x, f, k)
    assert_derivative(du_dx, fd(lambda xx: project_p1(xx, f, pp, k), x))
    assert_derivative(du_df, fd_scalar(lambda ff: project_p1(x, ff, pp, k), f))
    assert_derivative(du_dk, fd(lambda kk: project_p1(x, f, pp, kk), np.broadcast_to(k, (20, 2))))


@pytest.mark.parametrize("k", [(0.0, 0.0), (-0.2, 0.05)])
def test_project_p2_jacobians(rng, k):
    x = points_in_front(rng)
    x[:, 2] -= 4.0
    s, eta, pp = 200.0, 0.25, np.array([320.0, 240.0])
    du_dx, du_ds, du_deta, du_dk = project_p2_jacobian(x, s, eta, k)
    assert_derivative(du_dx, fd(lambda xx: project_p2(xx, s, eta, pp, k), x))
    assert_derivative(du_ds, fd_scalar(lambda ss: project_p2(x, ss, eta, pp, k), s))
    assert_derivative(du_deta, fd_scalar(lambda e: project_p2(x, s, e, pp, k), eta))
    assert_derivative(du_dk, fd(lambda kk: project_p2(x, s, eta, pp, kk), np.broadcast_to(k, (20, 2))))


@pytest.mark.parametrize("k", [(0.0, 0.0), (-0.2, 0.05)])
def test_p2_is_p1_about_a_displaced_frame(rng, k):
    # eq. 6: s = f / t_z, eta = 1 / t_z, the P2 frame sits t_z in front of the camera
    x_cam = points_in_front(rng)
    f, t_z, pp = 900.0, 4.0, np.array([300.0, 200.0])
    x_mid = x_cam - [0.0, 0.0, t_z]
    np.testing.assert_allclose(project_p2(x_mid, f / t_z, 1.0 / t_z, pp, k),
                               project_p1(x_cam, f, pp, k), atol=PIXEL_TOL)


def test_p2_without_distortion_is_eq_6_and_finite_at_eta_zero(rng):
    x = rng.normal(size=(10, 3))
    s, eta = 50.0, 0.1
    expected = s * x[:, :2] / (1 + eta * x[:, 2:3])
    np.testing.assert_allclose(project_p2(x, s, eta, [0.0, 0.0]), expected, atol=PIXEL_TOL)
    # orthography: (s x, s y) + pp, with finite derivatives
    np.testing.assert_allclose(project_p2(x, s, 0.0, [1.0, 2.0], (0.3, 0.1)), s * x[:, :2] + [1.0, 2.0],
                               atol=PIXEL_TOL)
    assert all(np.all(np.isfinite(J)) for J in project_p2_jacobian(x, s, 0.0, (0.3, 0.1)))


def test_p1_with_distortion_matches_opencv(rng):
    x = points_in_front(rng, 50)
    f, pp, k = 750.0, np.array([319.5, 239.5]), np.array([-0.25, 0.08])
    K = np.array([[f, 0, pp[0]], [0, f, pp[1]], [0, 0, 1]])
    uv, _ = cv2.projectPoints(x, np.zeros(3), np.zeros(3), K, np.array([*k, 0.0, 0.0]))
    np.testing.assert_allclose(project_p1(x, f, pp, k), uv[:, 0], atol=PIXEL_TOL)
