"""Quan--Kanade line factorisation against seeded synthetic affine-camera data."""

import itertools

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from reconstruct.scan.factorization import quan_kanade as qk


def line_scene(seed, n_views=3, n_lines=21, span_deg=45.0, weak_perspective=False):
    """Segments 100-250 units long about a 300-unit cube, seen by affine cameras turning
    ``span_deg`` about the object's vertical axis from 20 degrees above the horizon (about 300 px
    across). Lines shorter than 60 px in some view (nearly along a viewing direction) are
    redrawn, as a line detector would not deliver them."""
    rng = np.random.default_rng(seed)
    cams = []
    for a in np.linspace(0, span_deg, n_views):
        R = Rotation.from_euler("zx", [a, 110], degrees=True).as_matrix()
        if weak_perspective:
            K = np.eye(2) * rng.uniform(0.9, 1.1)
        else:  # uncalibrated: skew, aspect ratio and scale
            K = np.array([[1.0, 0.05], [0.0, 1.1]]) * rng.uniform(0.9, 1.1)
        cams.append(np.hstack([K @ R[:2], (256 + rng.uniform(-20, 20, 2))[:, None]]))
    cams = np.array(cams)

    def project(X):
        return np.einsum("fij,pj->fpi", cams[:, :, :3], X) + cams[:, None, :, 3]

    P1, P2 = np.zeros((0, 3)), np.zeros((0, 3))
    while len(P1) < n_lines:
        Q1 = rng.uniform(-150, 150, (4 * n_lines, 3))
        d = rng.normal(size=(4 * n_lines, 3))
        Q2 = Q1 + rng.uniform(100, 250, (4 * n_lines, 1)) * d / np.linalg.norm(d, axis=1,
                                                                                keepdims=True)
        keep = np.linalg.norm(project(Q2) - project(Q1), axis=-1).min(axis=0) > 60
        P1, P2 = np.vstack([P1, Q1[keep]]), np.vstack([P2, Q2[keep]])
    P1, P2 = P1[:n_lines], P2[:n_lines]
    return np.stack([project(P1), project(P2)], axis=2), cams, P1, P2


def camera_affine_error(cams_est, cams_true):
    """Max relative misfit of ``cams_est = cams_true o (affine map of space)``: 0 iff the two
    camera sets are the same up to the affine ambiguity."""
    A = np.concatenate([cams_true.reshape(-1, 4), np.tile([0, 0, 0, 1.0], (1, 1))])
    B = np.concatenate([cams_est.reshape(-1, 4), np.tile([0, 0, 0, 1.0], (1, 1))])
    H = np.linalg.lstsq(A, B, rcond=None)[0]
    return np.abs(A @ H - B).max() / np.abs(B).max()


def test_trilinear_constraint_and_linear_tensor():
    rng = np.random.default_rng(0)
    M = rng.normal(size=(3, 2, 3))
    x = rng.normal(size=(9, 3))
    u = np.einsum("fij,mj->fmi", M, x) * rng.uniform(0.5, 2, (3, 9, 1))
    T = qk.tensor_from_cameras(*M)
    # eq. (9) vanishes for every projected point (round-off of 2x2x2 products of O(1) numbers)
    assert np.abs(qk.trilinear_rows(*u) @ T.ravel()).max() < 1e-12 * np.abs(T).max()
    T_est, sig = qk.estimate_tensor(*u)
    T = T / np.linalg.norm(T)
    assert min(np.abs(T_est - T).max(), np.abs(T_est + T).max()) < 1e-10  # round-off, 9x8 SVD
    assert sig[-1] < 1e-12 * sig[0]


def normal_form(M):
    """Bring three 1D cameras to the paper's normal form (13)-(14) by a projective map of P^2."""
    H = np.linalg.inv(np.vstack([M[0], [0.3, -0.2, 1.0]]))
    N = M @ H
    c = N[1, :, 2]
    H2 = np.eye(3)
    H2[2, :2] = -N[1, :, :2].T @ c / (c @ c)
    N = N @ H2
    alpha = N[1, 0, 0] / N[1, 1, 2]  # first column of A~ = alpha (a1, a2), with a = (c2, -c1)
    N = N @ np.diag([1, 1, alpha])
    N[1] /= alpha
    return N


