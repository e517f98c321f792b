"""The 3-sigma rejection pass pinned by its value, not only its existence (issue 18).

Every expected answer here is computed in the test from the rule as the paper states it (reject an
observation whose residual exceeds 3 standard deviations of the noise), not by calling the engine's
own ``rejection`` / ``robust_sigma``: for 2-D Gaussian noise of standard deviation ``sigma`` the
residual norm is Rayleigh-distributed, its median is ``sigma * sqrt(2 ln 2)`` and the chance that it
exceeds ``k sigma`` is ``exp(-k^2 / 2)`` (1.11 % for ``k = 3``). Both solvers run with the engine's
default options, so a change of the default threshold is caught as well as a change of the rule.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from calib.calibrate import CalibrationOptions, GridObservations, calibrate
from calib.target import DotGrid
from reconstruct.engine import SolveOptions, solve
from reconstruct.geometry.model import TurntableModel, recommended_masks
from reconstruct.geometry.rotations import quat_from_scipy
from reconstruct.scan.options import SfmOptions
from reconstruct.scan.stages import bad_tracks
from turntable_sim.presets import simulate

#: the paper's threshold (section 4.2), in standard deviations of the noise
PAPER_K = 3.0
#: median of the Rayleigh distribution (unit sigma): the norm of a 2-D unit Gaussian
RAYLEIGH_MEDIAN = np.sqrt(2.0 * np.log(2.0))


def rayleigh_tail(k: float) -> float:
    """P(|n| > k sigma) for a 2-D Gaussian n of standard deviation sigma per axis."""
    return float(np.exp(-0.5 * k * k))


def turntable_scene(n_points, n_frames, seed):
    """``(blank model, truth, model keywords)``: points in a 100-unit cube seen in every frame, 10
    degrees apart, by a camera 45 degrees above the table 400 units away (f 800 px)."""
    xyz = np.random.default_rng(seed).uniform(-50, 50, (n_points, 3))
    ip, jf = (a.ravel() for a in np.meshgrid(np.arange(n_points), np.arange(n_frames), indexing="ij"))
    kw = dict(n_points=n_points, n_frames=n_frames)
    blank = TurntableModel(ip, jf, np.zeros((ip.size, 2)), **kw)
    truth = blank.initial_params(xyz, theta=np.radians(np.arange(n_frames) * 10.0),
                                 q_cam_table=quat_from_scipy(Rotation.from_euler("x", 135, degrees=True)),
                                 t=[0.0, 0.0, 400.0], f=800.0, pp=[320.0, 240.0], c=[1.0, 2.0, 0.0])
    return blank, truth, kw


def masked_model(blank, uv, sigma_px, scenario, kw, truth=None):
    """The model of observations ``uv`` with the gauge-fixing masks of ``scenario``."""
    plain = TurntableModel(blank.ipoint, blank.iframe, uv, sigma_px=sigma_px, **kw)
    masks = recommended_masks(plain, scenario, truth)
    return TurntableModel(blank.ipoint, blank.iframe, uv, sigma_px=sigma_px, point_active=masks[0],
                          frame_active=masks[1], global_active=masks[2], **kw)


def known_points_problem(noise_px: np.ndarray, n_points=300, n_frames=10, sigma_px=0.5, seed=0):
    """A calibration-like problem (points known, camera and turntable angles estimated): ``noise_px
    (n_points * n_frames, 2)`` is added to the exact projections. With points known the pass rejects
    every candidate of a round, so the rule can be checked observation by observation. Returns
    ``(model, truth)``; the truth is the start."""
    blank, truth, kw = turntable_scene(n_points, n_frames, seed)
    return masked_model(blank, blank.project(truth) + noise_px, sigma_px, "calibration", kw, truth), truth


def residual_norms_px(model, params) -> np.ndarray:
    """``(N,)`` distances in pixels between the projections at ``params`` and the observations."""
    return np.linalg.norm(model.project(params) - model.uv, axis=1)


def rayleigh_noise(n: int, sigma_px: float, rng) -> np.ndarray:
    """``(n, 2)`` noise whose norms are the exact Rayleigh quantiles at (i + 0.5) / n, in random
    directions: its median norm is ``sigma_px * RAYLEIGH_MEDIAN`` to within the quantile spacing."""
    q = (np.arange(n) + 0.5) / n
    radius = sigma_px * np.sqrt(-2.0 * np.log1p(-q))
    angle = rng.uniform(0.0, 2.0 * np.pi, n)
    return rng.permutation(radius)[:, None] * np.stack([np.cos(angle), np.sin(angle)], axis=1)


@pytest.mark.parametrize("solver", ["schur", "ceres"])
def test_three_sigma_rejects_a_4_sigma_outlier_and_keeps_a_2p5_sigma_inlier(solver):
    sigma, n_points = 0.5, 150
    noise = rayleigh_noise(n_points * 10, sigma, np.random.default_rng(3))
    outlier, inlier = 17, 1234
    noise[outlier] = sigma * 4.0 * np.array([0.6, 0.8])     # 4 sigma: must go
    noise[inlier] = sigma * 2.5 * np.array([-0.8, 0.6])     # 2.5 sigma: must stay
    model, truth = known_points_problem(noise, n_points=n_points, sigma_px=sigma)
    res = solve(model, truth, SolveOptions(solver=solver))
    assert res.usable, res.message
    norms = residual_norms_px(model, res.params) / sigma
    # the fit (f, pose, pp, angles: 16 parameters on 1500 observations) moves single residuals by up
    # to ~0.3 sigma (4.31 and 2.46 here); both stay clear of the threshold by more than 0.25 sigma
    assert norms[outlier] > 3.5 and norms[inlier] < 2.75, (norms[outlier], norms[inlier])
    assert res.rejected[outlier], "a 4-sigma residual was kept by the 3-sigma pass"
    assert not res.rejected[inlier], "a 2.5-sigma residual was rejected by the 3-sigma pass"
    assert_is_the_rule(res, norms)


def assert_is_the_rule(res, norms) -> None:
    """``res.rejected`` is the paper's rule at the final fit: residual norm ``norms (N,)`` above
    ``PAPER_K`` times the robust sigma (median norm / Rayleigh median)."""
    sigma_hat = np.median(norms) / RAYLEIGH_MEDIAN
    # the final mask is the rule applied at the final fit, except within 1 % of the threshold (the
    # last round's re-solve moves residuals by ~0.1 % of sigma)
    clear = np.abs(norms - PAPER_K * sigma_hat) > 0.01 * sigma_hat
    np.testing.assert_array_equal(res.rejected[clear], (norms > PAPER_K * sigma_hat)[clear])
    assert clear.mean() > 0.99


def test_three_sigma_rejects_the_gaussian_tail_fraction():
    """Over Gaussian draws the pass rejects exp(-4.5) = 1.11 % of exact-model observations."""
    sigma, n_frames, n_points = 0.5, 10, 400
    rejected = total = 0
    for seed in range(5):
        noise = np.random.default_rng(100 + seed).normal(0.0, sigma, (n_points * n_frames, 2))
        model, truth = known_points_problem(noise, n_points=n_points, n_frames=n_frames, sigma_px=sigma,
                                            seed=seed)
        res = solve(model, truth, SolveOptions(solver="schur"))
        assert res.usable, res.message
        rejected += int(res.rejected.sum())
        total += res.rejected.size
    fraction = rejected / total
    # 20000 observations: binomial sd 0.07 % of the fraction; the median's estimate of sigma (1.1 %
    # per 4000 observations, 0.5 % over five draws) moves it by 9 x that relative, ~0.05 %. +-0.35 %
    # is about 4 sd, and the neighbouring rules are far outside it: 2.5 sigma rejects 4.4 %,
    # 3.5 sigma 0.22 %, 2 sigma 13.5 %, 6 sigma 1.5e-8.
    assert abs(fraction - rayleigh_tail(PAPER_K)) < 0.0035, fraction


@pytest.mark.parametrize("solver", ["schur", "ceres"])
def test_each_solver_rejects_the_gaussian_tail_by_the_rule(solver):
    """Each solver against the rule computed here (not against each other through one function)."""
    sigma = 0.5
    noise = np.random.default_rng(7).normal(0.0, sigma, (150 * 10, 2))
    model, truth = known_points_problem(noise, n_points=150, sigma_px=sigma, seed=7)
    res = solve(model, truth, SolveOptions(solver=solver))
    assert res.usable, res.message
    assert_is_the_rule(res, residual_norms_px(model, res.params))
    # the tail, 1.1 % (about 17 of 1500; binomial sd 4): 2.5 sigma would reject 66, 3.5 sigma 3
    assert 7 <= res.rejected.sum() <= 30, res.rejected.sum()


def test_a_solved_point_loses_only_its_worst_candidate_per_round():
    """With points estimated, a gross error drags its point and the point's other observations become
    candidates: one round rejects only the worst of each point, the next round the next."""
    sigma = 0.5
    blank, truth, kw = turntable_scene(30, 8, seed=2)
    uv = blank.project(truth) + np.random.default_rng(2).normal(0.0, sigma, (blank.ipoint.size, 2))
    point = 5
    rows = np.flatnonzero(blank.ipoint == point)
    worst, second = rows[2], rows[5]
    uv[worst] += [30.0, 0.0]                 # 60 sigma
    uv[second] += [0.0, 20.0]                # 40 sigma
    model = masked_model(blank, uv, sigma, "sfm", kw)
    one = solve(model, truth, SolveOptions(solver="schur", max_rejection_rounds=1))
    assert one.rejected[worst] and not one.rejected[second]
    assert one.rejected[rows].sum() == 1
    more = solve(model, truth, SolveOptions(solver="schur", max_rejection_rounds=3))
    assert more.rejected[worst] and more.rejected[second]


def test_the_commands_default_to_the_papers_three_sigma():
    """calibrate-camera and turntable-scan pass their own threshold to the engine: the paper's 3."""
    assert SolveOptions().reject_sigma == PAPER_K
    assert CalibrationOptions().reject_sigma == PAPER_K
    assert SfmOptions().reject_sigma == PAPER_K


