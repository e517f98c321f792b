"""The reduced system's linear solvers (sparse_schur, iterative_schur) take the dense solver's steps:
same iterations, accepted pattern, costs and parameters on NIST, BAL dubrovnik-3-7 and seeded
turntable problems; and the three forms of ``W V^-1 W^T`` (dense, chunks, bsr) give one step."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from reconstruct.engine.bal import BALProblem, read_bal
from reconstruct.engine import SolveOptions, solve
from reconstruct.engine.layout import Layout
from reconstruct.engine.linear import pcg, resolve, solve_sparse
from reconstruct.engine.normal import Structure, damping, jacobi_scale, linearize, point_chunks, solve_step
from reconstruct.engine.nist import MODELS, NISTProblem, read_nist
from test_engine_ceres import small_problem

REALDATA = Path(__file__).resolve().parents[1].parent / "shared" / "realdata"
NIST = REALDATA / "nist_strd_nonlinear_regression"
BAL = REALDATA / "bal_dubrovnik_3_7_tiny" / "dubrovnik-3-7-pre.txt"
SOLVERS = ("sparse_schur", "iterative_schur")


def run(problem, x0, linear_solver, **kw):
    return solve(problem, x0, SolveOptions(solver="schur", linear_solver=linear_solver,
                                           **({"reject_sigma": None} | kw)))


def assert_same_steps(a, b, rtol_cost=1e-8, rtol_params=1e-8):
    assert a.status == b.status and a.iterations == b.iterations, (a.message, b.message)
    assert [h["accepted"] for h in a.history] == [h["accepted"] for h in b.history]
    ca, cb = (np.array([h["cost"] for h in r.history]) for r in (a, b))
    np.testing.assert_allclose(cb, ca, rtol=rtol_cost)
    for pa, pb in ((a.params.points, b.params.points), (a.params.frames, b.params.frames),
                   (a.params.globals_, b.params.globals_)):
        scale = max(1.0, float(np.abs(pa).max())) if pa.size else 1.0
        np.testing.assert_allclose(pb, pa, rtol=0, atol=rtol_params * scale)


@pytest.mark.parametrize("linear_solver", SOLVERS)
def test_nist_same_steps_as_dense(linear_solver):
    """All 27 NIST models from both starts (Ceres' default tolerances)."""
    if not NIST.exists():
        pytest.skip(f"NIST StRD data not found at {NIST} (../shared/realdata is absent)")
    for name in sorted(MODELS):
        d = read_nist(NIST / f"{name}.dat")
        p = NISTProblem.from_dataset(d)
        for start in range(2):
            x0 = p.params(d.starts[start])
            dense, other = run(p, x0, "dense_schur"), run(p, x0, linear_solver)
            # NIST's higher-difficulty models are conditioned up to ~1e12: Cholesky and LDL^T (or
            # CG with an exact preconditioner) differ by rounding times that, measured up to 2e-7
            # in an intermediate cost (Rat43 start 1) while the parameters agree to 5e-9
            assert_same_steps(dense, other, rtol_cost=1e-6)


@pytest.mark.parametrize("linear_solver", SOLVERS)
def test_bal_same_steps_as_dense(linear_solver):
    if not BAL.exists():
        pytest.skip(f"BAL fixture not found at {BAL} (../shared/realdata is absent)")
    problem, x0 = read_bal(BAL)
    fa = np.ones((problem.n_frames, 9), bool)
    fa[:, 6:] = False
    fa[0, :6] = False
    fa[1, 3] = False
    fixed = BALProblem(problem.iframe, problem.ipoint, problem.uv, problem.n_frames, problem.n_points,
                       frame_active=fa)
    assert_same_steps(run(fixed, x0, "dense_schur"), run(fixed, x0, linear_solver))


@pytest.mark.parametrize("linear_solver", SOLVERS)
@pytest.mark.parametrize("scenario,motion", [("sfm", "turntable"), ("sfm", "rigid"), ("calibration", "rigid")])
def test_turntable_same_steps_as_dense(linear_solver, scenario, motion):
    """Turntable sfm: 1-angle frames and 7 active globals; rigid: quaternion poses, no globals;
    calibration: points known (no elimination)."""
    model, x0 = small_problem(scenario, motion, seed=3, n_points=30, n_frames=8)
    dense, other = run(model, x0, "dense_schur"), run(model, x0, linear_solver)
    assert_same_steps(dense, other)


def test_w_forms_give_the_same_step():
    """``W V^-1 W^T`` dense, summed over chunks of points, or as a BSR product: one step, and the
    sparse reduced system with each form too."""
    model, x0 = small_problem("sfm", "turntable", seed=9, n_points=15, n_frames=5)
    layout = Layout(model)
    ev = model.evaluate(x0)
    steps = []
    for linear_solver, form in (("dense_schur", "dense"), ("dense_schur", "chunks"), ("dense_schur", "bsr"),
                                ("sparse_schur", "chunks"), ("sparse_schur", "bsr"), ("iterative_schur", "bsr")):
        st = Structure(layout, model.ipoint, model.iframe, np.ones(model.n_observations, bool),
                       linear_solver=linear_solver, w_form=form)
        lin = linearize(model, st, x0, ev, "none", 1.0)
        D_p, D_c = damping(lin, layout, *jacobi_scale(lin, layout), 1e-6, 1e32)
        steps.append(solve_step(lin, st, D_p, D_c, 1e4))
    for s in steps[1:]:
        # same algebra in another order: rounding only (the steps are O(1..10)); CG to 1e-10
        np.testing.assert_allclose(s.c, steps[0].c, rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(s.points, steps[0].points, rtol=1e-8, atol=1e-10)
        assert s.model_cost_change == pytest.approx(steps[0].model_cost_change, rel=1e-9)


def test_point_chunks_cover_every_pair_once_and_follow_the_sequence():
    """A sequence where each point is seen in 4 consecutive of 40 frames: chunks cover every
    (frame, point) pair once, and their dense products waste little (< CHUNK_WASTE_MAX)."""
    model, x0 = small_problem("sfm", "rigid", seed=1, n_points=80, n_frames=40)
    keep = (model.iframe - model.ipoint // 2) % 40 < 4
    sub = model.subset(np.flatnonzero(keep))
    st = Structure(Layout(sub), sub.ipoint, sub.iframe, np.ones(sub.n_observations, bool),
                   linear_solver="sparse_schur")
    chunks, waste = point_chunks(st.pair_point, st.pair_frame, st.layout)
    pairs = np.concatenate([c.pairs for c in chunks])
    assert np.array_equal(np.sort(pairs), np.arange(st.pair_point.size))
    for c in chunks:
        assert np.array_equal(c.points[c.local_point], st.pair_point[c.pairs])
        assert np.array_equal(c.frames[c.local_frame], st.pair_frame[c.pairs])
    assert st.w_form == "chunks" and waste < 3.0


def test_sparse_solver_refuses_an_indefinite_matrix_and_pcg_solves():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(30, 30))
    spd = A @ A.T + 30 * np.eye(30)
    b = rng.normal(size=30)
    np.testing.assert_allclose(solve_sparse(spd, b), np.linalg.solve(spd, b), rtol=1e-10)
    indefinite = spd - 200 * np.eye(30)
    assert solve_sparse(indefinite, b) is None
    x, it = pcg(lambda v: spd @ v, b, lambda r: r / np.diag(spd), 1e-12, 100)
    np.testing.assert_allclose(x, np.linalg.solve(spd, b), rtol=1e-9)
    assert 0 < it <= 100
    assert pcg(lambda v: indefinite @ v, b, lambda r: r, 1e-12, 100)[0] is None
    assert resolve("auto", 100) == "dense_schur" and resolve("auto", 30_000) == "sparse_schur"