def test_paper_equations_17_18_hold_with_our_component_order():
    rng = np.random.default_rng(1)
    N = normal_form(rng.normal(size=(3, 2, 3)))
    a1, a2 = N[1, :, 0]
    rho = N[1, 0, 1] / a1
    T = qk.tensor_from_cameras(*N)
    ours = {1 + i + 2 * j + 4 * k: T[i, j, k] for i, j, k in itertools.product(range(2), repeat=3)}
    printed = {15 - (4 * (k + 1) + 2 * (j + 1) + (i + 1)): T[i, j, k]
               for i, j, k in itertools.product(range(2), repeat=3)}

    def eq17_18(t):
        q = ((t[3] * t[8] - t[4] * t[7]) * a1 * a1
             + (t[2] * t[7] + t[4] * t[5] - t[1] * t[8] - t[3] * t[6]) * a1 * a2
             + (t[1] * t[6] - t[2] * t[5]) * a2 * a2)
        r = (t[3] * a1 - t[1] * a2) * rho + (t[2] * a2 - t[4] * a1)
        return abs(q), abs(r)

    scale = np.abs(T).max() ** 2
    assert max(eq17_18(ours)) < 1e-12 * scale  # round-off of products of O(1) entries
    assert max(eq17_18(printed)) > 1e-3 * scale  # the printed order does not satisfy them
    # and the solver recovers this normal form as one of its two solutions
    sols, complex_ = qk.cameras_from_tensor(T / np.linalg.norm(T))
    assert not complex_
    errs = [np.abs(S[1] / S[1, 0, 0] - N[1] / N[1, 0, 0]).max() for S in sols]
    assert min(errs) < 1e-9  # round-off through a quadratic root and a 4x3 solve


def test_minimal_case_gives_two_solutions_one_of_them_the_truth():
    seg, cams, _, _ = line_scene(2, n_lines=7)
    sols = qk.quan_kanade_three_views(seg)
    assert len(sols) == 2
    seg_n, _, _ = qk._normalise(seg)
    u = qk.image_directions(seg_n)
    T, _ = qk.estimate_tensor(*u)
    # both sets of 1D cameras reproduce the (exact, 7-line) tensor
    for Ms in qk.cameras_from_tensor(T)[0]:
        Tm = qk.tensor_from_cameras(*Ms)
        Tm /= np.linalg.norm(Tm) * np.sign(np.sum(Tm * T))
        assert np.abs(Tm - T).max() < 1e-10  # round-off
    # the better one is the truth up to an affine map of space, and reprojects exactly;
    # tolerances: round-off through ~10 SVDs of well-conditioned 3x4 .. 21x7 systems, pixels ~300
    best, other = sols
    assert camera_affine_error(best.cameras, cams) < 1e-10
    assert best.residual_px < 1e-9
    # the other solution fits the directions exactly too, but not the translations (eq. 20):
    # in this scene it leaves a residual of ~0.1 px, far above round-off
    assert camera_affine_error(other.cameras, cams) > 1e-4
    assert other.residual_px > 1e-3


def test_direction_reconstruction_is_projective_image_of_truth():
    seg, cams, P1, P2 = line_scene(3, n_lines=12)
    seg_n, _, scale = qk._normalise(seg)
    u = qk.image_directions(seg_n)
    T, _ = qk.estimate_tensor(*u)
    d_true = P2 - P1
    errs = []
    for Ms in qk.cameras_from_tensor(T)[0]:
        x = qk.reconstruct_directions(Ms, u)
        # find H with x ~ H d_true (DLT): x cross (H d) = 0
        rows = []
        for xi, di in zip(x, d_true):
            sk = np.array([[0, -xi[2], xi[1]], [xi[2], 0, -xi[0]], [-xi[1], xi[0], 0]])
            rows.append(np.kron(sk, di))
        sv = np.linalg.svd(np.vstack(rows), compute_uv=False)
        errs.append(sv[-1] / sv[0])
    assert min(errs) < 1e-12  # exact for the true solution (round-off)
    assert max(errs) > 1e-4  # the other solution is not a projective image of the truth


def test_translation_system_has_two_dimensional_null_space():
    # besides the scale, a shift along the first camera's viewing direction is a gauge freedom
    seg, cams, _, _ = line_scene(4, n_views=4, n_lines=10)
    seg_n, _, scale = qk._normalise(seg)
    W_T = qk.translation_system(cams[:, :, :3] * scale[:, None, None], qk.image_lines(seg_n))
    sv = np.linalg.svd(W_T, compute_uv=False)
    assert sv[-2] < 1e-12 * sv[0] and sv[-3] > 1e-6 * sv[0]  # 2 round-off zeros, then O(1e-2)


