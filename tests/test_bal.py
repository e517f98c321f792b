"""BAL reader and Snavely camera problem, on the real dubrovnik-3-7 fixture."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from reconstruct.engine.bal import BALProblem, project_snavely, read_bal
from reconstruct.engine import SolveOptions, solve

BAL = (Path(__file__).resolve().parents[1].parent / "shared" / "realdata" / "bal_dubrovnik_3_7_tiny"
       / "dubrovnik-3-7-pre.txt")


def tiny():
    if not BAL.exists():
        pytest.skip(f"BAL fixture not found at {BAL} (../shared/realdata is absent)")
    return read_bal(BAL)


def gauge_fixed(problem: BALProblem) -> BALProblem:
    """Intrinsics known, camera 0's pose fixed (6 dof) and camera 1's t_x fixed (scale): 32 active
    parameters for 38 residuals, no gauge freedom left."""
    fa = np.ones((problem.n_frames, 9), bool)
    fa[:, 6:9] = False
    fa[0, :6] = False
    fa[1, 3] = False
    return BALProblem(problem.iframe, problem.ipoint, problem.uv, problem.n_frames, problem.n_points,
                      frame_active=fa)


def test_reader_counts_and_initial_cost():
    problem, x0 = tiny()
    assert (problem.n_frames, problem.n_points, problem.n_observations) == (3, 7, 19)
    r = problem.evaluate(x0, jacobians=False).residuals
    # PROVENANCE.txt: initial cost 0.5 sum r^2 = 2764.22, RMS 17.06 px (stated to 6 digits)
    assert 0.5 * np.sum(r ** 2) == pytest.approx(2764.22, abs=0.01)


def test_projection_matches_scipy_rotations_at_all_angles():
    """The per-component Rodrigues of project_snavely against SciPy's rotation matrices, down to
    the Taylor branch (angles 1e-6) and zero; and its Jacobians by central differences there."""
    rng = np.random.default_rng(0)
    w = np.concatenate([rng.normal(0, 1, (20, 3)), rng.normal(0, 1e-6, (5, 3)), np.zeros((1, 3))])
    cams = np.concatenate([w, rng.normal(0, 1, (26, 2)), rng.uniform(5, 10, (26, 1)),
                           np.full((26, 1), 800.0), rng.normal(0, 0.01, (26, 2))], axis=1)
    X = rng.normal(0, 1, (26, 3))
    P = np.einsum("nij,nj->ni", Rotation.from_rotvec(w).as_matrix(), X) + cams[:, 3:6]
    p = -P[:, :2] / P[:, 2:]
    n2 = np.sum(p ** 2, axis=1, keepdims=True)
    expected = cams[:, 6:7] * (1 + cams[:, 7:8] * n2 + cams[:, 8:9] * n2 ** 2) * p
    # pixel values ~1e2-1e3: rounding ~1e-13, SciPy's matrices exact to ~1e-16
    np.testing.assert_allclose(project_snavely(cams, X, False)[0], expected, rtol=1e-12, atol=1e-10)
    _, _, J_cam = project_snavely(cams, X)
    h = 1e-7
    for c in range(3):
        d = np.zeros(9)
        d[c] = h
        num = (project_snavely(cams + d, X, False)[0] - project_snavely(cams - d, X, False)[0]) / (2 * h)
        # pixels ~1e3 per radian, h = 1e-7: rounding ~1e-13 * 1e3 / 1e-7 = 1e-3, truncation ~1e-11
        np.testing.assert_allclose(J_cam[:, :, c], num, rtol=1e-6, atol=5e-3)


def test_projection_jacobians_central_difference():
    problem, x0 = tiny()
    cams, X = x0.frames[problem.iframe], x0.points[problem.ipoint]
    _, J_X, J_cam = project_snavely(cams, X)
    for J, arr, is_cam in ((J_cam, cams, True), (J_X, X, False)):
        for c in range(arr.shape[1]):
            h = 1e-6 * max(1.0, np.abs(arr[:, c]).max())
            ap, am = arr.copy(), arr.copy()
            ap[:, c] += h
            am[:, c] -= h
            up = project_snavely(ap, X, False)[0] if is_cam else project_snavely(cams, ap, False)[0]
            um = project_snavely(am, X, False)[0] if is_cam else project_snavely(cams, am, False)[0]
            # pixel values ~1e3 with relative step 1e-6: rounding ~1e-13 * 1e3 / 1e-6 = 1e-4
            # relative to Jacobian entries up to ~1e5 (k2 column), truncation ~h^2 |u'''|
            np.testing.assert_allclose(J[:, :, c], (up - um) / (2 * h), rtol=1e-5,
                                       atol=1e-6 * np.abs(J[:, :, c]).max() + 1e-4)


def test_both_solvers_reduce_the_full_problem_identically():
    problem, x0 = tiny()
    a = solve(problem, x0, SolveOptions(solver="schur", reject_sigma=None, max_iterations=200))
    b = solve(problem, x0, SolveOptions(solver="ceres", reject_sigma=None, max_iterations=200))
    # 48 parameters for 38 residuals: an exact fit, honestly reported as underdetermined
    assert a.status == b.status == "degenerate" and "underdetermined" in a.message
    assert a.cost < 1e-12 and b.cost < 1e-12          # from 2764: the observations are fitted exactly
    # the same LM iterates: same number of iterations and the same accepted/rejected pattern
    assert a.iterations == b.iterations
    assert [h["accepted"] for h in a.history] == [h["accepted"] for h in b.history]
    for ha, hb in zip(a.history[:20], b.history[:20]):
        assert ha["cost"] == pytest.approx(hb["cost"], rel=1e-8)


def test_gauge_fixed_problem_same_cost_parameters_covariance():
    problem, x0 = tiny()
    fixed = gauge_fixed(problem)
    opts = dict(reject_sigma=None, compute_covariance=True, function_tolerance=1e-12, parameter_tolerance=1e-12)
    a = solve(fixed, x0, SolveOptions(solver="schur", **opts))
    b = solve(fixed, x0, SolveOptions(solver="ceres", **opts))
    assert a.usable and b.usable, (a.message, b.message)
    assert a.cost == pytest.approx(b.cost, rel=1e-8)
    # both stop within 1e-12 relative steps of the same minimum; 1e-7 absolute on O(1..10) values
    np.testing.assert_allclose(a.params.frames, b.params.frames, atol=1e-7)
    np.testing.assert_allclose(a.params.points, b.params.points, atol=1e-7)
    # covariance: schur by elimination, ceres by pyceres.Covariance (dense SVD); same J^T J
    np.testing.assert_allclose(a.covariance.matrix, b.covariance.matrix, rtol=1e-6,
                               atol=1e-9 * np.abs(a.covariance.matrix).max())
    np.testing.assert_allclose(a.covariance.points, b.covariance.points, rtol=1e-6,
                               atol=1e-9 * np.abs(a.covariance.points).max())
    assert a.covariance.index == b.covariance.index


def test_subset_keeps_layout():
    problem, x0 = tiny()
    sub = problem.subset(np.array([3, 7]))
    full = problem.evaluate(x0)
    part = sub.evaluate(x0)
    np.testing.assert_array_equal(part.residuals, full.residuals[[3, 7]])
    np.testing.assert_array_equal(part.J_frame, full.J_frame[[3, 7]])


def test_bad_files_raise(tmp_path):
    short = tmp_path / "short.txt"
    short.write_text("1 1 1\n0 0 1.0 2.0\n")
    with pytest.raises(ValueError, match="expected"):
        read_bal(short)
    header = tmp_path / "header.txt"
    header.write_text("a b c\n")
    with pytest.raises(ValueError, match="header"):
        read_bal(header)
    with pytest.raises(ValueError, match="cannot read"):
        read_bal(tmp_path / "missing.txt")
    with pytest.raises(ValueError, match="NaN"):
        BALProblem([0], [0], [[np.nan, 1.0]], 1, 1)
