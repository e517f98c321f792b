"""Projective structure recovery (Szeliski & Kang 1993, eq. 7 and section 8.4) and its upgrade.

Eq. 7 replaces each frame's rigid motion and the camera by an arbitrary ``M_j`` (9) and
``t_j = (t_x, t_y, 0)``: ``u = ((M_j p)_0 + t_x, (M_j p)_1 + t_y) / ((M_j p)_2 + 1)``, i.e. the
camera ``P_j = [M_j | (t_x, t_y, 1)]`` with ``P_j[2, 3] = 1``. Points and cameras are recovered up to
a 3D projective transform (15 dof), of which frame 0 fixes 11; the other 4 are left to the LM damping
(see :func:`reconstruct_projective`).

* The images are normalised by a fixed 2D similarity ``(uv - pp) / f`` of the given (possibly only
  guessed) camera, purely for conditioning; the whitening is scaled by ``f`` so a unit residual is
  still one standard deviation. Projective recovery itself uses nothing of the calibration.
* The start is the Euclidean flat start of :func:`reconstruct.scan.starts.flat_start` written as
  projective cameras (:func:`projective_from_euclidean`), so Euclidean and projective solves start
  from the same place and can be compared iteration by iteration (the paper's figure 13b).
* Errors are measured after the best 3D projective alignment to the truth
  (:func:`reconstruct.geometry.line_align.align_to_lines` with ``kind="projective"``).
* Upgrade with known calibration (:func:`upgrade_known_calibration`): the dual absolute quadric
  ``Q`` from ``P_j Q P_jᵀ ∝ I`` (normalised cameras of a calibrated camera), linear in ``Q``,
  rank 3 enforced, ``Q = G diag(1, 1, 1, 0) Gᵀ``; then :func:`euclidean_from_projective` refines the
  upgraded structure by Euclidean bundle adjustment (free motion).
* Upgrade with known right angles (:func:`upgrade_right_angles`): the plane at infinity from the
  vanishing points of parallel segments, then the absolute conic from perpendicular directions
  and square pixels; the intrinsics are recovered.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from reconstruct.engine import SolveOptions, solve
from reconstruct.geometry.align import apply_homogeneous
from reconstruct.geometry.line_align import align_to_lines
from reconstruct.geometry.model import TurntableModel, recommended_masks
from reconstruct.geometry.problem import Params
from reconstruct.geometry.rig import Camera
from reconstruct.geometry.rotations import quat_from_matrix
from reconstruct.geometry.status import DEGENERATE, OK, Outcome
from reconstruct.scan.inputs import ProblemInputs, build_model, perpendicular_px
from reconstruct.scan.lines import LineResult, LineSfmOptions, LineTruth, reconstruct_segments, rms, truth_pairs
from reconstruct.scan.depth import depth_checked_solve
from reconstruct.scan.starts import flat_start



def projective_model(inputs: ProblemInputs, camera: Camera) -> TurntableModel:
    """Eq. 7 over every observation of ``inputs``, in image coordinates normalised by the camera's
    ``pp`` and ``f_px`` (whitening scaled to match)."""
    uv_n = (inputs.uv - np.asarray(camera.pp)) / camera.f_px
    return TurntableModel(inputs.ipoint, inputs.iframe, uv_n, n_points=inputs.n_points,
                          n_frames=inputs.n_frames, motion="projective",
                          sqrt_info=inputs.sqrt_info * camera.f_px)


def projective_from_euclidean(R_cam_obj: np.ndarray, t_cam_obj: np.ndarray) -> np.ndarray:
    """Eq. 7 frame blocks ``(F, 11)`` (``M_j`` row-major, then ``t_x, t_y``) equal to normalised
    pinhole poses ``p_in_cam = R p + t`` (``(F, 3, 3)``, ``(F, 3)``, ``t_z != 0``): the camera
    ``[R | t] / t_z``."""
    tz = t_cam_obj[:, 2]
    if np.any(tz == 0):
        raise ValueError("a pose with t_z = 0 (object origin in the camera's focal plane) has no "
                         "eq. 7 form (P[2, 3] = 1)")
    M = R_cam_obj / tz[:, None, None]
    return np.hstack([M.reshape(-1, 9), t_cam_obj[:, :2] / tz[:, None]])


def camera_matrices(model: TurntableModel, params: Params) -> np.ndarray:
    """``(F, 3, 4)`` projective cameras ``[M_j | T_j - M_j c]`` with ``T_j = (t_x, t_y, 1)`` acting
    on homogeneous object points (normalised image coordinates)."""
    M = model.value(params, "M_j").reshape(-1, 3, 3)
    T = np.hstack([model.value(params, "t_xy_j"), np.ones((model.n_frames, 1))])
    c = model.value(params, "c")
    return np.concatenate([M, (T - M @ c)[:, :, None]], axis=2)


@dataclass
class ProjectiveResult(Outcome):
    """Outcome of :func:`reconstruct_projective`.

    Attributes
    ----------
    status : "ok" or the engine status.
    message : str
    inputs : ProblemInputs ; camera : the normalising camera.
    model : TurntableModel (motion "projective", normalised images) ; params : Params
    history : list of dict, engine entries plus ``perp_px``/``point_px`` (pixels) and, with a truth,
        ``err3d_lines``/``err3d_points`` after the best projective alignment.
    iterations : int
    """

    status: str
    message: str
    inputs: ProblemInputs
    camera: Camera
    model: TurntableModel
    params: Params
    history: list = field(default_factory=list)
    iterations: int = 0

    @property
    def usable(self) -> bool:
        return self.status == OK

    def cameras(self) -> np.ndarray:
        """``(F, 3, 4)`` cameras in normalised image coordinates."""
        return camera_matrices(self.model, self.params)


def _pixel_metrics(inputs: ProblemInputs, model: TurntableModel, camera: Camera) -> dict:
    pts = ~inputs.is_endpoint

    def to_px(p):
        return model.project(p) * camera.f_px + np.asarray(camera.pp)

    def point_px(p):
        r = to_px(p)[pts] - inputs.uv[pts]
        return float(np.sqrt(np.mean(np.sum(r ** 2, axis=1)))) if r.size else float("nan")

    return {"perp_px": lambda p: rms(perpendicular_px(inputs, to_px(p))), "point_px": point_px}


def _truth_metrics(inputs: ProblemInputs, truth: LineTruth, kind: str) -> dict:
    def errors(p):
        return align_to_lines(*truth_pairs(inputs, truth, p), kind=kind)
    return {"err3d_lines": lambda p: errors(p).rms_lines, "err3d_points": lambda p: errors(p).rms_points}


def reconstruct_projective(inputs: ProblemInputs, camera: Camera, max_iterations: int = 50,
                           truth: LineTruth | None = None, start: Params | None = None,
                           solver: str = "schur", depth_check: bool = True,
                           depth_probe_iterations: int = 8) -> ProjectiveResult:
    """Projective structure and motion (eq. 7) from points and/or segments.

    Parameters
    ----------
    inputs : ProblemInputs (:func:`reconstruct.scan.inputs.segment_problem_inputs`).
    camera : Camera used for the image normalisation and the flat start only.
    max_iterations : int, LM iterations.
    truth : LineTruth or None, adds the 3D errors after the best projective alignment per iteration.
    start : Params of :func:`projective_model`, default the Euclidean flat start made projective.
    solver : engine solver.
    depth_check : bool, with the default start: after ``depth_probe_iterations`` also continue from
        the points reflected in depth about the constant-depth plane of frame 0 (whose camera is
        fixed) and keep the lower cost. From the flat start the projective solve can stall in a
        local minimum (sphere test, 4 degrees: 2 of 5 seeds); the reflection rescues some of them.

    Returns
    -------
    ProjectiveResult, status ``"ok"`` or the engine's status.
    """
    if not isinstance(inputs, ProblemInputs):
        raise ValueError(f"inputs must be ProblemInputs, got {type(inputs).__name__}")
    if not isinstance(camera, Camera):
        raise ValueError(f"camera must be reconstruct.geometry.rig.Camera, got {type(camera).__name__}")
    if inputs.n_frames < 2:
        raise ValueError(f"need observations in at least 2 frames, got {inputs.n_frames}")
    model = projective_model(inputs, camera)
    reflect = None
    if start is None:
        euclid = build_model(inputs, "turntable", "p1")
        e0 = flat_start(inputs, euclid, camera)
        R, t = euclid.cam_from_object(e0)
        start = model.initial_params(e0.points, M_j=np.zeros((inputs.n_frames, 9)))
        start.frames[...] = projective_from_euclidean(R, t)
        if depth_check:
            reflect = lambda _, p: _reflect_points_in_depth(p, R[0], t[0])
    _, frame_active, global_active = recommended_masks(model, "sfm", start)
    # Only frame 0 carries the gauge (11 of 15 dof); the last 4 (points sliding along the rays of
    # frame 0) are left to the LM damping, as the paper does (section 3.4). recommended_masks also
    # fixes one coordinate of 4 points, but at the flat start those 4 points are coplanar, so the
    # fixed coordinates hold them on a plane no projective transform of the truth satisfies: on the
    # sphere test that stalled at a 3D error of 4.6 after 192 iterations, against 0.1 after 18.
    model = model.with_masks(np.ones_like(model.point_active), frame_active, global_active)
    metrics = _pixel_metrics(inputs, model, camera)
    if truth is not None:
        metrics.update(_truth_metrics(inputs, truth, "projective"))

    def run(x, iterations, reject=None):
        return solve(model, x, SolveOptions(solver=solver, max_iterations=iterations,
                                            reject_sigma=reject, metrics=metrics))

    if reflect is None:
        res = run(start, max_iterations)
        history, iterations = res.history, res.iterations
    else:
        # the scan's depth check; projective depth has no sign, so only the cost decides
        probe, res, verdict = depth_checked_solve(model, start, run, depth_probe_iterations, max_iterations,
                                                  None, SolveOptions(), reflect=reflect, sign_decides=False)
        if verdict is None:
            return ProjectiveResult(probe.status, probe.message, inputs, camera, model, start,
                                    probe.history, probe.iterations)
        history = probe.history + [dict(h, iteration=h["iteration"] + probe.iterations)
                                   for h in res.history[1:]]
        iterations = probe.iterations + res.iterations
    return ProjectiveResult(OK if res.usable else res.status, res.message, inputs, camera, model,
                            res.params, history, iterations)


def _reflect_points_in_depth(params: Params, R0: np.ndarray, t0: np.ndarray) -> Params:
    """Points reflected about the constant-depth plane through the object origin of the Euclidean
    frame-0 camera ``p_in_cam = R0 p + t0`` (the camera that frame 0 keeps); frames unchanged."""
    out = params.copy()
    x = params.points @ R0.T + t0
    x[:, 2] = 2 * t0[2] - x[:, 2]
    out.points[...] = (x - t0) @ R0
    return out


# -- upgrade with known calibration ------------------------------------------------------------------

def _sym_basis() -> np.ndarray:
    """The 10 symmetric 4x4 basis matrices ``(10, 4, 4)``."""
    out = []
    for a in range(4):
        for b in range(a, 4):
            E = np.zeros((4, 4))
            E[a, b] = E[b, a] = 1.0
            out.append(E)
    return np.array(out)


def absolute_quadric(cameras: np.ndarray) -> np.ndarray:
    """Linear estimate of the dual absolute quadric from calibrated (normalised) cameras.

    Solves ``P_j Q P_jᵀ ∝ I`` (5 equations per frame: equal diagonal, zero off-diagonal) for a
    symmetric ``Q`` up to scale by SVD, then enforces rank 3 and the sign with three positive
    eigenvalues.

    Parameters
    ----------
    cameras : (F, 3, 4), F >= 2.

    Returns
    -------
    Q : (4, 4) symmetric, positive semi-definite of rank 3, unit Frobenius norm.
    """
    P = np.asarray(cameras, float)
    if P.ndim != 3 or P.shape[1:] != (3, 4) or len(P) < 2:
        raise ValueError(f"cameras must have shape (F, 3, 4) with F >= 2, got {P.shape}")
    A = np.einsum("jab,kbc,jdc->jkad", P, _sym_basis(), P)       # (F, 10, 3, 3): P E_k Pᵀ
    rows = np.concatenate([A[:, :, 0, 0] - A[:, :, 1, 1], A[:, :, 0, 0] - A[:, :, 2, 2],
                           A[:, :, 0, 1], A[:, :, 0, 2], A[:, :, 1, 2]])
    _, _, Vt = np.linalg.svd(rows)
    Q = np.einsum("k,kab->ab", Vt[-1], _sym_basis())
    e, V = np.linalg.eigh(Q)
    if np.sum(e) < 0:
        e = -e
    order = np.argsort(e)[::-1]
    e, V = e[order], V[:, order]
    e[3] = 0.0
    Q = (V * e) @ V.T
    return Q / np.linalg.norm(Q)


@dataclass
class Upgrade:
    """A Euclidean (similarity) frame for a projective reconstruction.

    Attributes
    ----------
    status : "ok" or "degenerate" (message says why).
    message : str
    G : (4, 4), ``X_proj ~ G X_euc`` (homogeneous object points).
    points : (n, 3) upgraded points ``G^-1 X_proj`` (arbitrary scale).
    R_cam_obj, t_cam_obj : (F, 3, 3), (F, 3), the upgraded cameras ``P_j G ∝ K_j [R | t]``.
    K : (F, 3, 3) or None, the cameras' intrinsics in the normalised image units where they were
        estimated (:func:`upgrade_right_angles`); None where known (identity).
    """

    status: str
    message: str
    G: np.ndarray
    points: np.ndarray
    R_cam_obj: np.ndarray
    t_cam_obj: np.ndarray
    K: np.ndarray | None = None


def _normaliser3(X: np.ndarray) -> np.ndarray:
    m = X.mean(0)
    d = np.mean(np.linalg.norm(X - m, axis=1)) or 1.0
    T = np.eye(4)
    T[:3, :3] *= np.sqrt(3) / d
    T[:3, 3] = -m * np.sqrt(3) / d
    return T


def _euclidean_cameras(P: np.ndarray, G: np.ndarray, X_h: np.ndarray):
    """Cameras ``P_j G`` as rotations and translations; ``G`` adjusted so that frame 0 has positive
    determinant and the points lie in front of the cameras."""
    A = P @ G
    if np.linalg.det(A[0, :, :3]) < 0:
        G = G @ np.diag([-1.0, -1.0, -1.0, 1.0])
        A = P @ G
    Xe = np.linalg.solve(G, X_h.T).T
    depth = np.einsum("jb,nb->jn", A[:, 2], Xe) * np.sign(np.linalg.det(A[:, :, :3]))[:, None] / Xe[:, 3]
    if np.mean(depth > 0) < 0.5:
        G = G @ np.diag([1.0, 1.0, 1.0, -1.0])
        A = P @ G
        Xe = np.linalg.solve(G, X_h.T).T
    lam = np.cbrt(np.linalg.det(A[:, :, :3]))
    R, t = A[:, :, :3] / lam[:, None, None], A[:, :, 3] / lam[:, None]
    U, _, Vt = np.linalg.svd(R)
    R = U @ Vt
    return G, Xe[:, :3] / Xe[:, 3:], R, t


def upgrade_known_calibration(result: ProjectiveResult) -> Upgrade:
    """Euclidean frame of a projective reconstruction whose normalising camera had the true
    intrinsics (so the cameras are ``∝ [R_j | t_j] G^-1``), by the dual absolute quadric.

    Returns
    -------
    Upgrade; ``"degenerate"`` when ``Q`` does not have three clearly positive eigenvalues (e.g. too
    little motion to tell the absolute conic).
    """
    P = result.cameras()
    X = result.params.points
    T3 = _normaliser3(X)
    Pn = P @ np.linalg.inv(T3)
    Q = absolute_quadric(Pn)
    e, V = np.linalg.eigh(Q)
    order = np.argsort(e)[::-1]
    e, V = e[order], V[:, order]
    if e[2] <= 1e-9 * e[0]:
        # 1e-9: the rank-3 part must stand far above rounding for G = V diag(sqrt(e)) to exist
        return Upgrade(DEGENERATE, f"the absolute quadric is not of rank 3 (eigenvalues {e})",
                       np.eye(4), X.copy(), np.zeros((0, 3, 3)), np.zeros((0, 3)))
    Gn = V @ np.diag([np.sqrt(e[0]), np.sqrt(e[1]), np.sqrt(e[2]), 1.0])
    Xn_h = np.c_[apply_homogeneous(T3, X), np.ones(len(X))]
    Gn, Xe, R, t = _euclidean_cameras(Pn, Gn, Xn_h)
    return Upgrade(OK, f"absolute quadric eigenvalues {e[:3] / e[0]}", np.linalg.inv(T3) @ Gn, Xe, R, t)


# -- upgrade with known right angles -----------------------------------------------------------------

def vanishing_point(ends_h: np.ndarray) -> np.ndarray:
    """The homogeneous 3D point ``(4,)`` nearest to lying on every line through ``ends_h (k, 2, 4)``
    (homogeneous endpoints, k >= 2): the point common to parallel lines, on the plane at infinity.

    Minimises ``sum_k |N_kᵀ X|²`` over unit ``X``, with ``N_k`` an orthonormal basis of the
    complement of line ``k``'s span; unit norm.
    """
    E = np.asarray(ends_h, float)
    if E.ndim != 3 or E.shape[1:] != (2, 4) or len(E) < 2:
        raise ValueError(f"ends_h must have shape (k, 2, 4) with k >= 2, got {E.shape}")
    A = np.zeros((4, 4))
    for line in E:
        B, _ = np.linalg.qr(line.T)                  # (4, 2) orthonormal basis of the line
        A += np.eye(4) - B @ B.T
    return np.linalg.eigh(A)[1][:, 0]


def _sym3(v: np.ndarray) -> np.ndarray:
    """The symmetric 3x3 matrix of its 6 upper-triangle entries ``v`` (row-major)."""
    S = np.zeros((3, 3))
    S[np.triu_indices(3)] = v
    return S + np.triu(S, 1).T


def _sym3_rows(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Rows ``(k, 6)`` giving ``a_kᵀ Ω b_k`` linear in the 6 upper-triangle entries of symmetric Ω
    for vectors ``A, B (k, 3)``."""
    i, j = np.triu_indices(3)
    return np.where(i == j, A[:, i] * B[:, j], A[:, i] * B[:, j] + A[:, j] * B[:, i])


