"""The LM engine: the schur solver on synthetic turntable problems, options, bad input, robust pass."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from reconstruct.engine import SolveOptions, solve
from reconstruct.engine.layout import Layout
from reconstruct.engine.normal import Segments
from reconstruct.engine.loss import correction, rho
from reconstruct.geometry.model import TurntableModel, recommended_masks
from reconstruct.geometry.problem import Params
from reconstruct.geometry.rotations import quat_from_scipy

REALDATA = Path(__file__).resolve().parents[1].parent / "shared" / "realdata"


def turntable_problem(seed=0, n_points=40, n_frames=12, sigma_px=0.5, outliers=0, step_deg=10.0):
    """Seeded sfm problem: points in a 100-unit cube, camera 45 deg above the table 400 units away,
    every point seen in every frame, Gaussian noise ``sigma_px``; ``outliers`` observations get a
    40-pixel error. Returns (model with gauge-free sfm masks, truth, perturbed start, outlier mask)."""
    rng = np.random.default_rng(seed)
    xyz = rng.uniform(-50, 50, (n_points, 3))
    ip, jf = (a.ravel() for a in np.meshgrid(np.arange(n_points), np.arange(n_frames), indexing="ij"))
    blank = TurntableModel(ip, jf, np.zeros((ip.size, 2)), n_points=n_points, n_frames=n_frames)
    truth = blank.initial_params(xyz, theta=np.radians(np.arange(n_frames) * step_deg),
                                 q_cam_table=quat_from_scipy(Rotation.from_euler("x", 135, degrees=True)),
                                 t=[0.0, 0.0, 400.0], f=800.0, pp=[320.0, 240.0], c=[1.0, 2.0, 0.0])
    uv = blank.project(truth) + rng.normal(0.0, sigma_px, (ip.size, 2))
    bad = np.zeros(ip.size, bool)
    bad[rng.choice(ip.size, outliers, replace=False)] = True
    uv[bad] += 40.0 * rng.choice([-1.0, 1.0], (outliers, 2))
    plain = TurntableModel(ip, jf, uv, n_points=n_points, n_frames=n_frames, sigma_px=sigma_px)
    pa, fa, ga = recommended_masks(plain, "sfm")
    model = TurntableModel(ip, jf, uv, n_points=n_points, n_frames=n_frames, sigma_px=sigma_px,
                           point_active=pa, frame_active=fa, global_active=ga)
    x0 = truth.copy()
    x0.points[1:] += rng.normal(0.0, 2.0, (n_points - 1, 3))
    x0.frames[1:, 0] += 0.01
    x0.globals_[model.block("f")[1]] *= 1.05
    return model, truth, x0, bad


def schur(**kw) -> SolveOptions:
    return SolveOptions(solver="schur", **({"reject_sigma": None} | kw))


# -- recovery against ground truth -----------------------------------------------------------------------

def test_schur_recovers_truth_within_its_covariance_and_noise_level():
    model, truth, x0, _ = turntable_problem(seed=1)
    res = solve(model, x0, schur(compute_covariance=True))
    assert res.status == "converged" and res.usable, res.message
    assert res.history[-1]["cost"] < res.history[0]["cost"]
    # The sfm masks fix the gauge (point 0, frame 0, c), so parameters compare directly. 4.5 sigma:
    # ~200 parameters checked, a Gaussian exceeds 4.5 sigma with probability 7e-6 each.
    cov = res.covariance
    err_xyz = (res.params.points - truth.points)[1:]
    assert np.all(np.abs(err_xyz) < 4.5 * cov.sigma("xyz")[1:])
    err_theta = (res.params.frames - truth.frames)[1:]
    assert np.all(np.abs(err_theta) < 4.5 * cov.sigma("theta")[1:])
    assert abs(res.named["f"] - 800.0) < 4.5 * cov.sigma("f")[0]
    # Whitened residuals have unit variance: sigma_hat^2 * dof ~ chi^2(dof), so sigma_hat has
    # relative std 1/sqrt(2 dof) (~2.5% for dof ~ 820); allow 4 of those.
    dof = 2 * model.n_observations - Layout(model).n_active
    assert abs(res.sigma_hat - 1.0) < 4.0 / np.sqrt(2 * dof)


def test_schur_noise_free_returns_exact_structure():
    model, truth, x0, _ = turntable_problem(seed=2, sigma_px=1e-9)
    res = solve(model, x0, schur(function_tolerance=1e-14, parameter_tolerance=1e-14))
    assert res.usable, res.message
    # Noise 1e-9 px propagates to ~1e-8 units in points (distance 400 / f 800 * a few); 1e-6 leaves
    # margin for the conditioning of ~100-unit structure.
    assert np.max(np.abs(res.params.points - truth.points)) < 1e-6
    assert res.sigma_hat < 1e-6 * 1e9  # the whitened residual is ~1 in units of the tiny sigma


def test_inactive_components_do_not_move():
    model, truth, x0, _ = turntable_problem(seed=3)
    res = solve(model, x0, schur())
    # point 0, frame 0 and c are inactive in the sfm masks: bit-identical to the start
    assert np.array_equal(res.params.points[0], x0.points[0])
    assert np.array_equal(res.params.frames[0], x0.frames[0])
    c = model.block("c")[1]
    assert np.array_equal(res.params.globals_[c], x0.globals_[c])
    q = res.named["q_cam_table"]
    # Quaternion plus keeps unit norm up to rounding (each step multiplies by a unit quaternion).
    assert abs(np.linalg.norm(q) - 1.0) < 1e-12


def test_metrics_and_history_fields():
    model, truth, x0, _ = turntable_problem(seed=4)
    err = lambda p: float(np.sqrt(np.mean((p.points - truth.points) ** 2)))
    res = solve(model, x0, schur(metrics={"xyz_rms": err}, progress=True))
    keys = {"iteration", "round", "cost", "rms_px", "mu", "step_norm", "accepted", "xyz_rms"}
    assert all(keys <= set(h) for h in res.history)
    assert [h["iteration"] for h in res.history] == list(range(len(res.history)))
    assert res.history[-1]["xyz_rms"] < res.history[0]["xyz_rms"]
    # rms_px is sqrt(2 cost / N) without a loss
    h = res.history[-1]
    assert h["rms_px"] == pytest.approx(np.sqrt(2 * h["cost"] / model.n_observations), rel=1e-12)


def test_max_iterations_is_reported_not_raised():
    model, truth, x0, _ = turntable_problem(seed=5)
    res = solve(model, x0, schur(max_iterations=1))
    assert res.status == "max_iterations" and res.usable and res.iterations == 1


# -- robust pass ---------------------------------------------------------------------------------------

def test_rejection_pass_finds_injected_outliers():
    model, truth, x0, bad = turntable_problem(seed=6, outliers=12)
    res = solve(model, x0, SolveOptions(solver="schur", reject_sigma=3.0, max_rejection_rounds=3))
    assert res.usable, res.message
    assert np.all(res.rejected[bad])           # every 40 px (80 sigma) outlier goes
    # A 2-D Gaussian exceeds 3 sigma with probability exp(-4.5) = 1.1%: about 5 of 468 inliers;
    # allow 15 (a generous binomial tail).
    assert res.rejected[~bad].sum() <= 15
    assert max(h["round"] for h in res.history) >= 1
    err = np.abs(res.params.points - truth.points)[1:]
    assert np.sqrt(np.mean(err ** 2)) < 1.0    # clean-data accuracy (~0.3) rather than ~10 with outliers


@pytest.mark.parametrize("loss", ["huber", "cauchy"])
def test_robust_losses_downweight_outliers(loss):
    model, truth, x0, bad = turntable_problem(seed=7, outliers=12)
    plain = solve(model, x0, schur())
    robust = solve(model, x0, schur(loss=loss, loss_scale=2.0))
    assert robust.usable, robust.message
    rms = lambda r: np.sqrt(np.mean((r.params.points - truth.points)[1:] ** 2))
    assert rms(robust) < 0.5 * rms(plain)


@pytest.mark.parametrize("loss", ["none", "huber", "cauchy"])
def test_loss_derivatives_central_difference(loss):
    s = np.array([0.01, 0.5, 1.9, 2.1, 10.0, 300.0])     # both sides of Huber's kink at a^2 = 4
    h = 1e-6
    r0, r1, r2 = rho(loss, 2.0, s)
    p0, p1, _ = rho(loss, 2.0, s + h)
    m0, m1, _ = rho(loss, 2.0, s - h)
    # central differences with h = 1e-6 on O(1..300) values: truncation ~h^2, rounding ~1e-16/h
    np.testing.assert_allclose((p0 - m0) / (2 * h), r1, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose((p1 - m1) / (2 * h), r2, rtol=1e-6, atol=1e-9)
    assert np.all(r2 <= 0)    # why the Triggs correction reduces to sqrt(rho') weights
    terms, weight = correction(loss, 2.0, np.sqrt(s)[:, None] * np.array([[1.0, 0.0]]))
    np.testing.assert_allclose(terms, 0.5 * r0)
    np.testing.assert_allclose(weight, np.sqrt(r1))


# -- bad input -----------------------------------------------------------------------------------------

def test_bad_options_raise():
    for kw in ({"solver": "lbfgs"}, {"max_iterations": 0}, {"loss": "l1"}, {"loss_scale": -1.0},
               {"function_tolerance": float("nan")}, {"reject_sigma": 0.0}, {"metrics": {"x": 3}},
               {"metrics": {"cost": len}}, {"max_rejection_rounds": -1},
               {"initial_trust_radius": 1e20}):
        with pytest.raises(ValueError):
            SolveOptions(**kw).check()


def test_bad_params_raise():
    model, truth, x0, _ = turntable_problem(seed=8, n_points=10, n_frames=4)
    with pytest.raises(ValueError, match="NaN"):
        bad = x0.copy()
        bad.points[3, 1] = np.nan
        solve(model, bad, schur())
    with pytest.raises(ValueError, match="shape"):
        solve(model, Params(x0.points[:-1], x0.frames, x0.globals_), schur())
    with pytest.raises(ValueError, match="unit norm"):
        bad = x0.copy()
        bad.globals_[model.block("q_cam_table")[1]] *= 1.1
        solve(model, bad, schur())
    with pytest.raises(ValueError, match="LeastSquaresProblem"):
        solve(object(), x0, schur())
    with pytest.raises(ValueError, match="SolveOptions"):
        solve(model, x0, {"solver": "schur"})


class _WrongShapeModel(TurntableModel):
    def evaluate(self, params, jacobians=True):
        ev = super().evaluate(params, jacobians)
        ev.J_frame = ev.J_frame[:, :, :0] if ev.J_frame is not None else None
        return ev


@pytest.mark.parametrize("solver", ["schur", "ceres"])
def test_model_returning_wrong_shapes_raises(solver):
    model, truth, x0, _ = turntable_problem(seed=8, n_points=6, n_frames=3)
    bad = _WrongShapeModel(model.ipoint, model.iframe, model.uv, n_points=6, n_frames=3,
                           point_active=model.point_active, frame_active=model.frame_active,
                           global_active=model.global_active)
    with pytest.raises(ValueError, match="J_frame"):
        solve(bad, x0, SolveOptions(solver=solver))


class _NaNModel(TurntableModel):
    def evaluate(self, params, jacobians=True):
        ev = super().evaluate(params, jacobians)
        ev.residuals[0] = np.nan
        return ev


@pytest.mark.parametrize("solver", ["schur", "ceres"])
def test_nonfinite_model_output_is_a_status_not_an_exception(solver):
    model, truth, x0, _ = turntable_problem(seed=8, n_points=6, n_frames=3)
    nan = _NaNModel(model.ipoint, model.iframe, model.uv, n_points=6, n_frames=3,
                    point_active=model.point_active, frame_active=model.frame_active,
                    global_active=model.global_active)
    res = solve(nan, x0, SolveOptions(solver=solver))
    assert res.status == "nonfinite" and not res.usable


def test_robust_sigma_uses_the_chi_median():
    # |r| / sigma of k-dimensional unit Gaussians is chi_k: its median must map back to sigma
    from scipy.stats import chi

    from reconstruct.engine.api import robust_sigma
    for k in (1, 2, 3):
        norms = np.full(11, 2.5 * chi(k).median())
        assert abs(robust_sigma(norms, k) - 2.5) < 1e-12  # closed form vs scipy.stats: rounding only


@pytest.mark.parametrize("order", ["sorted", "shuffled", "empty", "permutation"])
def test_segment_sums_by_reduceat_equal_the_direct_sums(order):
    rng = np.random.default_rng(3)
    n = 12
    index = np.sort(rng.integers(0, n, 200))
    index = index[(index != 4) & (index != n - 1)]          # items without observations, one at the end
    if order == "shuffled":
        index = rng.permutation(index)
    elif order == "empty":
        index = index[:0]
    elif order == "permutation":                             # every item observed once
        index = rng.permutation(n)
    M = rng.normal(size=(5, index.size))
    expected = np.zeros((n, 5))
    np.add.at(expected, index, M.T)
    seg = Segments(index, n)
    assert seg.is_sorted == (order not in ("shuffled", "permutation"))
    assert (seg.order is not None) == (order == "permutation")
    # 1e-12: the same sums in another order, rounding only
    np.testing.assert_allclose(seg.sums(M), expected, atol=1e-12)
