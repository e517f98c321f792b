"""calib.calibrate on real photos: BoofCV's Sony DSC-HX5V dot grid (8x10 dots, 25 mm pitch), hand-held."""

from pathlib import Path

import numpy as np
import pytest

from calib.calibrate import CalibrationOptions, calibrate, observe_images
from calib.io import list_images, read_images
from calib.target import DotGrid

REALDATA = Path(__file__).resolve().parents[1].parent / "shared" / "realdata"
PHOTOS = REALDATA / "boofcv_sony_dsc_hx5v" / "Sony_DSC-HX5V_CircleRegular"


@pytest.fixture(scope="module")
def observations():
    if not PHOTOS.is_dir():
        pytest.skip(f"real data not found at {PHOTOS}")
    paths = list_images(PHOTOS)[:3]  # three views keep the test fast; bench/calibration.py uses all six
    # the dots are 9-17 px in radius in these photos: a narrower search range than the default
    # (2, 40) px halves the detection time and finds the same dots
    return observe_images(read_images(paths), DotGrid(8, 10, 25.0, 15.0), radius_range_px=(5.0, 25.0),
                          image_paths=[str(p) for p in paths])


def test_boofcv_dots_are_found_and_labelled(observations):
    assert len(observations.frames_found()) == 3, observations.status
    # a right labelling fits one homography to lens distortion plus noise (< 2 px on these photos);
    # a wrong one is off by a dot spacing (~30 px)
    for labels in observations.labels:
        assert labels.n_labelled == 80 and labels.rms_px < 2.0


def test_boofcv_hand_held_calibration(observations):
    res = calibrate(observations, CalibrationOptions(motion="free", estimate_pp=True, distortion="k1k2"))
    assert res.usable, res.message
    js = res.to_json()
    # no reference intrinsics exist for this set (PROVENANCE.txt); OpenCV's own findCirclesGrid +
    # calibrateCamera on the same photos (bench/calibration.py boofcv, 2026-12-20) gives f 442.3 /
    # 447.2 px (default / tuned blob detector), cx 315.0 / 317.2, cy 246.6 / 245.3 (ours: 449.6,
    # 318.0, 245.5): 4 % and 20 px are far outside both methods' standard deviations (~1 px) yet
    # catch a wrong model or labelling
    assert js["f_px"] == pytest.approx(445.0, rel=0.04)
    assert abs(js["cx"] - 316.0) < 20 and abs(js["cy"] - 246.0) < 20
    assert js["rms_px"] < 1.0  # real detections on 640x480 JPEGs: about 0.5 px
    assert np.isfinite(js["sigma"]["f_px"]) and 0 < js["sigma"]["f_px"] < 10


def test_boofcv_dots_name_what_the_square_pixel_model_lacks(observations):
    # the model used so far leaves a pattern in the residuals (the 3-sigma pass rejected it as
    # outliers): measured on these 3 views fx != fy and tangential terms explain 11 and 12 % of
    # the residual sum of squares (the test's threshold is 5 %); OpenCV's model leaves none
    res = calibrate(observations, CalibrationOptions(motion="free", estimate_pp=True, distortion="k1k2"))
    assert {e["term"] for e in res.model_error if e["significant"]} == {"fx != fy", "tangential distortion"}
    assert any("fx != fy" in w for w in res.warnings)
    res = calibrate(observations, CalibrationOptions(motion="free", camera_model="OPENCV"))
    assert res.usable and not [e for e in res.model_error if e["significant"]]
    js = res.to_json()
    assert js["fx"] - js["fy"] == pytest.approx(2.7, abs=2.0)  # measured 2.7 px here, 2.5 on all six