def _rq_cameras(P: np.ndarray):
    """``P_j ∝ K_j [R_j | t_j]`` with ``K_j`` upper triangular, positive diagonal, ``K[2, 2] = 1``."""
    from scipy.linalg import rq
    K, R, t = [], [], []
    for Pj in P:
        Pj = Pj * np.sign(np.linalg.det(Pj[:, :3]))
        k, r = rq(Pj[:, :3])
        D = np.diag(np.sign(np.diag(k)))
        k, r = k @ D, D @ r
        t.append(np.linalg.solve(k, Pj[:, 3]))
        K.append(k / k[2, 2])
        R.append(r)
    return np.array(K), np.array(R), np.array(t)


def upgrade_right_angles(result: ProjectiveResult, parallel_groups, orthogonal_pairs,
                         square_pixels: bool = True) -> Upgrade:
    """Euclidean frame of a projective reconstruction from known parallel and perpendicular
    segments (stratified: affine, then metric).

    1. Each group of parallel segments meets in a vanishing point (:func:`vanishing_point`); three
       or more of them give the plane at infinity ``π``, which is moved to ``(0, 0, 0, 1)``.
    2. In that affine frame the absolute conic ``Ω`` (3x3 symmetric, Euclidean ``I``) satisfies
       ``d_aᵀ Ω d_b = 0`` for the directions of every perpendicular pair of groups, and with
       ``square_pixels`` (zero skew, unit aspect ratio: true of the simulator's and most cameras)
       ``ω_j = M_j⁻ᵀ Ω M_j⁻¹`` has ``ω_01 = 0`` and ``ω_00 = ω_11`` for every camera
       ``[M_j | m_j]``. Right angles alone give 3 of ``Ω``'s 5 degrees of freedom on a cube (its
       three edge directions; the face diagonals add nothing new): the box's aspect ratios stay
       free, which the square pixels fix. ``Ω`` is the least-squares solution (SVD), and
       ``Ω = L Lᵀ`` gives the metric frame.

    The normalising camera of ``result`` need not be the true one: the focal length and
    principal point come back in ``K`` (in its normalised image units).

    Parameters
    ----------
    result : ProjectiveResult with segments.
    parallel_groups : sequence of sequences of segment ids, each group one 3D direction (>= 2
        segments per group, >= 3 groups).
    orthogonal_pairs : sequence of ``(a, b)`` indices into ``parallel_groups`` of perpendicular
        directions.
    square_pixels : bool, also use zero skew and unit aspect ratio of every camera.

    Returns
    -------
    Upgrade with ``K`` (F, 3, 3); ``"degenerate"`` when the constraints leave ``Ω`` undetermined
    (fewer than 5 independent) or not positive definite.
    """
    groups = [np.asarray(g, int) for g in parallel_groups]
    pairs = np.asarray(orthogonal_pairs, int).reshape(-1, 2)
    if len(groups) < 3 or any(g.size < 2 for g in groups):
        raise ValueError(f"need at least 3 parallel groups of at least 2 segments each, got sizes "
                         f"{[g.size for g in groups]}")
    if pairs.size and (pairs.min() < 0 or pairs.max() >= len(groups)):
        raise ValueError(f"orthogonal_pairs must index the {len(groups)} parallel groups, got {pairs.tolist()}")
    seg_ids = result.inputs.segment_ids
    unknown = sorted(set(np.concatenate(groups).tolist()) - set(seg_ids.tolist()))
    if unknown:
        raise ValueError(f"segment ids {unknown} are not in the reconstruction")
    X = result.params.points
    T3 = _normaliser3(X)
    Xn_h = np.c_[apply_homogeneous(T3, X), np.ones(len(X))]
    ends = Xn_h[result.inputs.endpoint_index()]                          # (S, 2, 4)
    V = np.array([vanishing_point(ends[np.searchsorted(seg_ids, g)]) for g in groups])
    plane = np.linalg.svd(V)[2][-1]                                       # π with π·V_k ≈ 0
    if abs(plane[3]) < 1e-9 * np.linalg.norm(plane):
        # 1e-9: the plane at infinity passes (numerically) through the points' centroid
        return _degenerate("the plane at infinity passes through the points' centroid")
    H_a = np.eye(4)
    H_a[3] = plane / plane[3]
    d = (V @ H_a.T)[:, :3]
    d /= np.linalg.norm(d, axis=1)[:, None]
    rows = [_sym3_rows(d[pairs[:, 0]], d[pairs[:, 1]])] if pairs.size else []
    if square_pixels:
        Minv = np.linalg.inv((result.cameras() @ np.linalg.inv(T3) @ np.linalg.inv(H_a))[:, :, :3])
        Minv /= np.linalg.norm(Minv, axis=(1, 2))[:, None, None]
        c0, c1 = Minv[:, :, 0], Minv[:, :, 1]                            # ω_ab = c_aᵀ Ω c_b
        rows += [_sym3_rows(c0, c1), _sym3_rows(c0, c0) - _sym3_rows(c1, c1)]
    A = np.concatenate(rows)
    if len(A) < 5:
        return _degenerate(f"{len(A)} constraints on the absolute conic, 5 needed")
    _, sv, Vt = np.linalg.svd(A)
    if sv[4] <= 1e-6 * sv[0]:
        # 1e-6: a 5th constraint below rounding of the others leaves a family of conics
        return _degenerate(f"the constraints fix only {int(np.sum(sv > 1e-6 * sv[0]))} of the "
                           f"absolute conic's 5 degrees of freedom (singular values {sv})")
    Omega = _sym3(Vt[-1])
    Omega *= np.sign(np.trace(Omega))
    e = np.linalg.eigvalsh(Omega)
    if e[0] <= 0:
        return _degenerate(f"the absolute conic is not positive definite (eigenvalues {e})")
    H_m = np.eye(4)
    H_m[:3, :3] = np.linalg.cholesky(Omega).T
    G = np.linalg.inv(T3) @ np.linalg.inv(H_a) @ np.linalg.inv(H_m)
    G, Xe, _, _ = _euclidean_cameras(result.cameras(), G, np.c_[X, np.ones(len(X))])
    K, R, t = _rq_cameras(result.cameras() @ G)
    return Upgrade(OK, f"absolute conic eigenvalues {e / e[-1]}", G, Xe, R, t, K)