def test_calibration_rejects_the_gaussian_tail_of_the_dots():
    """calib.calibrate with its default options on the simulator's exact dot centres plus 0.3 px
    Gaussian noise: 36 frames x 49 dots, the 3-sigma pass rejects the 1.1 % Gaussian tail."""
    sim = simulate("grid", "szeliski93-calib", tracks_only=True, seed=4, frames=36)
    truth = sim.truth
    uv = np.array([[p if p is not None else [np.nan, np.nan] for p in fr] for fr in truth["centroids_px"]], float)
    uv += np.random.default_rng(4).normal(0.0, 0.3, uv.shape)
    target = DotGrid(7, 7, 19.0, 9.5)
    res = calibrate(GridObservations(target, tuple(truth["image_size"]), uv, ["found"] * len(uv)))
    assert res.usable, res.message
    n = int(res.engine.rejected.size)
    assert n > 1500
    # expected 1.1 % of ~1760 = 20 (binomial sd 4.4): 2.5 sigma would reject ~77, 3.5 sigma ~4,
    # 2 sigma ~240, 6 sigma none
    assert 8 <= res.engine.rejected.sum() <= 35, (res.engine.rejected.sum(), n)


def test_a_track_is_dropped_when_its_rms_exceeds_three_sigma():
    """sfm.bad_tracks at the truth: noise with exact Rayleigh-quantile norms (robust sigma = the
    stated one), one track offset to 3.5 sigma RMS per coordinate (dropped), one to 2.5 (kept)."""
    sigma = 0.5
    blank, truth, kw = turntable_scene(60, 8, seed=2)
    rng = np.random.default_rng(11)
    noise = rayleigh_noise(blank.ipoint.size, sigma, rng)
    bad, fine = 7, 31
    for point, rms in ((bad, 3.5), (fine, 2.5)):
        rows = blank.ipoint == point
        # every observation of the track at rms * sigma per coordinate: (rms, rms) sigma in (u, v)
        noise[rows] = rms * sigma * np.where(rng.random((rows.sum(), 2)) < 0.5, -1.0, 1.0)
    model = TurntableModel(blank.ipoint, blank.iframe, blank.project(truth) + noise, sigma_px=sigma, **kw)
    at_truth = SimpleNamespace(params=truth, rejected=np.zeros(blank.ipoint.size, bool))
    flagged = bad_tracks(model, at_truth, PAPER_K)
    # the others: 8 observations of unit Rayleigh noise, RMS per coordinate ~1 (chi_16 / 4, at most
    # ~1.5 over 60 tracks): far below 3
    assert np.flatnonzero(flagged).tolist() == [bad]


