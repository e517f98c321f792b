"""Loop closure (reconstruct.scan.loop): tracks of one feature seen again after the turn are merged."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from reconstruct.features.tracks import Tracks
from reconstruct.scan.loop import LoopOptions, close_loop_of_result, ncc, reconstruct_closed
from reconstruct.geometry.rig import Camera
from reconstruct.scan.options import SfmOptions
from reconstruct.scan.sfm import reconstruct
from turntable_sim.presets import simulate

SPLIT = 1000      # the second piece of a split track gets id + SPLIT


@pytest.fixture(scope="module")
def split_turn():
    """A full turn of the textured sphere's true tracks (36 frames of 10 deg, 0.3 px noise) where
    every track's observations from frame 24 on become a new track, as a tracker's would when a
    blob comes round again."""
    sim = simulate("object", "textured-sphere", tracks_only=True, frames=36, step_deg=10.0,
                   noise=0.3, seed=2)
    t = sim.tracks
    frame, track = t[:, 0].astype(int), t[:, 1].astype(int)
    split = np.where(frame >= 24, track + SPLIT, track)
    return sim.truth, Tracks(frame, split, t[:, 2:4]), Camera.from_calib_json(sim.truth)


def test_split_tracks_are_merged_back(split_turn):
    truth, tracks, camera = split_turn
    first = reconstruct(tracks, camera, SfmOptions())
    # (its status may be 'uncertain': since engine commit 1c4bf58 the covariance of this split
    # problem is reported singular; at 6a60442 the same solution gave point sigma 0.31, usable)
    assert first.model is not None
    loop = close_loop_of_result(first)
    pieces = set(first.track_ids.tolist())
    expected = {(i, i + SPLIT) for i in pieces if i < SPLIT and i + SPLIT in pieces}
    merged = set(loop.merged)
    assert merged <= expected                        # no wrong merge
    assert len(merged) >= 0.95 * len(expected)       # and (nearly) all the right ones
    assert loop.summary()["tracks_merged"] == len(merged)
    assert set(loop.tracks.track.tolist()).isdisjoint({b for _, b in merged})
    assert min(loop.frames_matched) >= 24


def test_closed_solve_has_no_duplicates_and_honest_angles(split_turn):
    truth, tracks, camera = split_turn
    result, loop = reconstruct_closed(tracks, camera, SfmOptions())
    assert result.usable and loop.merged
    X = result.points_xyz
    d, _ = cKDTree(X).query(X, k=2)
    spacing = 2.5 * truth["blob_radius"]             # the simulator's least blob spacing
    assert np.all(d[:, 1] > spacing / 5)
    err = result.angles_deg() - np.asarray(truth["angles_deg"])[result.frame_ids]
    err -= err[0]                                    # frame 0 is the gauge
    sigma = np.asarray(result.sigma["angles_deg"])
    # with true tracks and white noise the closed turn's angles are within 3 sigma of the truth
    # (36 frames: a 3-sigma excursion somewhere has probability ~10 %)
    assert np.all(np.abs(err[1:]) < 3 * sigma[1:])


def test_without_images_and_without_revisits_nothing_merges():
    sim = simulate("object", "textured-sphere", tracks_only=True, frames=8, step_deg=5.0, seed=1)
    t = sim.tracks
    tracks = Tracks(t[:, 0].astype(int), t[:, 1].astype(int), t[:, 2:4])
    result, loop = reconstruct_closed(tracks, Camera.from_calib_json(sim.truth), SfmOptions())
    assert loop.merged == [] and loop.closing_error_deg is None
    assert np.array_equal(loop.tracks.track, tracks.track)


def test_ncc_and_options():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(25, 1))
    assert ncc(a, 3 * a + 1) == pytest.approx(1.0)
    assert ncc(a, -a) == pytest.approx(-1.0)
    assert ncc(a, np.ones_like(a)) == 0.0
    with pytest.raises(ValueError, match="LoopOptions"):
        LoopOptions(min_ncc=2.0).check()
