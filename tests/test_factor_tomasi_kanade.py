"""Tomasi--Kanade factorisation against seeded synthetic orthographic data."""

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from reconstruct.geometry.align import align_similarity
from reconstruct.scan.factorization.tomasi_kanade import (affine_factorization, metric_upgrade,
                                                     tomasi_kanade)


def orthographic_scene(seed, n_views=8, n_points=40, sigma=0.0, scales=None):
    """Points in a 100-unit cube seen by orthographic cameras turning up to ~40 degrees."""
    rng = np.random.default_rng(seed)
    X = rng.uniform(-50, 50, (n_points, 3))
    R = Rotation.from_rotvec(rng.normal(0, 0.35, (n_views, 3))).as_matrix()
    s = np.ones(n_views) if scales is None else np.asarray(scales)
    t = rng.uniform(200, 300, (n_views, 2))
    uv = s[:, None, None] * np.einsum("fij,pj->fpi", R[:, :2], X) + t[:, None, :]
    return uv + rng.normal(0, sigma, uv.shape), X, R


def test_noise_free_structure_is_exact_up_to_similarity():
    uv, X, R = orthographic_scene(0)
    res = tomasi_kanade(uv)
    assert res.status == "ok" and res.usable
    # round-off only: coordinates ~50, double precision ~1e-16, SVD of a 16x40 matrix
    assert align_similarity(res.points, X, allow_reflection=True).rms < 1e-9
    # orthographic: the scale is metric, so the best similarity has scale 1 (up to round-off)
    T = align_similarity(res.points, X, allow_reflection=True).matrix
    assert abs(abs(np.linalg.det(T[:3, :3])) ** (1 / 3) - 1) < 1e-10
    # motion: R_f R_0^T is gauge-invariant (up to the mirror, which conjugates by diag(1,1,-1))
    rel_true = R @ R[0].T
    mirror = np.diag([1.0, 1.0, -1.0])
    err = min(np.abs(res.R_cam_world - rel_true).max(),
              np.abs(mirror @ res.R_cam_world @ mirror - rel_true).max())
    assert err < 1e-9  # round-off only
    # the rank-3 fit reproduces noise-free data exactly
    assert res.rms_residual_px < 1e-9


def test_weak_perspective_recovers_per_view_scales():
    scales = np.linspace(0.8, 1.3, 6)
    uv, X, _ = orthographic_scene(1, n_views=6, scales=scales)
    res = tomasi_kanade(uv, camera="weak_perspective")
    assert res.status == "ok"
    assert np.allclose(res.scale, scales / scales[0], atol=1e-10)  # round-off only
    assert align_similarity(res.points, X, allow_reflection=True).rms < 1e-9


def test_error_grows_smoothly_and_residual_matches_noise():
    sigmas = [0.25, 0.5, 1.0, 2.0]
    err, sig_hat = [], []
    for sigma in sigmas:
        e, s = [], []
        for seed in range(5):
            uv, X, _ = orthographic_scene(10 + seed, n_views=10, n_points=50, sigma=sigma)
            res = tomasi_kanade(uv)
            assert res.usable
            e.append(align_similarity(res.points, X, allow_reflection=True).rms)
            s.append(res.sigma_px)
        err.append(np.mean(e))
        sig_hat.append(np.mean(s))
    err, sig_hat = np.array(err), np.array(sig_hat)
    # the estimated noise matches the injected one: 5 draws x ~780 residual dof give a relative
    # standard error of ~1.1 %, so 5 % is > 4 standard errors
    assert np.allclose(sig_hat / sigmas, 1.0, atol=0.05)
    # a linear estimator: the 3D error is proportional to the noise. Each mean over 5 draws
    # scatters by ~15 %, so the ratio error/sigma stays within 35 % of its median
    ratio = err / sigmas
    assert np.all(np.diff(err) > 0)
    assert np.all(np.abs(ratio / np.median(ratio) - 1) < 0.35)


def test_planar_scene_is_degenerate():
    uv, X, _ = orthographic_scene(2)
    rng = np.random.default_rng(2)
    Xp = X.copy()
    Xp[:, 2] = 0.0
    R = Rotation.from_rotvec(rng.normal(0, 0.35, (8, 3))).as_matrix()
    uv = np.einsum("fij,pj->fpi", R[:, :2], Xp)
    res = tomasi_kanade(uv)
    assert res.status == "degenerate" and not res.usable