@pytest.mark.parametrize("n_views", [4, 6, 12])
def test_factorisation_is_exact_without_noise(n_views):
    seg, cams, _, _ = line_scene(5, n_views=n_views)
    for it in (0, 20):
        rec = qk.quan_kanade(seg, refine_iterations=it)
        assert rec.status == "ok"
        assert camera_affine_error(rec.cameras, cams) < 1e-9  # round-off
        assert rec.residual_px < 1e-8  # round-off, pixels ~300


def test_factorisation_error_grows_smoothly_with_noise():
    seg, cams, _, _ = line_scene(6, n_views=8)
    mid_true = seg.mean(axis=2)
    sigmas = [0.1, 0.3, 1.0]
    acc, res = [], []
    rng = np.random.default_rng(6)
    for sigma in sigmas:
        a, r = [], []
        for _ in range(8):
            rec = qk.quan_kanade(seg + rng.normal(0, sigma, seg.shape))
            proj = qk.project_lines(rec.cameras, rec.line_points, rec.line_directions)
            a.append(np.mean(np.abs(np.sum(proj[..., :2] * mid_true, -1) + proj[..., 2])))
            r.append(rec.residual_px)
        acc.append(np.mean(a))
        res.append(np.mean(r))
    acc, res = np.array(acc) / sigmas, np.array(res) / sigmas
    # error proportional to noise: each ratio within 35 % of the median (8 draws each scatter by
    # ~15 %, and the linear method is slightly nonlinear in the noise at 1 px)
    assert np.all(np.abs(acc / np.median(acc) - 1) < 0.35)
    # the midpoint residual is of the order of the noise: the measured midpoint lies N(0, s^2/2)
    # off the true line, mean |.| = s / sqrt(pi) = 0.56 s; a fit over 8 views sits within a
    # factor 2 of that (below it from over-fitting, above it from inefficiency)
    assert np.all((res > 0.28) & (res < 1.13))


def test_euclidean_upgrade_recovers_angles_between_lines():
    seg, cams, P1, P2 = line_scene(7, n_views=6, weak_perspective=True)
    rec = qk.euclidean_upgrade(qk.quan_kanade(seg))
    assert rec.status == "ok"
    d_true = (P2 - P1) / np.linalg.norm(P2 - P1, axis=1, keepdims=True)
    # |cos| of the angle between every pair of lines is similarity-invariant
    cos_est = np.abs(rec.line_directions @ rec.line_directions.T)
    assert np.abs(cos_est - np.abs(d_true @ d_true.T)).max() < 1e-8  # round-off
    # the upgraded cameras have orthogonal rows of equal length (weak perspective)
    A = rec.cameras[:, :, :3]
    G = A @ A.transpose(0, 2, 1)
    assert np.abs(G[:, 0, 1]).max() < 1e-8 * G[:, 0, 0].max()
    assert np.allclose(G[:, 0, 0], G[:, 1, 1], rtol=1e-8)


def test_euclidean_upgrade_enforces_positive_definiteness():
    # heavy noise (8 px) on 4 views and 8 lines: in this seeded run the linear estimate of X X^T
    # is indefinite in 3 of 10 draws (and one draw is too noisy for the factorisation itself,
    # "ill_conditioned"); the upgrade must then still give rows of equal length and orthogonal in
    # the least-squares sense, from a positive-definite X X^T
    seg, _, _, _ = line_scene(8, n_views=4, n_lines=8, weak_perspective=True)
    rng = np.random.default_rng(8)
    statuses = []
    for _ in range(10):
        rec = qk.euclidean_upgrade(qk.quan_kanade(seg + rng.normal(0, 8.0, seg.shape)))
        statuses.append(rec.status)
        assert np.all(np.isfinite(rec.line_directions)) and np.all(np.isfinite(rec.cameras))
    assert "upgrade_clipped" in statuses
    assert set(statuses) <= {"ok", "upgrade_clipped", "ill_conditioned"}


