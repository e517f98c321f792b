"""Camera models (reconstruct.geometry.cameras): OpenCV's projection, COLMAP's names and orders, derivatives
by central differences per coefficient."""

import cv2
import numpy as np
import pytest

from reconstruct.geometry import cameras

# a strongly distorted camera (every term non-zero) and points filling a wide field of view
FULL = np.array([700.0, 690.0, 310.0, 245.0, -0.3, 0.12, 0.002, -0.003, -0.02, 0.05, 0.01, -0.004])


def _points(n=40, seed=0):
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(-0.6, 0.6, (n, 2)), rng.uniform(0.8, 1.5, n)])


def test_projection_equals_cv2_projectPoints():
    x = _points()
    K = cameras.K_matrix(FULL)
    expected, _ = cv2.projectPoints(x, np.zeros(3), np.zeros(3), K, cameras.opencv_dist(FULL, 8))
    # tolerance: float64 rounding of two implementations of one formula
    np.testing.assert_allclose(cameras.project_opencv(x, FULL), expected[:, 0], atol=1e-9)


@pytest.mark.parametrize("column", range(12))
def test_jacobian_per_coefficient_central_differences(column):
    x = _points(10)
    _, du_dfull = cameras.project_opencv_jacobian(x, FULL)
    h = 1e-6 * max(1.0, abs(FULL[column]))
    plus, minus = FULL.copy(), FULL.copy()
    plus[column] += h
    minus[column] -= h
    numeric = (cameras.project_opencv(x, plus) - cameras.project_opencv(x, minus)) / (2 * h)
    # central differences: error O(h^2) of curvatures ~ pixels; 1e-5 of the column's scale
    np.testing.assert_allclose(du_dfull[..., column], numeric, atol=1e-5 * np.abs(numeric).max() + 1e-7)


@pytest.mark.parametrize("axis", range(3))
def test_jacobian_point_central_differences(axis):
    x = _points(10)
    du_dx, _ = cameras.project_opencv_jacobian(x, FULL)
    h = 1e-6
    step = np.zeros(3)
    step[axis] = h
    numeric = (cameras.project_opencv(x + step, FULL) - cameras.project_opencv(x - step, FULL)) / (2 * h)
    np.testing.assert_allclose(du_dx[..., axis], numeric, rtol=1e-6, atol=1e-5)


def test_models_map_linearly_into_the_general_coefficients():
    assert cameras.CAMERA_MODELS["OPENCV"] == ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2")
    full = cameras.full_from_params("simple_radial", [500.0, 320.0, 240.0, -0.1])
    assert full[:5].tolist() == [500.0, 500.0, 320.0, 240.0, -0.1] and not np.any(full[5:])
    for name in cameras.CAMERA_MODELS:
        n = len(cameras.CAMERA_MODELS[name])
        p = np.arange(1.0, n + 1)
        np.testing.assert_array_equal(cameras.params_from_full(name, cameras.full_from_params(name, p)), p)
    assert cameras.smallest_model(cameras.full_from_params("PINHOLE", [5.0, 6.0, 1.0, 2.0])) == "PINHOLE"


def test_a_model_refuses_what_it_cannot_hold():
    with pytest.raises(ValueError, match="fx != fy"):
        cameras.params_from_full("RADIAL", FULL)
    with pytest.raises(ValueError, match="p1"):
        cameras.params_from_full("RADIAL", np.r_[700.0, 700.0, FULL[2:]])
    with pytest.raises(ValueError, match="camera model must be one of"):
        cameras.check_model("fisheye")
    with pytest.raises(ValueError, match="skew"):
        cameras.full_from_opencv([[700, 0.5, 300], [0, 690, 240], [0, 0, 1]], [0, 0, 0, 0, 0])
    with pytest.raises(ValueError, match="0, 4, 5 or 8"):
        cameras.full_from_opencv(np.diag([700.0, 700.0, 1.0]), np.zeros(12))


def test_opencv_round_trip():
    full = cameras.full_from_opencv(cameras.K_matrix(FULL), cameras.opencv_dist(FULL))
    np.testing.assert_array_equal(full, FULL)
    assert cameras.opencv_dist(np.r_[FULL[:9], 0, 0, 0]).size == 5
