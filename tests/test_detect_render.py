"""Tests of the test renderer (``tests/helpers_detect.py``): the detector is judged against a
trustworthy picture only if the picture is exact."""

import numpy as np

from helpers_detect import apply_h, grid_view, intensity_centroid, render_coverage


def test_single_disc_area_and_centroid():
    # a disc of radius 7.3 px centred at (20.37, 18.81): the summed coverage is its area and the
    # coverage centroid its centre, up to the 1/16-pixel supersampling (area error ~ perimeter * 1/16^2)
    H = np.array([[1.0, 0, 20.37], [0, 1.0, 18.81], [0, 0, 1]])
    cov = render_coverage(H, [[0.0, 0.0]], 7.3, (40, 40))
    assert abs(cov.sum() - np.pi * 7.3 ** 2) < 0.05
    np.testing.assert_allclose(intensity_centroid(cov), [20.37, 18.81], atol=2e-3)


def test_grid_view_orientation_is_right_handed_towards_camera():
    # frontal view: +x (columns) to the right, +y (rows) upwards in the image (calib/target.py)
    H = grid_view(3, 3, 10.0)
    o, x, y = apply_h(H, [[0, 0], [10, 0], [0, 10]])
    assert x[0] > o[0] and abs(x[1] - o[1]) < 1e-9
    assert y[1] < o[1] and abs(y[0] - o[0]) < 1e-9