def test_fit_line_recovers_a_segment():
    rng = np.random.default_rng(9)
    t = np.linspace(0, 1, 200)[:, None]
    p = np.array([10.0, 20.0]) + t * np.array([100.0, 50.0])
    seg = qk.fit_line(p + rng.uniform(-0.5, 0.5, p.shape))
    d = (seg[1] - seg[0]) / np.linalg.norm(seg[1] - seg[0])
    # 200 points with uniform +-0.5 px noise: direction to ~1e-3 rad, ends to ~0.3 px
    assert abs(abs(d @ np.array([2, 1]) / np.sqrt(5)) - 1) < 1e-5
    assert np.linalg.norm(seg[0] - p[0]) < 1.0 or np.linalg.norm(seg[1] - p[0]) < 1.0


@pytest.mark.parametrize("shape", [(3, 7, 2), (3, 7, 2, 3), (2, 7, 2, 2), (3, 6, 2, 2)])
def test_bad_shapes_raise(shape):
    with pytest.raises(ValueError, match="n_views, n_lines, 2, 2"):
        qk.quan_kanade_three_views(np.ones(shape))


def test_bad_values_raise():
    seg, _, _, _ = line_scene(10, n_views=4)
    with pytest.raises(ValueError, match="shape \\(3, n_lines"):
        qk.quan_kanade_three_views(seg)
    with pytest.raises(ValueError, match="n_views >= 4"):
        qk.quan_kanade(seg[:3])
    bad = seg.copy()
    bad[0, 0, 1] = bad[0, 0, 0]
    with pytest.raises(ValueError, match="distinct endpoints"):
        qk.quan_kanade(bad)
    with pytest.raises(ValueError, match="refine_iterations"):
        qk.quan_kanade(seg, refine_iterations=-1)
    with pytest.raises(ValueError, match="k >= 2"):
        qk.fit_line(np.zeros((1, 2)))


def test_coplanar_directions_are_degenerate():
    seg, _, P1, P2 = line_scene(11, n_views=5)
    rng = np.random.default_rng(11)
    # all lines parallel to the z = 0 plane: the directions span only a 2D space
    d = rng.normal(size=(21, 3))
    d[:, 2] = 0
    cams = line_scene(11, n_views=5)[1]
    Q2 = P1 + 100 * d / np.linalg.norm(d, axis=1, keepdims=True)
    proj = lambda X: np.einsum("fij,pj->fpi", cams[:, :, :3], X) + cams[:, None, :, 3]
    rec = qk.quan_kanade(np.stack([proj(P1), proj(Q2)], axis=2))
    assert rec.status == "degenerate" and not rec.usable


def test_segment_endpoints_are_the_true_ones_up_to_the_affine_map():
    seg, cams, P1, P2 = line_scene(12, n_views=5, n_lines=10)
    rec = qk.quan_kanade(seg)
    X = qk.segment_endpoints_3d(rec, seg, view=2)
    # noise-free: the 3D endpoints reproject onto the image endpoints in every view (round-off,
    # pixels ~300)
    proj = np.einsum("fij,mej->fmei", rec.cameras[:, :, :3], X) + rec.cameras[:, None, None, :, 3]
    assert np.abs(proj - seg).max() < 1e-8
    with pytest.raises(ValueError, match="view"):
        qk.segment_endpoints_3d(rec, seg, view=5)


def cube_lines(frames, step_deg, noise, seed):
    """The simulator's szeliski93-cube-lines turntable preset (15 segments of a cube of side 100,
    perspective camera 45 deg above the table) as ``(n_views, 15, 2, 2)`` endpoints, pixels."""
    from turntable_sim.presets import simulate
    s = simulate("lines", "szeliski93-cube-lines", tracks_only=True, frames=frames,
                 step_deg=step_deg, noise=noise, seed=seed).segments
    seg = np.full((frames, int(s[:, 1].max()) + 1, 2, 2), np.nan)
    seg[s[:, 0].astype(int), s[:, 1].astype(int)] = s[:, 2:6].reshape(-1, 2, 2)
    return seg


def turn_angles_deg(rec):
    """Rotation angle of each upgraded camera relative to the first, degrees."""
    U, _, Vt = np.linalg.svd(rec.cameras[:, :, :3], full_matrices=False)
    rows = U @ Vt
    R = np.concatenate([rows, np.cross(rows[:, 0], rows[:, 1])[:, None]], axis=1)
    cos = (np.trace(R @ R[0].T, axis1=1, axis2=2) - 1) / 2
    return np.degrees(np.arccos(np.clip(cos, -1, 1)))


