"""NIST StRD nonlinear regression: reader, analytic derivatives, and both solvers vs certified values."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from reconstruct.engine import SolveOptions, solve
from reconstruct.engine.nist import CERTIFIED_ERRATA, DIFFICULTY, MODELS, NISTProblem, read_nist

NIST = Path(__file__).resolve().parents[1].parent / "shared" / "realdata" / "nist_strd_nonlinear_regression"
ALL = sorted(MODELS)

#: Starts from which LM (ours and Ceres alike) does not reach the certified values: BoxBOD start 1
#: (b = 1, 1) walks into the flat region b2 -> large, where the model is a constant b1.
KNOWN_FAILURES = {("BoxBOD", 1)}

#: NIST's certified values have ~11 digits; LM in double precision on these ill-conditioned problems
#: reaches 6-11 (ENSO, the worst conditioned that passes, 6.2). Require 6 correct digits (log relative
#: error >= 6), the level NIST studies count as a solve.
MIN_CORRECT_DIGITS = 6.0

#: Tight stopping rules so the solve ends at the minimum rather than at Ceres' default 1e-6 relative
#: cost change; identical for both solvers.
TIGHT = dict(reject_sigma=None, max_iterations=1000, function_tolerance=1e-15, parameter_tolerance=1e-15,
             gradient_tolerance=1e-20)


def rss_floor(d) -> float:
    """RSS that parameters rounded to 11 digits produce on an exact fit: ``N (1e-11 max|y|)^2``."""
    return d.y.size * (1e-11 * np.abs(d.y).max()) ** 2


def dataset(name):
    path = NIST / f"{name}.dat"
    if not path.exists():
        pytest.skip(f"NIST StRD data not found at {NIST} (../shared/realdata is absent)")
    return read_nist(path)


@pytest.mark.parametrize("name", ALL)
def test_certified_values_reproduce_certified_rss(name):
    d = dataset(name)
    p = NISTProblem.from_dataset(d)
    r = p.evaluate(p.params(d.certified), jacobians=False).residuals
    assert d.x.shape[0] == d.y.shape[0] == p.n_observations and d.starts.shape == (2, d.certified.size)
    # The certified RSS is given to 11 digits; parameters rounded to 11 digits move it by ~1e-11
    # relative, plus residuals of ~1e-11 max|y| each: that floor matters only for Lanczos1, whose
    # data are exact to 13 digits (certified RSS 1.4e-25).
    assert abs(np.sum(r ** 2) - d.certified_rss) <= 1e-9 * d.certified_rss + rss_floor(d)


def test_roszman1_erratum():
    d = dataset("Roszman1")
    assert d.certified[0] == CERTIFIED_ERRATA["Roszman1"][0]


@pytest.mark.parametrize("name", ALL)
def test_jacobian_central_difference(name):
    d = dataset(name)
    p = NISTProblem.from_dataset(d)
    for b in (d.certified, d.starts[1]):
        J = p.evaluate(p.params(b)).J_global[:, 0, :]
        for i in range(b.size):
            h = 1e-6 * max(abs(b[i]), 1e-6)
            bp, bm = b.copy(), b.copy()
            bp[i] += h
            bm[i] -= h
            num = (p.evaluate(p.params(bp), False).residuals - p.evaluate(p.params(bm), False).residuals)[:, 0]
            num /= 2 * h
            # relative step 1e-6: truncation ~1e-12 relative, rounding ~1e-16 |f| / h; compare per
            # column against the column's scale.
            scale = np.abs(J[:, i]).max() + np.abs(p.evaluate(p.params(b), False).residuals).max() * 1e-4 / h
            assert np.max(np.abs(num - J[:, i])) <= 1e-6 * scale, (name, i)


#: the known failures run their solve and must fail (strict): a fix shows up as an unexpected pass
CASES = [pytest.param(name, start, solver, marks=[pytest.mark.xfail(
            strict=True, raises=AssertionError,
            reason=f"{name} from start {start}: LM (Ceres too) leaves for a flat region")]
            if (name, start) in KNOWN_FAILURES else [])
         for diff in ("average", "higher") for name in DIFFICULTY[diff]
         for start in (1, 2) for solver in ("schur", "ceres")]


@pytest.mark.parametrize("name,start,solver", CASES)
def test_solvers_reach_certified_values(name, start, solver):
    d = dataset(name)
    p = NISTProblem.from_dataset(d)
    res = solve(p, p.params(d.starts[start - 1]), SolveOptions(solver=solver, **TIGHT))
    assert res.usable, res.message
    digits = -np.log10(np.max(np.abs(res.params.globals_ - d.certified) / np.abs(d.certified)))
    assert digits >= MIN_CORRECT_DIGITS, (name, start, solver, digits)
    assert abs(2 * res.cost - d.certified_rss) <= 1e-9 * d.certified_rss + rss_floor(d)


@pytest.mark.parametrize("name", ["BoxBOD"])
def test_known_failure_is_reported_as_such(name):
    """The failing start still returns a usable Result (a local stop), never raises, and both solvers
    stop at the same place."""
    d = dataset(name)
    p = NISTProblem.from_dataset(d)
    a = solve(p, p.params(d.starts[0]), SolveOptions(solver="schur", **TIGHT))
    b = solve(p, p.params(d.starts[0]), SolveOptions(solver="ceres", **TIGHT))
    assert 2 * a.cost > 5 * d.certified_rss and 2 * b.cost > 5 * d.certified_rss   # a cost plateau
    # the same iterates: the costs agree to the rounding of two implementations
    assert a.cost == pytest.approx(b.cost, rel=1e-6)


def test_covariance_matches_certified_standard_deviations():
    d = dataset("Misra1a")
    p = NISTProblem.from_dataset(d)
    for solver in ("schur", "ceres"):
        res = solve(p, p.params(d.starts[0]), SolveOptions(solver=solver, compute_covariance=True, **TIGHT))
        # NIST's standard deviations are sqrt(diag((J^T J)^-1) * RSS / (N - p)).
        std = np.array([res.covariance.sigma(f"b{i + 1}")[0] for i in range(2)]) * res.sigma_hat
        np.testing.assert_allclose(std, d.certified_std, rtol=1e-6)   # 11-digit values, 1e-10 solve


def test_bad_input_raises(tmp_path):
    with pytest.raises(ValueError, match="unknown"):
        NISTProblem("NoSuchModel", np.ones(3), np.ones(3))
    with pytest.raises(ValueError, match="finite"):
        NISTProblem("Misra1a", np.array([1.0, np.nan]), np.ones(2))
    with pytest.raises(ValueError, match="shape"):
        NISTProblem("Misra1a", np.ones(3), np.ones(4))
    bad = tmp_path / "Misra1a.dat"
    bad.write_text("nothing here\n")
    with pytest.raises(ValueError, match="b1"):
        read_nist(bad)
    with pytest.raises(ValueError, match="cannot read"):
        read_nist(tmp_path / "Misra1b.dat")