def test_two_views_do_not_fix_the_metric_upgrade():
    uv, _, _ = orthographic_scene(3, n_views=2)
    res = tomasi_kanade(uv)
    assert res.status == "degenerate"


def test_non_positive_definite_linear_estimate_is_repaired():
    # cameras whose rows violate orthonormality badly make the linear Q Q^T indefinite
    # (seed 7: the linear estimate has eigenvalues -0.26, 0.71, 1.33)
    M = np.random.default_rng(7).normal(size=(5, 2, 3))
    Q, status, _ = metric_upgrade(M)
    assert status == "upgrade_clipped"
    assert np.all(np.linalg.eigvalsh(Q @ Q.T) > 0)


@pytest.mark.parametrize("shape", [(3, 10), (3, 10, 3), (1, 10, 2), (4, 3, 2)])
def test_bad_shapes_raise(shape):
    with pytest.raises(ValueError, match="n_views"):
        tomasi_kanade(np.zeros(shape))


def test_half_missing_inf_and_bad_camera_raise():
    uv, _, _ = orthographic_scene(5)
    uv[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN in both u and v"):
        affine_factorization(uv)
    uv[0, 0, 0] = np.inf
    with pytest.raises(ValueError, match="NaN or inf"):
        affine_factorization(uv)
    with pytest.raises(ValueError, match="camera"):
        tomasi_kanade(uv, camera="perspective")


# -- missing points ----------------------------------------------------------------------------------

def with_missing(uv, seen):
    return np.where(seen[..., None], uv, np.nan)


def random_visibility(seed, n_views, n_points, missing):
    """Each observation dropped with probability ``missing``; points left in < 2 views kept."""
    seen = np.random.default_rng(seed).uniform(size=(n_views, n_points)) >= missing
    seen[:, seen.sum(axis=0) < 2] = True
    return seen


def band_visibility(n_views, n_points, width):
    """Each point seen in ``width`` consecutive views, as a point on a turning object is; the
    first views of the bands spread evenly over the sequence."""
    start = np.arange(n_points) * (n_views - width + 1) // n_points
    f = np.arange(n_views)[:, None]
    return (f >= start) & (f < start + width)


@pytest.mark.parametrize("kind", ["random 50 %", "bands of 6 of 16 views"])
def test_missing_points_noise_free_structure_is_exact(kind):
    n_views = 10 if kind.startswith("random") else 16
    uv, X, R = orthographic_scene(30, n_views=n_views, n_points=60)
    seen = (random_visibility(30, n_views, 60, 0.5) if kind.startswith("random")
            else band_visibility(n_views, 60, 6))
    assert 1 - seen.mean() > 0.4  # the case misses 44 % (random) and 62.5 % (bands)
    res = tomasi_kanade(with_missing(uv, seen))
    assert res.status == "ok" and res.alternations > 0, res.message
    # the alternation stops when no fitted point moves by 1e-12 of the ~100 px image spread:
    # 1e-8 of an object of size 100 is far above that and far below any noise
    assert align_similarity(res.points, X, allow_reflection=True).rms < 1e-8
    rel_true = R @ R[0].T
    mirror = np.diag([1.0, 1.0, -1.0])
    err = min(np.abs(res.R_cam_world - rel_true).max(),
              np.abs(mirror @ res.R_cam_world @ mirror - rel_true).max())
    assert err < 1e-9  # as above, for unit rotation entries
    assert res.rms_residual_px < 1e-9


def test_missing_points_error_grows_smoothly_with_the_missing_fraction():
    fractions = [0.0, 0.2, 0.4, 0.6]
    err, sig_hat = [], []
    for missing in fractions:
        e, s = [], []
        for seed in range(5):
            uv, X, _ = orthographic_scene(40 + seed, n_views=10, n_points=50, sigma=1.0)
            res = tomasi_kanade(with_missing(uv, random_visibility(seed, 10, 50, missing)))
            assert res.status == "ok", res.message
            e.append(align_similarity(res.points, X, allow_reflection=True).rms)
            s.append(res.sigma_px)
        err.append(np.mean(e))
        sig_hat.append(np.mean(s))
    err = np.array(err)
    # the residual keeps returning the injected 1 px once the 8 F + 3 P - 12 fitted degrees of
    # freedom are removed from the observed ones (fewer: ~300 at 60 % missing, so within 6 %)
    np.testing.assert_allclose(sig_hat, 1.0, atol=0.06)
    # fewer observations, larger error: it grows at every step (measured 0.92, 1.08, 1.43, 2.0 px),
    # smoothly: never more than 1.6x per step of 20 %, and within 2.5x of the complete-data error
    assert np.all(np.diff(err) > 0) and np.all(err[1:] / err[:-1] < 1.6), err
    assert err[-1] < 2.5 * err[0], err


def test_missing_points_need_four_per_view_and_two_views_per_point():
    uv, _, _ = orthographic_scene(6, n_views=5, n_points=10)
    seen = np.ones((5, 10), bool)
    seen[2, :7] = False
    with pytest.raises(ValueError, match="view 2 sees 3"):
        tomasi_kanade(with_missing(uv, seen))
    seen = np.ones((5, 10), bool)
    seen[1:, 4] = False
    with pytest.raises(ValueError, match="point 4 is seen in 1"):
        tomasi_kanade(with_missing(uv, seen))


REALDATA = Path(__file__).resolve().parents[1].parent / "shared" / "realdata"


def test_real_dinosaur_turntable_steps_are_ten_degrees():
    """Supplementary real-data check: the Oxford dinosaur turns 10 degrees per frame (9.987 mean,
    per its PROVENANCE). Frames 20-24 share 137 complete tracks, free of gross outliers (other
    windows contain outlier tracks, which a plain factorisation does not reject)."""
    path = REALDATA / "oxford_dinosaur" / "viff.xy"
    if not path.exists():
        pytest.skip(f"real data not found at {path}")
    d = np.loadtxt(path)
    first, k = 20, 5
    window = d[:, 2 * first:2 * (first + k)]
    rows = window[np.all(window >= 0, axis=1)]
    uv = rows.reshape(-1, k, 2).transpose(1, 0, 2)[..., ::-1]  # this copy stores (row, col)
    res = tomasi_kanade(uv, camera="weak_perspective")
    assert res.status == "ok" and uv.shape[1] == 137
    # the object is small against its distance: the affine model leaves ~0.6 px (tracking noise
    # plus perspective), below 1 px
    assert res.sigma_px < 1.0
    steps = Rotation.from_matrix(res.R_cam_world[1:] @ res.R_cam_world[:-1].transpose(0, 2, 1))
    angles = np.degrees(steps.magnitude())
    # each step 10 degrees to within 0.75 (measured 9.9-10.5: perspective and tracking noise)
    assert np.all(np.abs(angles - 9.987) < 0.75)
    # about one common axis (a turntable): every step's axis within 1 degree of their mean
    # (measured 0.2-0.35)
    axes = steps.as_rotvec() / steps.magnitude()[:, None]
    mean_axis = axes.mean(axis=0) / np.linalg.norm(axes.mean(axis=0))
    assert np.all(np.degrees(np.arccos(np.clip(axes @ mean_axis, -1, 1))) < 1)


def test_real_dinosaur_partial_tracks_turn_ten_degrees_per_frame():
    """Supplementary real-data check with missing points: frames 20-24 with every track seen in
    two of them (884 tracks, 41 % of the observations missing) instead of the 137 complete ones."""
    path = REALDATA / "oxford_dinosaur" / "viff.xy"
    if not path.exists():
        pytest.skip(f"real data not found at {path}")
    d = np.loadtxt(path)
    first, k = 20, 5
    window = d[:, 2 * first:2 * (first + k)].reshape(len(d), k, 2)
    seen = np.all(window >= 0, axis=-1)
    keep = seen.sum(axis=1) >= 2
    uv = np.where(seen[keep][..., None], window[keep], np.nan).transpose(1, 0, 2)[..., ::-1]
    res = tomasi_kanade(uv, camera="weak_perspective")
    assert res.status == "ok" and uv.shape[1] == 884 and res.alternations > 0
    # tracking noise, perspective and the outlier tracks the complete window excludes: 0.80 px
    assert res.sigma_px < 1.0
    steps = Rotation.from_matrix(res.R_cam_world[1:] @ res.R_cam_world[:-1].transpose(0, 2, 1))
    # measured 9.3-11.9 deg: the partial tracks pull the steps up to 2 deg off the 9.987 mean
    # (complete tracks: 0.5 deg), bound 2.5
    assert np.all(np.abs(np.degrees(steps.magnitude()) - 9.987) < 2.5)
