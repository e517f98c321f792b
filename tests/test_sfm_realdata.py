"""Turntable SfM on real tracks: the Oxford dinosaur (36 views about 10 degrees apart)."""

from pathlib import Path

import numpy as np
import pytest

from reconstruct.geometry.rig import Camera
from reconstruct.scan.options import SfmOptions
from reconstruct.scan.sfm import reconstruct
from reconstruct.features.tracks import Tracks

DINO = Path(__file__).resolve().parents[1].parent / "shared" / "realdata" / "oxford_dinosaur"


def test_dinosaur_first_six_views_with_the_camera_estimated_from_the_guess():
    if not (DINO / "viff.xy").is_file():
        pytest.skip(f"Oxford dinosaur tracks not found at {DINO}")
    a = np.loadtxt(DINO / "viff.xy")
    track, frame = np.nonzero(a[:, 0::2] >= 0)
    keep = frame < 6
    track, frame = track[keep], frame[keep]
    # this copy stores (row, column) pairs (PROVENANCE.txt)
    tracks = Tracks(frame, track, np.c_[a[track, 2 * frame + 1], a[track, 2 * frame]])
    res = reconstruct(tracks, Camera.guess((720, 576)), SfmOptions(mode="turntable", refine_camera=True))
    assert res.usable, res.message
    steps = np.abs(np.diff(res.angles_deg()))
    # Oxford's cameras: 9.987 +- 0.04 deg per step; 5 steps from ~700 short tracks with f, tilt
    # and distance estimated too: 0.3 deg (measured spread ~0.1 deg)
    np.testing.assert_allclose(steps, 9.987, atol=0.3)
    assert res.median_error_px() < 0.3          # Oxford's own cameras: median 0.21 px