def test_a_rejected_observation_comes_back_below_the_threshold():
    """20 gross errors (10 px) in one frame drag the first fit (f, pose, that frame's angle): its
    3-sigma pass takes some good observations with them. Once the gross ones are out, those fit
    again and are taken back: the final mask is the rule at the final fit."""
    sigma, n_points = 0.5, 150
    noise = rayleigh_noise(n_points * 10, sigma, np.random.default_rng(5))
    blank, truth, kw = turntable_scene(n_points, 10, 0)
    gross = np.flatnonzero(blank.iframe == 3)[:20]
    noise[gross, 0] += 10.0
    model = masked_model(blank, blank.project(truth) + noise, sigma, "calibration", kw, truth)
    first = solve(model, truth, SolveOptions(solver="schur", max_rejection_rounds=1))
    norms = residual_norms_px(model, first.params)
    below = first.rejected & (norms < PAPER_K * np.median(norms) / RAYLEIGH_MEDIAN)
    assert below.sum() >= 3, below.sum()          # measured 7 below the threshold at the second fit
    final = solve(model, truth, SolveOptions(solver="schur", max_rejection_rounds=3))
    assert final.rejected[gross].all()
    assert not final.rejected[below].any()
    assert_is_the_rule(final, residual_norms_px(model, final.params))
