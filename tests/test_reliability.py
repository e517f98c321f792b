"""Reliability, a short seeded sample of bench/robustness.py (issue 9).

* A few seeded scenes per workflow inside the documented envelope (docs/reliability.md): each run
  is usable and its error is within 3x the Cramér-Rao prediction.
* Gross outliers in the tracks: with the 3-sigma rejection the 3D error stays near the clean case.
* Faulty frames in a calibration sequence (half-occluded grid, motion blur, a frame of another
  sequence): each is skipped or flagged, never silently used.

The long sweeps (hundreds of scenes) live in bench/robustness.py.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from calib.calibrate import CalibrationOptions, calibrate, observe_images
from calib.target import DotGrid
from helpers_bench import robustness
from reconstruct.geometry.status import TOO_FEW_FRAMES


def _scene(workflow, **values):
    """An in-envelope scene: 40 deg field of view, 45 deg above the table, target half the width."""
    fov = values.pop("fov_deg", 40.0)
    f_px = 0.5 * robustness.WIDTH / np.tan(np.radians(fov) / 2)
    extent = robustness.GRID_EXTENT_MM if workflow == "calibration" else robustness.SPHERE_SIZE
    scene = dict(workflow=workflow, fov_deg=fov, f_px=f_px, fill=0.5, tilt_deg=135.0,
                 distance=extent / (0.5 * 2 * np.tan(np.radians(fov) / 2)), frames=8, total_deg=40.0,
                 noise_px=0.5, dropout=0.1)
    scene.update(values)
    scene["step_deg"] = scene["total_deg"] / scene["frames"]
    assert robustness.in_envelope(scene)
    return scene


@pytest.mark.parametrize("workflow,seed,values", [
    ("calibration", 1, dict(total_deg=60.0, noise_px=0.8)),
    ("calibration", 2, dict(fov_deg=12.0, frames=5, total_deg=200.0, noise_px=0.3)),
    ("turntable", 3, dict(total_deg=40.0, noise_px=0.5)),
    ("turntable", 4, dict(fov_deg=25.0, frames=20, total_deg=280.0, noise_px=1.0, dropout=0.25)),
    ("free", 5, dict(total_deg=40.0, noise_px=0.5)),
])
def test_inside_the_envelope_errors_are_within_three_cramer_rao(workflow, seed, values):
    scene = _scene(workflow, **values)
    out = robustness.run_scene(scene, seed)
    assert out["usable"], out
    # 3x the predicted standard deviation: a correct estimator fails this in well under 1 % of
    # draws (calibration: per parameter), so a seeded draw that fails it points at a real problem
    assert out["outcome"] == "ok", out


#: two scenes of the seed-9 sweep that failed from the flat start (every angle 0; LM landed ~45
#: units off on a sphere of diameter 100, status ok): 32.6 and 30.1 degrees per frame
LARGE_STEPS = {
    "turntable": dict(workflow="turntable", fov_deg=31.97, f_px=1117.084, fill=0.715, tilt_deg=106.07,
                      distance=244.07, frames=10, total_deg=325.608, step_deg=32.561, noise_px=0.141,
                      dropout=0.287),
    "free": dict(workflow="free", fov_deg=59.662, f_px=558.053, fill=0.347, tilt_deg=109.013,
                 distance=251.05, frames=5, total_deg=150.535, step_deg=30.107, noise_px=0.256, dropout=0.18),
}


@pytest.mark.parametrize("workflow,seed", [("turntable", 1004), ("free", 2002)])
def test_large_steps_converge_from_the_pairs_start(workflow, seed):
    out = robustness.run_scene(LARGE_STEPS[workflow], seed)
    assert out["angle_start"] == "pairs", out
    # the same 3x Cramér-Rao criterion as inside the envelope
    assert out["outcome"] == "ok", out


#: two in-envelope scenes of the seed-10 check that were confident wrong answers: the reflection was
#: kept with observations behind the camera (camera 69 deg above the table), and a first window of
#: 5 frames over 6.6 deg chose the wrong depth (free motion)
FIXED_INSIDE = {
    "turntable": dict(workflow="turntable", fov_deg=52.761, f_px=645.194, fill=0.638, tilt_deg=158.656,
                      distance=200.0, frames=19, total_deg=273.815, step_deg=14.411, noise_px=0.665,
                      dropout=0.246),
    "free": dict(workflow="free", fov_deg=42.584, f_px=821.104, fill=0.262, tilt_deg=155.778,
                 distance=489.769, frames=21, total_deg=27.889, step_deg=1.328, noise_px=0.56, dropout=0.214),
}


@pytest.mark.parametrize("workflow,seed", [("turntable", 1064), ("free", 2177)])
def test_depth_check_prefers_the_front_and_regrows_an_undecided_first_window(workflow, seed):
    out = robustness.run_scene(FIXED_INSIDE[workflow], seed)
    assert out["outcome"] == "ok", out


def test_a_depth_branch_that_rejects_the_observations_against_it_does_not_win():
    """Free motion, the sphere ~90 px across (distance 1000), 8 frames over 32 deg, 0.5 px, seed 9:
    the depth-reversed branch's 3-sigma pass rejected 3 observations the right branch fits (at
    2.3-2.5 sigma); compared over the observations neither rejected it looked 9.7 in chi-square
    better and was kept, 32 units off on a sphere of 100 with status ok. Each branch now pays the
    threshold for what it rejected: the gap is 7.5, within AMBIGUOUS_CHI2, and the result says so."""
    scene = _scene("free", distance=1000.0, total_deg=32.0, noise_px=0.5, dropout=0.0)
    out = robustness.run_scene(scene, 9)
    # the branch kept is the reflection (31.7 off; the other 3.4): the only right answer is the refusal
    assert out["outcome"] == "refused" and out["status"] == "ambiguous", out


def test_the_scan_prediction_matches_the_scatter():
    """The Cramér-Rao prediction the sweep judges by is itself right: over 6 seeded draws of one
    turntable scene the RMS of the 3D error is close to the predicted one."""
    scene = _scene("turntable", total_deg=40.0, noise_px=0.5, dropout=0.0)
    runs = [robustness.run_scene(scene, seed) for seed in range(6)]
    err = np.sqrt(np.mean([r["err3d"] ** 2 for r in runs]))
    pred = np.sqrt(np.mean([r["predicted"] ** 2 for r in runs]))
    # 6 draws of an RMS over ~150 point coordinates after alignment: the ratio scatters by ~10 %;
    # 0.6 .. 1.5 still catches a prediction off by a factor of 2 (e.g. a missing sigma scaling)
    assert 0.6 < err / pred < 1.5, (err, pred)


@pytest.mark.parametrize("seed", range(4))
def test_free_motion_stops_at_the_minimum_a_start_at_the_truth_finds(seed):
    """From the flat start the free-motion solve (depth probe, reflection, 3-sigma rejection) ends
    at the cost a polish started at the true points and motion ends at: its error is that of the
    estimator, not of stopping early or of another basin (measured over 230 draws of the 8-frame 4
    deg sphere: the largest gap 1.5e-6 of the cost)."""
    from reconstruct.scan.sfm import reconstruct
    scene = _scene("free", total_deg=32.0, noise_px=0.5, dropout=0.0)
    tracks, camera, sim = robustness.scan_case(scene, seed)
    options = robustness.scan_options(scene, "free")
    res = reconstruct(tracks, camera, options)
    polish = reconstruct(tracks, camera, options, start=robustness.truth_params(res, sim.truth))
    assert res.usable and polish.usable, (res.message, polish.message)
    costs = [0.5 * np.sum(r.model.evaluate(r.params, jacobians=False).residuals[~r.rejected] ** 2)
             for r in (res, polish)]
    # 1e-5 of the cost (ten function tolerances) is a chi-square gap of 2e-5 * ~kN/2 ~ 0.02 at the
    # stated noise: a solve stopped a noise-sized distance short, or in another minimum, is ~1 or more
    assert abs(costs[0] - costs[1]) < 1e-5 * costs[1], costs


def test_ten_percent_track_outliers_are_rejected():
    scene = _scene("turntable", total_deg=60.0, frames=12, noise_px=0.5)
    clean = robustness.run_scan(scene, 0, "turntable")
    dirty = robustness.run_scan(scene, 0, "turntable", outliers=0.10)
    plain = robustness.run_scan(scene, 0, "turntable", outliers=0.10, reject=False)
    assert clean["usable"] and dirty["usable"]
    # without the rejection the 10-50 px outliers stay in the fit: the verdict's fit check refuses it
    assert not plain["usable"] and plain["status"] == "poor_fit"
    assert dirty["rejected"] >= 0.8 * dirty["outlier_rows"]  # most of the 10-50 px outliers go
    # one seeded draw: the error after rejection stays within 1.5x the clean one (the sweep's RMS over
    # seeds is the 1.2x measure, docs/reliability.md), and well below the unrejected error
    assert dirty["err3d"] < 1.5 * clean["err3d"], (dirty["err3d"], clean["err3d"])
    assert plain["err3d"] > dirty["err3d"]  # and the rejection is what keeps it there


def test_a_point_the_rejection_leaves_unchecked_is_not_reported():
    # the outlier sweep's scene, seed 3, 5 % outliers: a track of 3 observations, one an outlier,
    # kept 1 after the 3-sigma pass and stayed 42 units off, an RMS of 8.4 over 30 points (clean:
    # 0.77), reported usable; points left with fewer than three observations after losing some
    # are now dropped
    scene = robustness.OUTLIER_SCENES["turntable"]
    clean = robustness.run_scan(scene, 3, "turntable")
    dirty = robustness.run_scan(scene, 3, "turntable", outliers=0.05)
    assert dirty["usable"] and "not reported" in dirty["message"]
    # one seeded draw: 1.5x the clean error, as for the 10 % row above
    assert dirty["err3d"] < 1.5 * clean["err3d"], (dirty["err3d"], clean["err3d"])


# -- faulty frames in a calibration sequence ------------------------------------------------------------

TARGET = DotGrid(7, 7, 19.0, 9.5)
RIG = dict(f_px=240.0, image_size=(320, 240), distance=300.0, tilt_deg=135.0, step_deg=10.0, image_noise=0.5)


@pytest.fixture(scope="module")
def faulty_calibration():
    """Six rendered frames: 1 with half the grid covered, 2 motion-blurred (25 px), 4 replaced by
    a frame of another sequence (tilt 120 deg, 25 deg steps)."""
    images, truth = faulty_images()
    obs = observe_images(images, TARGET, motion="turntable")
    result = calibrate(obs, CalibrationOptions())
    return obs, result, truth


def faulty_images():
    """The six images of :func:`faulty_calibration` and the truth of the sequence."""
    from turntable_sim.presets import simulate
    sim = simulate("grid", "szeliski93-calib", frames=6, **RIG)
    other = simulate("grid", "szeliski93-calib", frames=6, **dict(RIG, tilt_deg=120.0, step_deg=25.0))
    images = [im.copy() for im in sim.images]
    images[1][:, :160] = 255
    images[2] = cv2.blur(images[2], (1, 25))
    images[4] = other.images[4]
    return images, sim.truth


def test_half_occluded_and_blurred_frames_are_skipped_and_say_why(faulty_calibration):
    obs, result, _ = faulty_calibration
    assert result.usable
    js = result.to_json()
    for j in (1, 2):
        assert obs.status[j].startswith("not found"), obs.status
        assert js["angles_deg"][j] is None


def test_good_frames_around_the_faults_keep_their_angles(faulty_calibration):
    _, result, truth = faulty_calibration
    js = result.to_json()
    # 0.5-grey-level images: angles to ~0.01 deg (test_calib_cli.py); 0.1 deg is a wrong frame's
    # error divided by a hundred
    for j in (0, 3):
        assert js["angles_deg"][j] == pytest.approx(truth["angles_deg"][j], abs=0.1)


def test_a_frame_of_another_sequence_is_flagged(faulty_calibration):
    obs, result, truth = faulty_calibration
    assert result.usable
    js = result.to_json()
    # rejected with its reason in calib.json, and not used
    assert js["frame_status"][4].startswith("rejected: no turntable turn of frame 3"), js["frame_status"]
    assert js["angles_deg"][4] is None
    # the next frame is tracked from the last good one (3), not from the foreign one: its labels
    # are not turned by 90 degrees (which gave -40 for 50); 0.1 deg as above
    assert js["angles_deg"][5] == pytest.approx(truth["angles_deg"][5], abs=0.1)



# -- gross outliers in the dot detections --------------------------------------------------------------

@pytest.mark.parametrize("corruption", ["blobs", "spurious", "swaps"])
def test_ten_percent_bad_dots_leave_the_calibration_near_the_clean_one(corruption):
    """10 % spurious blobs among the detections (labelled through calib.grid.track_grid), or 10 %
    of the labelled dots moved anywhere or swapped with a neighbour: the calibration stays within
    3 of its standard deviations of the truth, as the clean one does (bench: docs/reliability.md)."""
    scene = robustness.OUTLIER_SCENES["calibration"]
    clean = robustness.run_calibration(scene, 0)
    dirty = robustness.run_calibration(scene, 0, **{corruption: 0.10})
    assert clean["usable"] and dirty["usable"], dirty
    # within 3 of the clean case's standard deviations per parameter, as in the envelope test (the
    # dirty run's own sigma would not do: outliers left in inflate it); the unscreened
    # least-squares solve of the same spurious labels (below) misses this by hundreds
    assert max(_in_clean_sigmas(dirty, clean)) < 3.0, _in_clean_sigmas(dirty, clean)


def _in_clean_sigmas(run, clean):
    return [abs(run["errors"][k]) / clean["sigma"][k] for k in clean["sigma"]]


def test_without_screening_spurious_labels_spoil_the_least_squares_solve():
    """The same 10 % spurious labels left to a least-squares solve without rejection: the error is
    far beyond 3 clean sigmas, so the test above measures the screening, not an easy draw."""
    scene = robustness.OUTLIER_SCENES["calibration"]
    clean = robustness.run_calibration(scene, 0)
    plain = robustness.run_calibration(scene, 0, spurious=0.10, reject=False, screen=False)
    assert not plain["usable"] or max(_in_clean_sigmas(plain, clean)) > 10.0, plain


def test_a_foreign_first_frame_is_rejected_and_the_rest_used():
    """The check trusts the first labelled frame: when that one is of another sequence, every
    later frame is rejected against it; the sequence is then tracked again without it, and the
    five right frames calibrate, the first one rejected with its reason."""
    from calib.calibrate import GridObservations
    from calib.grid import track_grid
    from turntable_sim.presets import simulate

    def centroids(**rig):
        sim = simulate("grid", "szeliski93-calib", frames=6, tracks_only=True, **rig)
        return [np.array([p for p in fr if p is not None], float) for fr in sim.truth["centroids_px"]], sim.truth

    frames, truth = centroids(**RIG)
    frames[0] = centroids(**dict(RIG, tilt_deg=120.0))[0][0]
    labels = track_grid(frames, TARGET, turntable=True)
    assert labels[0].status.startswith("rejected: the 5 frames found without it"), labels[0].status
    assert all(lab.found for lab in labels[1:]), [lab.status for lab in labels]
    # tracked in one labelling from frame 1 on: a 90-degree slip would show as a 90-degree jump
    uv = np.array([lab.uv if lab.found else np.full((TARGET.n_dots, 2), np.nan) for lab in labels])
    result = calibrate(GridObservations(TARGET, RIG["image_size"], uv, [lab.status for lab in labels]))
    assert result.usable, result.message
    steps = np.diff(np.array(result.to_json()["angles_deg"][1:], float))
    # exact centroids, no noise: the 10-degree steps to the solver's tolerance; 0.01 deg is far
    # below a slipped labelling's 90 degrees
    np.testing.assert_allclose(steps, np.diff(truth["angles_deg"][1:]), atol=0.01)


def test_when_most_frames_are_rejected_the_calibration_says_so():
    """Frames rejected as no turntable turn are counted in the refusal's message (here all but
    the first two, as if the grid had been moved on the table after them)."""
    from calib.calibrate import GridObservations

    status = ["found", "tracked"] + ["rejected: no turntable turn of frame 1 (...)"] * 4
    uv = np.full((6, TARGET.n_dots, 2), np.nan)
    uv[:2] = TARGET.points_in_obj()[:, :2] + 160.0  # any two labelled frames
    result = calibrate(GridObservations(TARGET, RIG["image_size"], uv, status),
                       CalibrationOptions(min_frames=3))
    assert result.status == TOO_FEW_FRAMES and not result.usable
    assert "found in 2 of 6 images (4 more rejected as no turntable turn" in result.message
