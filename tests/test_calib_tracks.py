"""calib.calibrate on the simulator's exact dot centroids (no images): exact recovery at zero noise,
the eccentricity correction, and seeded noise draws against the covariance."""

import numpy as np
import pytest

from calib.calibrate import CalibrationOptions, GridObservations, calibrate
from calib.target import DotGrid
from reconstruct.geometry.status import TOO_FEW_FRAMES
from turntable_sim.presets import simulate

TARGET = DotGrid(7, 7, 19.0, 9.5)
#: a wide-angle 640x480 rig: the grid ~290 px across, the eccentricity bias up to ~0.1 px
WIDE = dict(f_px=450.0, distance=300.0, tilt_deg=135.0)


def _truth(frames, **kw):
    return simulate("grid", "szeliski93-calib", frames=frames, tracks_only=True, **kw).truth


def _observations(truth, key="centroids_px", noise_px=0.0, seed=0):
    uv = np.array([[p if p is not None else [np.nan, np.nan] for p in fr] for fr in truth[key]], float)
    if noise_px:
        uv = uv + np.random.default_rng(seed).normal(0.0, noise_px, uv.shape)
    return GridObservations(TARGET, truth["image_size"], uv, ["found"] * len(uv))


def _errors(calib, truth):
    angles = np.array(calib["angles_deg"], float)
    return {"f": calib["f_px"] / truth["K"][0][0] - 1, "tilt": calib["tilt_deg"] - truth["tilt_deg"],
            "distance": calib["distance"] / truth["distance"] - 1,
            "angles_rms": float(np.sqrt(np.mean((angles - truth["angles_deg"]) ** 2)))}


@pytest.mark.parametrize("projection", ["scaled", "pinhole"])
@pytest.mark.parametrize("rig", [{}, WIDE], ids=["szeliski93", "wide"])
def test_exact_centroids_give_the_truth(projection, rig):
    truth = _truth(8, **rig)
    res = calibrate(_observations(truth), CalibrationOptions(projection=projection))
    assert res.usable, res.message
    js = res.to_json()
    e = _errors(js, truth)
    # exact ellipse centroids, corrected by the closed-form bias: only solver tolerances remain
    # (function tolerance 1e-6 of a cost near zero), so 1e-6 relative / 1e-5 degrees is loose
    assert abs(e["f"]) < 1e-6 and abs(e["distance"]) < 1e-6
    assert abs(e["tilt"]) < 1e-5 and e["angles_rms"] < 1e-5
    np.testing.assert_allclose(js["c"], truth["c"], atol=1e-3)  # mm, same argument
    assert js["rms_px"] < 1e-4


def test_without_eccentricity_correction_the_wide_rig_is_biased():
    truth = _truth(8, **WIDE)
    obs = _observations(truth)
    plain = calibrate(obs, CalibrationOptions(correct_bias=False)).to_json()
    fixed = calibrate(obs, CalibrationOptions()).to_json()
    # the uncorrected fit absorbs most of a bias of up to ~0.1 px into the camera (its residual
    # stays small) at the price of errors in f, tilt and distance far above the corrected fit's
    assert fixed["bias_passes"][0]["max_bias_px"] == 0.0
    assert fixed["bias_passes"][-1]["max_bias_px"] > 0.05
    assert fixed["bias_passes"][-1]["max_change_px"] < 1e-3
    e_plain, e_fixed = _errors(plain, truth), _errors(fixed, truth)
    for key in ("f", "tilt", "distance"):
        assert abs(e_plain[key]) > 100 * abs(e_fixed[key]), key


def test_one_frame_calibration_sets_c_inactive():
    truth = _truth(1, **WIDE)
    res = calibrate(_observations(truth, noise_px=0.05), CalibrationOptions())
    assert res.usable, res.message
    js = res.to_json()
    assert js["c"] == [0.0, 0.0, 0.0] and js["sigma"]["c"] == [0.0, 0.0, 0.0]
    assert js["angles_deg"] == [0.0]
    e = _errors(js, truth)
    # 3 sigma of the covariance: a single draw must lie within it (seeded)
    assert abs(e["f"]) * truth["K"][0][0] < 3 * js["sigma"]["f_px"]


