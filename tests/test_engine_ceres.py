"""The ceres solver against the schur solver: same iterates, costs, parameters and covariances;
the adapter's cache."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from reconstruct.engine.bal import read_bal
from reconstruct.engine import SolveOptions, solve
from reconstruct.engine.ceres_solver import CeresBlocks, VectorizedFeed, cover_order
from reconstruct.engine.layout import Layout
from reconstruct.geometry.model import TurntableModel, recommended_masks
from reconstruct.geometry.rotations import quat_from_scipy

BAL = (Path(__file__).resolve().parents[1].parent / "shared" / "realdata" / "bal_dubrovnik_3_7_tiny"
       / "dubrovnik-3-7-pre.txt")


def small_problem(scenario="sfm", motion="turntable", seed=0, n_points=12, n_frames=6, outliers=0):
    """A seeded turntable (or rigid-motion) problem small enough for the per-observation adapter."""
    rng = np.random.default_rng(seed)
    xyz = rng.uniform(-50, 50, (n_points, 3))
    ip, jf = (a.ravel() for a in np.meshgrid(np.arange(n_points), np.arange(n_frames), indexing="ij"))
    kw = dict(n_points=n_points, n_frames=n_frames, motion=motion)
    blank = TurntableModel(ip, jf, np.zeros((ip.size, 2)), **kw)
    theta = np.radians(np.arange(n_frames) * 15.0)
    values = dict(q_cam_table=quat_from_scipy(Rotation.from_euler("x", 135, degrees=True)),
                  t=[0.0, 0.0, 400.0], f=800.0, pp=[320.0, 240.0], c=[1.0, 2.0, 3.0])
    if motion == "turntable":
        values["theta"] = theta
    else:
        values["q_j"] = quat_from_scipy(Rotation.from_euler("z", theta[:, None]))
    truth = blank.initial_params(xyz, **values)
    uv = blank.project(truth) + rng.normal(0.0, 0.5, (ip.size, 2))
    bad = rng.choice(ip.size, outliers, replace=False)
    uv[bad] += 30.0
    plain = TurntableModel(ip, jf, uv, sigma_px=0.5, **kw)
    pa, fa, ga = recommended_masks(plain, scenario, truth)
    model = TurntableModel(ip, jf, uv, sigma_px=0.5, point_active=pa, frame_active=fa, global_active=ga, **kw)
    x0 = truth.copy()
    x0.points[pa] += rng.normal(0.0, 1.0, int(pa.sum()))
    x0.globals_[model.block("f")[1]] *= 1.03
    if motion == "turntable":
        x0.frames[1:, 0] += 0.01
    return model, x0


def both(model, x0, **kw):
    opts = dict(reject_sigma=None) | kw
    return (solve(model, x0, SolveOptions(solver="schur", **opts)),
            solve(model, x0, SolveOptions(solver="ceres", **opts)))


def assert_same(a, b, atol_params=1e-7):
    assert a.status == b.status and a.usable, (a.message, b.message)
    # Same algorithm, two implementations: iterates agree to rounding (~1e-13 relative per step)
    assert a.cost == pytest.approx(b.cost, rel=1e-8)
    assert a.iterations == b.iterations
    assert [h["accepted"] for h in a.history] == [h["accepted"] for h in b.history]
    # parameters of size ~1..800; both stop at the same iterate of a 1e-6 relative-cost-change rule
    for pa, pb in ((a.params.points, b.params.points), (a.params.frames, b.params.frames),
                   (a.params.globals_, b.params.globals_)):
        np.testing.assert_allclose(pa, pb, rtol=1e-8, atol=atol_params)


@pytest.mark.parametrize("scenario,motion", [("sfm", "turntable"), ("calibration", "turntable"),
                                             ("calibration", "rigid")])
def test_same_iterates_cost_and_parameters(scenario, motion):
    """sfm: wholly constant blocks; calibration: c with c_z fixed (SubsetManifold); rigid: quaternion
    frame blocks (QuaternionManifold)."""
    model, x0 = small_problem(scenario, motion)
    a, b = both(model, x0)
    assert_same(a, b)
    for h in (a.history[-1], b.history[-1]):
        assert h["rms_px"] == pytest.approx(np.sqrt(2 * h["cost"] / model.n_observations), rel=1e-12)


def test_same_covariance():
    model, x0 = small_problem("calibration", "turntable")
    a, b = both(model, x0, compute_covariance=True)
    assert a.covariance.index == b.covariance.index
    # schur: elimination + Cholesky inverse; ceres: dense SVD of J. Both invert the same J^T J
    # (condition ~1e8 here), so 1e-6 relative.
    scale = np.abs(a.covariance.matrix).max()
    np.testing.assert_allclose(a.covariance.matrix, b.covariance.matrix, rtol=1e-6, atol=1e-9 * scale)
    np.testing.assert_allclose(a.covariance.sigma("f"), b.covariance.sigma("f"), rtol=1e-6)


def test_same_covariance_with_points():
    model, x0 = small_problem("sfm", "turntable")
    a, b = both(model, x0, compute_covariance=True)
    np.testing.assert_allclose(a.covariance.points, b.covariance.points, rtol=1e-6,
                               atol=1e-9 * np.abs(a.covariance.points).max())
    assert np.all(np.isnan(a.covariance.sigma("xyz")[0]))       # point 0 fixed by the gauge
    np.testing.assert_allclose(a.covariance.sigma("xyz")[1:], b.covariance.sigma("xyz")[1:], rtol=1e-6)


@pytest.mark.parametrize("loss", ["huber", "cauchy"])
def test_same_robust_loss_solution(loss):
    model, x0 = small_problem("calibration", "turntable", outliers=4)
    a, b = both(model, x0, loss=loss, loss_scale=2.0, compute_covariance=True)
    assert_same(a, b)
    # the covariance applies the loss as Ceres' Covariance does (apply_loss_function = true)
    np.testing.assert_allclose(a.covariance.matrix, b.covariance.matrix, rtol=1e-6,
                               atol=1e-9 * np.abs(a.covariance.matrix).max())


def test_same_rejections():
    model, x0 = small_problem("calibration", "turntable", outliers=4)
    a, b = both(model, x0, reject_sigma=3.0, max_rejection_rounds=3)
    assert_same(a, b)
    np.testing.assert_array_equal(a.rejected, b.rejected)
    assert a.rejected.sum() >= 4


def test_cover_order_puts_one_observation_per_point_and_frame_first():
    ipoint = np.array([0, 0, 1, 1, 2, 2, 0])
    iframe = np.array([0, 1, 0, 1, 0, 1, 2])
    order = cover_order(ipoint, iframe, np.ones(7, bool), True, True)
    assert sorted(order) == list(range(7))
    head = order[:5]   # first observations of points 0, 1, 2 (all frame 0), of frames 1 and 2
    assert set(ipoint[head]) == {0, 1, 2} and set(iframe[head]) == {0, 1, 2}
    assert sorted(head) == [0, 1, 2, 4, 6]


def test_feed_hits_cached_blocks_and_recomputes_changed_ones():
    if not BAL.exists():
        pytest.skip(f"BAL fixture not found at {BAL}")
    problem, x0 = read_bal(BAL)
    layout = Layout(problem)
    used = np.ones(problem.n_observations, bool)
    blocks = CeresBlocks(problem, layout, x0, used)
    feed = VectorizedFeed(problem, layout, blocks, x0, problem.n_observations)
    k = 5
    i, j = int(problem.ipoint[k]), int(problem.iframe[k])
    params = [a.copy() for a in blocks.observation_blocks(i, j)]
    res = np.zeros(2)
    jac = [np.zeros(2 * a.size) for a in params]
    assert feed.evaluate(k, i, j, params, res, jac) and feed.hits == 1
    full = problem.evaluate(x0)
    np.testing.assert_array_equal(res, full.residuals[k])
    np.testing.assert_array_equal(jac[0], full.J_point[k].ravel())
    # move the point: a miss, computed alone at the staged state, equal to a fresh evaluation
    params[0] = params[0] + 0.1
    moved = x0.copy()
    moved.points[i] += 0.1
    assert feed.evaluate(k, i, j, params, res, None) and feed.misses == 1
    np.testing.assert_allclose(res, problem.evaluate(moved).residuals[k], rtol=1e-15)


@pytest.mark.parametrize("scenario,motion", [("sfm", "turntable"), ("calibration", "rigid")])
def test_tangent_jacobian_central_difference(scenario, motion):
    """The schur solver's tangent Jacobian (plus-Jacobians of q_cam_table and the frames' q_j,
    inactive columns dropped or zeroed) against central differences of the residuals along
    Plus(x, +-h e_i)."""
    from reconstruct.engine.normal import Structure, linearize
    model, x0 = small_problem(scenario, motion, n_points=5, n_frames=3)
    layout = Layout(model)
    st = Structure(layout, model.ipoint, model.iframe, np.ones(model.n_observations, bool))
    lin = linearize(model, st, x0, model.evaluate(x0), "none", 1.0)
    h = 1e-6
    checks = [("c", c) for c in layout.c_active] + ([("p", (1, 0)), ("p", (2, 2))] if lin.pt else [])
    for kind, idx in checks:
        dp = np.zeros((layout.n_points, layout.pt))
        dc = np.zeros(layout.n_c)
        if kind == "c":
            dc[idx] = h
        else:
            dp[idx] = h
        r_plus = model.evaluate(layout.plus(x0, dp, dc), False).residuals
        r_minus = model.evaluate(layout.plus(x0, -dp, -dc), False).residuals
        numeric = (r_plus - r_minus).T / (2 * h)                       # (k, N)
        if kind == "c" and idx < layout.nfft:                          # a frame coordinate: its rows
            frame, comp = divmod(idx, layout.ft)
            analytic = lin.Bt[:, comp] * (model.iframe == frame)
        elif kind == "c":                                              # an active global coordinate
            analytic = lin.Ct[:, idx - layout.nfft]
        else:
            point, comp = idx
            analytic = lin.At[:, comp] * (model.ipoint == point)
        # whitened residuals ~1..100 per unit: h = 1e-6 gives truncation ~1e-10, rounding ~1e-9
        np.testing.assert_allclose(analytic, numeric, atol=1e-5 * max(1.0, np.abs(numeric).max()))
