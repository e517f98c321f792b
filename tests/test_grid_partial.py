"""calib.grid: a dot grid partly out of the image is labelled from what is seen (rendered truth)."""

import numpy as np
import pytest

from calib.calibrate import observe_images
from calib.detect import detect_dots, ellipse_centres_px
from calib.grid import label_grid
from calib.target import DotGrid
from tests.helpers_targets import dots_picture, look_at_homography, render

SIZE = (640, 480)
GRID = DotGrid(8, 10, 25.0, 12.5)


def _view(shift_mm, turn_deg=0.0):
    H = look_at_homography(500.0, SIZE, 20.0, 300.0, turn_deg, shift_mm)
    image = render(dots_picture(GRID, 6.0), 6.0, H, SIZE, noise=2.0)
    return image, ellipse_centres_px(H, GRID.points_in_obj()[:, :2], GRID.dot_radius_mm)


@pytest.mark.parametrize("shift_mm, turn_deg", [((-110.0, 0.0), 0.0), ((110.0, 0.0), 0.0),
                                                ((0.0, 75.0), 180.0)])
def test_grid_cut_by_the_image_border_is_labelled_from_what_is_seen(shift_mm, turn_deg):
    image, truth = _view(shift_mm, turn_deg)
    inside = np.all((truth > 12) & (truth < np.array(SIZE) - 13), axis=1)  # dots wholly in view
    assert 0.75 * GRID.n_dots <= inside.sum() < GRID.n_dots  # the case: partly out of view
    obs = observe_images([image], GRID)
    assert obs.status == ["found"], obs.status
    uv = obs.uv[0]
    seen = np.isfinite(uv[:, 0])
    if turn_deg == 180.0:  # the grid upside down: its labels are those of the turn nearest +x right
        uv = uv[::-1]
        seen = seen[::-1]
    assert np.all(inside[seen]) and seen.sum() == inside.sum()  # every dot in view, none else
    # labelled as the truth (a wrong offset would be a pitch, ~40 px, off); the detector's
    # centres on this rendering: measured 0.009-0.011 px max
    assert np.max(np.linalg.norm(uv[seen] - truth[seen], axis=1)) < 0.05


def test_partial_grid_needs_the_image_size_and_one_cut_side():
    image, truth = _view((-110.0, 0.0))
    dots = detect_dots(image, (2.0, 40.0))
    # without the image size the offset is not known: as before, not labelled
    assert not label_grid(dots.centres_uv, GRID, areas_px=dots.areas_px).found
    # the same dots in a much bigger image: no side is cut, so the missing columns are missing
    assert not label_grid(dots.centres_uv + 300, GRID, areas_px=dots.areas_px,
                          image_size=(1240, 1080)).found