@pytest.mark.parametrize("projection", ["scaled", "pinhole"])
def test_free_motion_recovers_the_camera(projection):
    # three tilts: views of one plane orientation alone (a turntable) leave the principal point free
    truths = [_truth(2, step_deg=30.0, **dict(WIDE, tilt_deg=tilt)) for tilt in (135.0, 120.0, 150.0)]
    uv = np.concatenate([_observations(t).uv for t in truths])
    obs = GridObservations(TARGET, truths[0]["image_size"], uv, ["found"] * len(uv))
    res = calibrate(obs, CalibrationOptions(projection=projection, motion="free", estimate_pp=True))
    assert res.usable, res.message
    js = res.to_json()
    truth = truths[0]
    # exact data; the tolerances are solver tolerances as above
    assert js["f_px"] == pytest.approx(truth["K"][0][0], rel=1e-6)
    assert js["cx"] == pytest.approx(truth["K"][0][2], abs=1e-3)
    assert js["cy"] == pytest.approx(truth["K"][1][2], abs=1e-3)
    assert js["angles_deg"] == [None] * 6
    # frame 0's pose is the camera's: with c = 0 and theta_0 = 0 it equals the table pose
    assert js["tilt_deg"] == pytest.approx(truth["tilt_deg"], abs=1e-5)
    assert js["distance"] == pytest.approx(truth["distance"], rel=1e-6)


def test_missing_frames_and_dots_are_skipped():
    truth = _truth(6, **WIDE)
    obs = _observations(truth)
    obs.uv[2] = np.nan
    obs.uv[4, :5] = np.nan
    res = calibrate(obs, CalibrationOptions())
    js = res.to_json()
    assert res.usable and js["frames_used"] == 5
    assert js["angles_deg"][2] is None and js["per_frame_rms_px"][2] is None
    assert js["angles_deg"][5] == pytest.approx(truth["angles_deg"][5], abs=1e-5)


def test_too_few_frames_is_a_status_not_an_exception():
    truth = _truth(3, **WIDE)
    obs = _observations(truth)
    obs.uv[1:] = np.nan
    res = calibrate(obs, CalibrationOptions(min_frames=2))
    assert res.status == TOO_FEW_FRAMES and not res.usable
    assert "1 of 3" in res.message


def test_noise_draws_match_the_covariance():
    """30 seeded draws of 0.2 px noise on 12 frames: residual std = injected noise, and the errors of
    f, tilt and distance scatter as the covariance predicts (bench/calibration.py: 100 draws)."""
    truth = _truth(12, step_deg=7.5, **WIDE)
    sigma_px, draws = 0.2, 30
    errors, predicted, sigma_hat = [], [], []
    for seed in range(draws):
        js = calibrate(_observations(truth, noise_px=sigma_px, seed=seed), CalibrationOptions()).to_json()
        e = _errors(js, truth)
        errors.append([e["f"] * truth["K"][0][0], e["tilt"], e["distance"] * truth["distance"]])
        predicted.append([js["sigma"]["f_px"], js["sigma"]["tilt_deg"], js["sigma"]["distance"]])
        sigma_hat.append(js["sigma_hat_px"])
    # sigma_hat: 2 * 588 residual components give ~3 % scatter per draw, 0.5 % over 30; the 3-sigma rejection trims the
    # tails (about 1 % of the 2-d norms lie beyond 3 sigma), lowering it a few per cent
    assert np.mean(sigma_hat) == pytest.approx(sigma_px, rel=0.06)
    ratio = np.sqrt(np.mean(np.square(errors), axis=0)) / np.mean(predicted, axis=0)
    # the RMS of 30 draws scatters by ~1/sqrt(60) = 13 % about the true standard deviation:
    # 0.6 .. 1.4 is a 3-sigma band and still catches a covariance off by a factor of 1.5
    assert np.all((ratio > 0.6) & (ratio < 1.4)), ratio