@pytest.mark.parametrize("seed", range(3))
def test_cube_lines_with_noise_at_4_degree_steps(seed):
    # 8 views 4 deg apart, 0.5 px: the anchor-triplet tensors are barely determined here (the
    # last two singular values of system (9) within a factor 2) and their depths used to send
    # view 5 45-50 deg off (residual 5-60 px); the unit-depth start fits
    seg = cube_lines(8, 4.0, 0.5, seed)
    affine = qk.quan_kanade(seg)
    assert affine.usable and "unit depths" in affine.message
    rec = qk.euclidean_upgrade(affine)
    assert rec.usable
    # 0.5 px endpoint noise leaves midpoints 0.35 px off the true line (mean |.|); the affine
    # model's misfit of this perspective scene adds 0.04 px (noise-free residual): 0.36-0.39 px
    # measured in the three seeds
    assert rec.residual_px < 0.5
    # the affine upgrade of a perspective scene is 1 deg off noise-free; with noise the views are
    # within 4.4 deg of the truth in these seeds (the depth axis carries the noise): bound 6
    assert np.abs(turn_angles_deg(rec) - 4.0 * np.arange(8)).max() < 6.0


def test_cube_lines_turning_too_little_for_the_noise_is_ill_conditioned():
    # 8 views 1 deg apart: without noise fine (rotations within 0.1 deg); at 0.5 px the fourth
    # singular value of W_D is 0.17-0.21 of the third and the rotations come out up to 10 deg
    # wrong on a 7 deg turn: refused
    assert qk.quan_kanade(cube_lines(8, 1.0, 0.0, 0)).status == "ok"
    rec = qk.quan_kanade(cube_lines(8, 1.0, 0.5, 0))
    assert rec.status == "ill_conditioned" and not rec.usable
    assert "turn too little" in rec.message
    assert not qk.euclidean_upgrade(rec).usable


# -- eq. (22): the minimal representation of the lines ---------------------------------------------

@pytest.mark.parametrize("n_views", [3, 6])
def test_minimal_representation_is_exact_without_noise(n_views):
    seg, cams, P1, P2 = line_scene(13, n_views=n_views)
    d_true = P2 - P1
    # the scene exercises all three of the paper's representations (largest direction component)
    assert set(np.argmax(np.abs(d_true), axis=1)) == {0, 1, 2}
    rec = (qk.quan_kanade_three_views(seg, shape="minimal")[0] if n_views == 3
           else qk.quan_kanade(seg, shape="minimal"))
    assert rec.usable
    assert camera_affine_error(rec.cameras, cams) < 1e-9  # round-off, as for eq. (21)
    # the lines are the true ones up to the affine map: their endpoints reproject onto the image
    # endpoints in every view (round-off, pixels ~300)
    X = qk.segment_endpoints_3d(rec, seg, view=1)
    proj = np.einsum("fij,mej->fmei", rec.cameras[:, :, :3], X) + rec.cameras[:, None, None, :, 3]
    assert np.abs(proj - seg).max() < 1e-8


def test_minimal_representation_has_the_noise_behaviour_of_the_pencil():
    # both use the same cameras; eq. (21) takes each line's direction from the plane normals, which
    # carry the same information as the image directions eq. (22) takes it from, so the two differ
    # by little: measured on the tables' setting (bench/factorization.py --part qk, 3 and 8 views,
    # +-0.5 to +-5.5 px) within 0.5 % in every cell
    seg, _, _, _ = line_scene(14, n_views=8)
    mid_true = seg.mean(axis=2)
    rng = np.random.default_rng(14)
    acc = {shape: [] for shape in qk.SHAPES}
    for _ in range(6):
        noisy = seg + rng.normal(0, 1.0, seg.shape)
        for shape in qk.SHAPES:
            rec = qk.quan_kanade(noisy, shape=shape)
            proj = qk.project_lines(rec.cameras, rec.line_points, rec.line_directions)
            acc[shape].append(np.mean(np.abs(np.sum(proj[..., :2] * mid_true, -1) + proj[..., 2])))
    ratio = np.mean(acc["minimal"]) / np.mean(acc["pencil"])
    # same draws for both: the ratio scatters far less than either error (1.0000 measured here);
    # 10 % leaves room for other scenes, and still catches a wrong representation or coordinate
    assert 0.9 < ratio < 1.1, ratio


