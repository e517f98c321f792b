"""The Cramér-Rao yardstick (reconstruct.geometry.uncertainty.rms_bound_after_similarity), checked
against what it claims to be: the RMS over noise draws of the first-order estimate's 3D error after
the best similarity alignment, whatever parameters fix the gauge.

The bound is computed in the repository from the model's Fisher information at the truth
(bench/robustness.py's ``predicted_rms`` and ``sphere_bound``, used by the tests and the benches
alike). For DESIGN.md's sphere test it gives the design note's figures for turntable motion and
for free motion at 4 and 8 degrees, but 22 (not 13.5) and 7.9 (not 6.5) for free motion at 1 and
2 degrees (sigma 0.5 px). Not a gauge effect: the quantity is the same on both sides (error after
similarity alignment) and does not depend on the gauge (tested below). At small rotations one weak
mode (depth against scale) carries most of the error, so the per-draw error is about |z| times
the bound with z one Gaussian, whose median is 0.67: the design note's 2.7 (free, 1 degree, 0.1 px)
is the median draw (measured 2.76 over 300 draws from the truth) of an RMS of 4.4 (measured 4.48,
bound 4.39). The median of a few seeds sides with the quoted figure; the RMS over many with the
bound.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import pytest

from helpers_bench import robustness
from reconstruct.geometry.align import align_similarity
from reconstruct.geometry.model import TurntableModel, dense_jacobian
from reconstruct.geometry.uncertainty import rms_bound_after_similarity
from turntable_sim.presets import simulate


@lru_cache(maxsize=None)
def sphere_model(mode: str, step_deg: float):
    """``(model, truth params)`` of the zero-noise sphere test solve (8 frames, camera known)."""
    sim = simulate("object", "szeliski93-sphere", tracks_only=True, seed=0, noise=0.0, step_deg=step_deg)
    tracks, camera = robustness.tracks_and_camera(sim)
    res = robustness.reconstruct(tracks, camera, robustness.SfmOptions(mode=mode, reject_sigma=None,
                                                                       sigma_px=0.5))
    return res.model, robustness.truth_params(res, sim.truth)


def linear_errors(model, truth, noise_px: float, draws: int, seed: int = 0) -> np.ndarray:
    """``(draws,)`` 3D RMS errors after a similarity alignment (align_similarity, not the bound's
    projection) of the Gauss-Newton estimate from the truth under Gaussian noise ``noise_px``."""
    J = dense_jacobian(model, truth)
    sigma_model = 1.0 / model.sqrt_info[0, 0, 0]
    noise = np.random.default_rng(seed).normal(0.0, noise_px, (draws, J.shape[0]))
    steps = np.linalg.lstsq(J, (noise / sigma_model).T, rcond=None)[0].T     # (draws, n_active)
    active = model.point_active.ravel()
    k = int(active.sum())
    errors = []
    for step in steps:
        d = np.zeros(truth.points.size)
        d[active] = step[:k]
        errors.append(align_similarity(truth.points + d.reshape(-1, 3), truth.points).rms)
    return np.array(errors)


@pytest.mark.parametrize("mode,step_deg", [("turntable", 4.0), ("free", 1.0)])
def test_the_bound_is_the_rms_of_the_linearised_estimate_after_alignment(mode, step_deg):
    model, truth = sphere_model(mode, step_deg)
    noise = 0.01       # small enough for the alignment of the draws to be linear as well
    bound = rms_bound_after_similarity(model, truth, noise)
    errors = linear_errors(model, truth, noise, draws=1000)
    rms = np.sqrt(np.mean(errors ** 2))
    # 1000 draws: the mean square of a sum of weighted chi-squares scatters by at most
    # sqrt(2 / 1000) = 4.5 % (one dominant mode), the RMS by half that; 7 % is 3 sd
    assert abs(rms / bound - 1) < 0.07, (rms, bound)
    # the shape of the scatter: turntable motion spreads the error over many modes (median draw
    # near the RMS); free motion at 1 degree puts it in one (median |z| of a Gaussian: 0.67 x RMS)
    ratio = np.median(errors) / rms
    if mode == "turntable":
        assert ratio > 0.9, ratio
    else:
        assert 0.6 < ratio < 0.75, ratio


def test_the_bound_does_not_depend_on_the_gauge():
    """The free-motion solve fixes frame 0's pose and one point coordinate (its masks); leaving every
    point and frame free (the pseudo-inverse takes the 7-dof similarity gauge) gives the same bound."""
    model, truth = sphere_model("free", 2.0)
    fixed = rms_bound_after_similarity(model, truth, 0.5)
    gauge_free = TurntableModel(model.ipoint, model.iframe, model.uv, n_points=model.n_points,
                                 n_frames=model.n_frames, motion=model.motion, projection=model.projection,
                                 sqrt_info=model.sqrt_info, point_active=np.ones_like(model.point_active),
                                 frame_active=np.ones_like(model.frame_active),
                                 global_active=model.global_active)
    J = dense_jacobian(gauge_free, truth)
    assert J.shape[1] - np.linalg.matrix_rank(J) == 7          # the similarity gauge is left open
    assert rms_bound_after_similarity(gauge_free, truth, 0.5) == pytest.approx(fixed, rel=1e-6)


def test_the_sphere_bounds_of_the_design_note_where_they_agree():
    """Turntable motion, sigma 0.5 px: DESIGN.md's 7.1 / 3.5 / 1.8 / 0.9 at 1 / 2 / 4 / 8 degrees
    come back to the first digit (computed: 6.93 / 3.48 / 1.76 / 0.93)."""
    for step, quoted in ((1.0, 7.1), (4.0, 1.8)):
        model, truth = sphere_model("turntable", step)
        assert rms_bound_after_similarity(model, truth, 0.5) == pytest.approx(quoted, rel=0.05)
