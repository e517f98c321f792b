"""The scan verdict (reconstruct.scan.verdict): fit, support per frame, honest sigmas, turn consistency,
and the command writing a refused scan (issue 14)."""

import json

import numpy as np
import pytest

from reconstruct.features.tracks import write_tracks
from reconstruct.scan.cli import EXIT_NOT_USABLE, EXIT_OK, main
from reconstruct.scan.options import SfmOptions
from reconstruct.scan.sfm import reconstruct
from reconstruct.scan.sigmas import fitted_noise
from reconstruct.scan.verdict import (INCONSISTENT_TURN, POOR_FIT, TOO_MANY_REJECTED, assess_points,
                                      fit_figures, fit_refusal, frame_support, split_half_ratio,
                                      turn_consistency)
from test_sfm import sim_case as sfm_case


def sim_case(noise=0.5, seed=0, **overrides):
    """The paper's sphere test (tests/test_sfm.py's ``sim_case``): ``(tracks, camera, truth)``."""
    tracks, camera, truth, _, _ = sfm_case(noise=noise, seed=seed, **overrides)
    return tracks, camera, truth


def test_fit_at_its_noise_passes_and_far_above_it_is_refused():
    rng = np.random.default_rng(0)
    used = np.ones(2000, bool)
    honest = fit_figures(rng.normal(size=(2000, 2)), used, 100, 1.0)
    # chi2/dof of 3900 degrees of freedom: 1 +- 0.023 (1 sigma)
    assert honest["chi2_dof"] == pytest.approx(1.0, abs=0.1) and fit_refusal(honest) is None
    loud = fit_figures(2.0 * rng.normal(size=(2000, 2)), used, 100, 0.5)
    assert loud["fitted_sigma_px"] == pytest.approx(1.0, rel=0.1)
    assert fit_refusal(loud)[0] == POOR_FIT
    half = np.arange(2000) % 2 == 0
    assert fit_refusal(fit_figures(rng.normal(size=(2000, 2)), half, 100, 1.0))[0] == TOO_MANY_REJECTED


def test_frames_on_few_or_clustered_points_get_no_angle():
    rng = np.random.default_rng(1)
    iframe, ipoint, uv = [], [], []
    for j, (n, extent) in enumerate([(40, 200), (40, 200), (3, 200), (40, 5), (40, 200)]):
        iframe += [j] * n
        ipoint += list(range(n))
        uv.append(rng.uniform(-extent, extent, size=(n, 2)) + 300)
    iframe, ipoint, uv = np.array(iframe), np.array(ipoint), np.concatenate(uv)
    out = frame_support(iframe, ipoint, uv, np.ones(iframe.size, bool), 5, "turntable")
    assert set(out) == {2, 3} and "3 points" in out[2] and "cluster" in out[3]
    fixed = np.array([False, False, True, False, False])
    assert set(frame_support(iframe, ipoint, uv, np.ones(iframe.size, bool), 5, "turntable", fixed)) == {3}


def test_turn_consistency_takes_a_spike_away_and_keeps_a_change_of_pace():
    ids = np.arange(20)
    angles = np.r_[0.0, 5.0 + 7.8 * np.arange(19)] + np.random.default_rng(2).normal(0, 0.05, 20)
    sigma = np.full(20, 0.05)
    off, reverse, fig = turn_consistency(angles, sigma, ids, np.ones(20, bool))
    assert off == {} and reverse == []           # the first step is 5 deg, then 7.8: a change of pace
    assert len(fig["steps_off"]) == 1
    spiked = angles.copy()
    spiked[9] += 4.0
    off, reverse, _ = turn_consistency(spiked, sigma, ids, np.ones(20, bool))
    assert set(off) == {9} and reverse == []
    back = angles.copy()
    back[12:] -= 10.0                            # the turn goes back 2.2 deg between frames 11 and 12
    _, reverse, _ = turn_consistency(back, sigma, ids, np.ones(20, bool))
    assert reverse == [(11, 12)]


def test_simulated_scan_is_usable_and_its_split_half_ratio_is_one():
    tracks, camera, _ = sim_case(noise=0.5, seed=3, frames=12, step_deg=5.0)
    res = reconstruct(tracks, camera, SfmOptions(sigma_px=0.5))
    v = assess_points(res)
    assert v.usable, v.reasons
    assert v.figures["chi2_dof"] == pytest.approx(1.0, abs=0.2)
    # the ratio over 11 frames of chi(1)-like terms: 1 +- ~0.25; a factor 2 would be dishonest
    ratio = split_half_ratio(res.model, res.params, ~res.rejected,
                             fitted_noise(res.model, res.params, res.rejected))
    assert 0.6 < ratio < 1.5


def test_a_wrong_stated_noise_is_a_poor_fit_and_the_command_still_writes_scan_json(tmp_path, capsys):
    tracks, camera, truth = sim_case(noise=2.0, seed=4, frames=12, step_deg=5.0)
    (tmp_path / "in").mkdir()
    write_tracks(tmp_path / "in" / "tracks.csv", tracks)
    calib = tmp_path / "in" / "calib.json"
    calib.write_text(json.dumps({k: truth[k] for k in ("K", "dist", "q_cam_table", "t", "image_size")}))
    out = tmp_path / "scan"
    code = main([str(tmp_path / "in" / "tracks.csv"), "--out", str(out), "--calibration", str(calib),
                 "--sigma", "0.5", "--quiet", "--report", str(tmp_path / "report")])
    err = capsys.readouterr().err
    assert code == EXIT_NOT_USABLE and "poor fit" in err and len(err.strip().splitlines()) == 1
    scan = json.loads((out / "scan.json").read_text())
    assert scan["usable"] is False and scan["status"] == POOR_FIT
    assert scan["verdict"]["reasons"][0].startswith("poor fit") and len(scan["points"]) > 50
    assert not (out / "points.ply").exists()      # the exports are for usable scans only
    html = (tmp_path / "report" / "report.html").read_text()
    assert "poor fit" in html
    # stated right, the same tracks are usable
    code = main([str(tmp_path / "in" / "tracks.csv"), "--out", str(tmp_path / "scan2"),
                 "--calibration", str(calib), "--sigma", "2", "--quiet"])
    assert code == EXIT_OK
    assert json.loads((tmp_path / "scan2" / "scan.json").read_text())["verdict"]["usable"] is True


def test_turn_against_itself_is_refused():
    angles = np.r_[0.0, 5.0, 10.0, 15.0, 2.0, 7.0, 12.0]
    _, reverse, _ = turn_consistency(angles, np.full(7, 0.1), np.arange(7), np.ones(7, bool))
    assert reverse == [(3, 4)] and INCONSISTENT_TURN == "inconsistent_turn"
