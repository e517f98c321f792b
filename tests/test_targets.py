"""calib.target's other targets and calib.finders (OpenCV's detectors) against rendered truth."""

import numpy as np
import pytest

from calib.detect import apply_homography, ellipse_centres_px
from calib.finders import find_in_images, find_target, grid_symmetries
from calib.target import (AsymmetricCircleGrid, CharucoBoard, Chessboard, CircleGrid, DotGrid,
                          make_target, parse_dictionary)
from tests.helpers_targets import (charuco_picture, chessboard_picture, dots_picture,
                                   look_at_homography, render)

SIZE = (640, 480)


def test_points_follow_the_object_frame():
    board = Chessboard(4, 6, 30.0)
    p = board.points_in_obj()
    assert p.shape == (24, 3)
    np.testing.assert_allclose(p.mean(axis=0), 0.0, atol=1e-12)
    np.testing.assert_allclose(p[board.index(0, 1)] - p[board.index(0, 0)], [30, 0, 0])
    a = AsymmetricCircleGrid(5, 3, 10.0, 5.0).points_in_obj()
    np.testing.assert_allclose(a[3] - a[0], [10, 10, 0])  # row 1 shifted by one pitch, one pitch up
    np.testing.assert_allclose(a[1] - a[0], [20, 0, 0])  # two pitches along a row
    ch = CharucoBoard(5, 7, 30.0, 22.0, "5x5_100")
    assert (ch.rows, ch.cols, ch.n_dots) == (4, 6, 24)
    # OpenCV's corner ids run along the first row down the printed board: our top row
    cv_xy = ch.opencv_board().getChessboardCorners()[:, :2]
    ours = ch.points_in_obj()[ch.point_of_opencv_id(np.arange(24)), :2]
    np.testing.assert_allclose(ours[:, 0] - ours[0, 0], cv_xy[:, 0] - cv_xy[0, 0], atol=1e-4)
    np.testing.assert_allclose(ours[:, 1] - ours[0, 1], -(cv_xy[:, 1] - cv_xy[0, 1]), atol=1e-4)


def test_symmetries_of_each_target():
    assert len(grid_symmetries(Chessboard(4, 6, 1.0).points_in_obj()[:, :2])) == 4
    assert len(grid_symmetries(Chessboard(5, 5, 1.0).points_in_obj()[:, :2])) == 8
    # OpenCV's asymmetric grid (odd rows): the identity and the mirror across the middle row,
    # which turns z away from the camera, so its labelling in a view is unique
    assert len(grid_symmetries(AsymmetricCircleGrid(11, 4, 1.0, 0.5).points_in_obj()[:, :2])) == 2


@pytest.mark.parametrize("kwargs, message", [
    (dict(kind="charuco", grid=(5, 7), pitch_mm=30.0), "dictionary"),
    (dict(kind="charuco", grid=(20, 20), pitch_mm=30.0, dictionary="4X4_50"), "markers"),
    (dict(kind="charuco", grid=(5, 7), pitch_mm=30.0, marker_mm=30.0, dictionary="4X4_50"), "marker_mm"),
    (dict(kind="chessboard", grid=(1, 6), pitch_mm=30.0), "rows"),
    (dict(kind="asymmetric-circles", grid=(11, 4), pitch_mm=10.0, dot_diameter_mm=15.0), "touch"),
    (dict(kind="asymmetric-circles", grid=(6, 4), pitch_mm=10.0), "odd number of rows"),
    (dict(kind="hexagons", grid=(4, 11), pitch_mm=10.0), "unknown target"),
])
def test_bad_targets_are_refused(kwargs, message):
    kind, grid, pitch = kwargs.pop("kind"), kwargs.pop("grid"), kwargs.pop("pitch_mm")
    with pytest.raises(ValueError, match=message):
        make_target(kind, grid, pitch, **kwargs)


def test_dictionary_names():
    assert parse_dictionary("dict_5x5_100") == parse_dictionary("5X5_100") == "5X5_100"
    with pytest.raises(ValueError, match="ArUco dictionary"):
        parse_dictionary("5X5_99")


def _views():
    """Three seeded oblique views (turned, tilted, shifted) of a target at 300-400 mm."""
    rng = np.random.default_rng(5)
    return [look_at_homography(600.0, SIZE, tilt, dist, turn, rng.uniform(-15, 15, 2))
            for tilt, dist, turn in ((25.0, 400.0, 10.0), (-35.0, 380.0, -20.0), (40.0, 420.0, 30.0))]


def test_chessboard_corners_and_labels_against_truth():
    board = Chessboard(4, 6, 30.0)
    pic = chessboard_picture(board, 10.0)
    views = _views()
    images = [render(pic, 10.0, H, SIZE, noise=2.0, seed=k) for k, H in enumerate(views)]
    uv, status = find_in_images(images, board)
    assert status == ["found"] * 3
    for H, uv_j in zip(views, uv):
        truth = apply_homography(H, board.points_in_obj()[:, :2])
        err = np.linalg.norm(uv_j - truth, axis=1)
        # labels as the truth's (+x to the right); sub-pixel corners on a 4x supersampled,
        # noise-2 rendering: measured 0.03-0.09 px max (mean 0.01-0.04)
        assert err.max() < 0.15, err.max()


def test_circle_grids_against_truth():
    for grid in (CircleGrid(5, 7, 25.0, 12.5), AsymmetricCircleGrid(11, 4, 10.0, 7.0)):
        pic = dots_picture(grid, 8.0)
        for k, H in enumerate(_views()):
            uv, status = find_target(render(pic, 8.0, H, SIZE, noise=2.0, seed=k), grid)
            assert status == "found", (grid.kind, k, status)
            truth = ellipse_centres_px(H, grid.points_in_obj()[:, :2], grid.dot_radius_mm)
            err = np.linalg.norm(uv - truth, axis=1)
            # OpenCV's blob centres against the ellipse centres (what a centroid measures):
            # measured 0.035-0.056 px max (mean 0.02-0.03)
            assert err.max() < 0.15, (grid.kind, k, err.max())


def test_charuco_partly_out_of_view_gives_the_corners_seen():
    board = CharucoBoard(5, 7, 30.0, 22.0, "5X5_100")
    pic = charuco_picture(board, 10.0)
    H = look_at_homography(600.0, SIZE, 25.0, 350.0, 10.0, (-110.0, 0.0))  # the left part cut off
    uv, status = find_target(render(pic, 10.0, H, SIZE, noise=2.0), board)
    seen = np.isfinite(uv[:, 0])
    truth = apply_homography(H, board.points_in_obj()[:, :2])
    inside = np.all((truth > 5) & (truth < np.array(SIZE) - 5), axis=1)
    assert status == "found" and 6 <= seen.sum() < board.n_dots
    assert not np.any(seen & ~inside)  # nothing reported that is out of the picture
    err = np.linalg.norm(uv[seen] - truth[seen], axis=1)
    # OpenCV's interpolated, cornerSubPix-refined corners: measured 0.15-0.18 px max (mean
    # 0.06-0.07) with the board shifted by 90-110 mm, twice the chessboard's on the same rendering
    assert err.max() < 0.3, err.max()


def test_a_frame_without_the_target_says_why():
    uv, status = find_target(np.full((480, 640), 200, np.uint8), Chessboard(4, 6, 30.0))
    assert status.startswith("not found") and np.isnan(uv).all()