def _degenerate(message: str) -> Upgrade:
    return Upgrade(DEGENERATE, message, np.eye(4), np.zeros((0, 3)), np.zeros((0, 3, 3)),
                   np.zeros((0, 3)))


def euclidean_from_projective(upgrade: Upgrade, inputs: ProblemInputs, camera: Camera,
                              max_iterations: int = 50, truth: LineTruth | None = None) -> LineResult:
    """Euclidean bundle adjustment (free motion, known camera) started from an upgrade.

    The upgraded poses are written relative to the camera's table frame
    (``R_j = R_ctᵀ R_cam_obj``, ``t_j = R_ctᵀ (t_cam_obj - t_ct)``) after scaling the structure to
    the camera's distance.
    """
    if upgrade.status != OK:
        raise ValueError(f"the upgrade is not usable: {upgrade.message}")
    model = build_model(inputs, "rigid", "p1")
    p = flat_start(inputs, model, camera)
    R_ct = model.R_cam_table(p)
    t_ct = model.t_cam_table(p)
    scale = np.linalg.norm(t_ct) / np.mean(np.abs(upgrade.t_cam_obj[:, 2]))
    p.points[...] = upgrade.points * scale
    R_j = np.einsum("ba,jbc->jac", R_ct, upgrade.R_cam_obj)
    t_j = (upgrade.t_cam_obj * scale - t_ct) @ R_ct
    p.frames[:, :4] = quat_from_matrix(R_j)
    p.frames[:, 4:] = t_j
    return reconstruct_segments(inputs, camera, LineSfmOptions("free", projection="p1",
                                                               max_iterations=max_iterations,
                                                               depth_check=False),
                                truth=truth, start=p)