def test_radial_distortion_is_estimated():
    truth = _truth(8, dist=(-0.1, 0.02, 0.0, 0.0, 0.0), **WIDE)
    obs = _observations(truth)
    plain = calibrate(obs, CalibrationOptions()).to_json()
    js = calibrate(obs, CalibrationOptions(distortion="k1k2")).to_json()
    # the simulator's centroids and our correction both treat distortion to first order only, which
    # leaves ~1e-4 px and errors of ~1e-4 relative: the tolerances are 10x that
    assert js["rms_px"] < 1e-3 < 0.05 < plain["rms_px"]
    assert js["dist"][0] == pytest.approx(-0.1, abs=1e-3)
    assert js["dist"][1] == pytest.approx(0.02, abs=5e-3)
    assert js["f_px"] == pytest.approx(450.0, rel=1e-3)
    assert js["distance"] == pytest.approx(truth["distance"], rel=1e-3)


def test_dots_off_their_frames_homography_are_left_out_of_the_solve():
    """Labelled dots moved anywhere in the image (a wrong label far from its dot) are found by the
    robust homography of their frame and left out: the estimate equals the one without them."""
    truth = _truth(8)
    clean = _observations(truth, noise_px=0.3, seed=1)
    uv = clean.uv.copy()
    rng = np.random.default_rng(2)
    moved = [(j, i) for j in range(8) for i in rng.choice(TARGET.n_dots, 5, replace=False)]
    for j, i in moved:  # 10 % of the dots, at least 2 dot spacings (~60 px) from where they were
        while np.linalg.norm(uv[j, i] - clean.uv[j, i]) < 60.0:
            uv[j, i] = rng.uniform([0, 0], truth["image_size"])
    dirty = calibrate(GridObservations(TARGET, truth["image_size"], uv, clean.status))
    without = clean.uv.copy()
    for j, i in moved:
        without[j, i] = np.nan
    reference = calibrate(GridObservations(TARGET, truth["image_size"], without, clean.status))
    assert dirty.usable and reference.usable
    np.testing.assert_array_equal(np.argwhere(dirty.off_homography), sorted(moved))
    assert dirty.to_json()["off_homography"] == [5] * 8
    # the same observations go in: the same estimate, to the solver's tolerance
    assert dirty.to_json()["f_px"] == pytest.approx(reference.to_json()["f_px"], rel=1e-9)


@pytest.mark.parametrize("loss", ["huber", "cauchy"])
def test_a_robust_loss_on_clean_data_changes_the_estimate_within_its_sigma(loss):
    truth = _truth(8)
    obs = _observations(truth, noise_px=0.3, seed=4)
    plain = calibrate(obs).to_json()
    robust = calibrate(obs, CalibrationOptions(loss=loss, loss_scale_px=1.0)).to_json()
    assert robust["usable"]
    # 0.3 px noise and a 1 px scale: 1 % of the residual norms pass the bend (3.3 sigma), so the
    # estimate moves by a small part of its standard deviation; 0.5 sigma catches a loss applied
    # at the wrong scale (e.g. in units of sigma_hat) or not at all paired with a covariance
    for key in ("f_px", "tilt_deg", "distance"):
        assert abs(robust[key] - plain[key]) < 0.5 * plain["sigma"][key], key
    with pytest.raises(ValueError, match="loss must be one of"):
        CalibrationOptions(loss="l1").check()
    with pytest.raises(ValueError, match="loss_scale_px"):
        CalibrationOptions(loss_scale_px=0.0).check()


def test_a_solve_ending_at_the_mirror_camera_is_not_usable(monkeypatch):
    """f -> -f with the camera turned half round its optical axis images a plane identically: a
    solve started there stays there, and is refused (status "mirrored"), not reported as f < 0."""
    import calib.calibrate as cc
    from reconstruct.geometry.rotations import quat_from_matrix, quat_to_matrix, rz

    honest = cc.initial_values

    def mirrored(obs, frames, options):
        values = honest(obs, frames, options)
        half_turn = rz(np.pi)
        values.update(f=-values["f"], t=half_turn @ values["t"],
                      q_cam_table=quat_from_matrix(half_turn @ quat_to_matrix(values["q_cam_table"])))
        return values

    truth = _truth(8)
    obs = _observations(truth, noise_px=0.3, seed=5)
    assert calibrate(obs).usable
    monkeypatch.setattr(cc, "initial_values", mirrored)
    res = calibrate(obs)
    assert res.status == "mirrored" and not res.usable, (res.status, res.message)
    assert "f = -" in res.message