def test_bad_shape_method_and_directions_raise():
    seg, cams, _, _ = line_scene(15, n_views=4)
    with pytest.raises(ValueError, match="shape must be one of"):
        qk.quan_kanade(seg, shape="plucker")
    with pytest.raises(ValueError, match="shape must be one of"):
        qk.quan_kanade_three_views(seg[:3], shape="")
    with pytest.raises(ValueError, match="directions of shape \\(21, 3\\)"):
        qk.lines_minimal(cams, qk.image_lines(seg), np.ones((20, 3)))


# -- lines missing from some views -----------------------------------------------------------------

def drop_lines(seg, seed, fraction):
    """``seg`` with each (view, line) dropped (NaN) with probability ``fraction``; lines left in
    fewer than 3 views are kept whole. Returns the segments and the dropped mask."""
    miss = np.random.default_rng(seed).uniform(size=seg.shape[:2]) < fraction
    miss[:, (~miss).sum(axis=0) < 3] = False
    out = seg.copy()
    out[miss] = np.nan
    return out, miss


@pytest.mark.parametrize("n_views,fraction", [(6, 0.2), (12, 0.4)])
def test_missing_lines_noise_free_reconstruction_is_exact(n_views, fraction):
    seg, cams, _, _ = line_scene(5, n_views=n_views)
    partial, miss = drop_lines(seg, 1, fraction)
    assert miss.mean() > fraction - 0.05        # 17 % and 41 % dropped
    for shape in qk.SHAPES:
        rec = qk.quan_kanade(partial, shape=shape)
        assert rec.status == "ok" and "sub-block" in rec.message and "missing" in rec.message
        # round-off through the sub-block's algorithm, the growth and the alternation (1e-12 of
        # the spread), pixels ~300
        assert camera_affine_error(rec.cameras, cams) < 1e-9
        assert rec.residual_px < 1e-8
    # the lines are right in the views that do not see them too: endpoints carried from view 1
    # reproject onto the true segments everywhere (NaN for the lines view 1 misses)
    X = qk.segment_endpoints_3d(rec, partial, view=1)
    proj = np.einsum("fij,mej->fmei", rec.cameras[:, :, :3], X) + rec.cameras[:, None, None, :, 3]
    seen_1 = ~miss[1]
    assert np.isnan(X[~seen_1]).all() and np.abs(proj[:, seen_1] - seg[:, seen_1]).max() < 1e-8


def test_missing_lines_error_grows_with_the_missing_fraction():
    acc = []
    for fraction in (0.0, 0.15, 0.3):
        a = []
        for seed in range(4):
            seg, _, _, _ = line_scene(20 + seed, n_views=8)
            rng = np.random.default_rng(seed)
            noisy, _ = drop_lines(seg + rng.normal(0, 1.0, seg.shape), seed, fraction)
            rec = qk.quan_kanade(noisy)
            assert rec.usable, rec.message
            proj = qk.project_lines(rec.cameras, rec.line_points, rec.line_directions)
            mid = seg.mean(axis=2)
            a.append(np.mean(np.abs(np.sum(proj[..., :2] * mid, -1) + proj[..., 2])))
        acc.append(np.mean(a))
    # fewer observations, larger error (measured 0.92, 1.05, 1.64 px), smoothly: never more than
    # 2x per step of 15 % (4 draws per mean scatter by ~15 %)
    assert np.all(np.diff(acc) > 0) and np.all(np.array(acc[1:]) / acc[:-1] < 2.0), acc


def test_missing_lines_bad_input_raises():
    seg, _, _, _ = line_scene(16, n_views=5)
    partial = seg.copy()
    partial[2:, 0] = np.nan                     # line 0 in views 0 and 1 only
    with pytest.raises(ValueError, match="line 0 is seen in 2"):
        qk.quan_kanade(partial)
    partial = seg.copy()
    partial[3, :15] = np.nan                    # view 3 sees 6 lines
    with pytest.raises(ValueError, match="view 3 sees 6"):
        qk.quan_kanade(partial)
    partial = seg.copy()
    partial[1, 4, 0] = np.nan                   # one endpoint only
    with pytest.raises(ValueError, match="all four coordinates"):
        qk.quan_kanade(partial)
    partial = seg.copy()
    partial[1, 4] = np.nan
    with pytest.raises(ValueError, match="refine_iterations >= 1"):
        qk.quan_kanade(partial, refine_iterations=0)
    with pytest.raises(ValueError, match="NaN"):
        qk.quan_kanade_three_views(partial[:3])
