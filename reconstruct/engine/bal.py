"""Bundle Adjustment in the Large (BAL) files and Snavely's camera model as a least-squares problem.

Model (grail.cs.washington.edu/projects/bal): a camera is ``rotation`` (axis-angle, radians, 3),
``translation`` (3) and ``intrinsics`` = ``(f, k1, k2)``; a world point ``X`` projects as

    P = R(rotation) X + translation,   p = -P_xy / P_z,   u = f (1 + k1 |p|^2 + k2 |p|^4) p.

BAL image coordinates have their origin at the image centre with ``y`` up; they are used as given
(the residual is ``u - observed`` in pixels, unit weights). Cameras are the problem's *frames*, world
points its *points*, and there are no globals.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from reconstruct.geometry.problem import Block, Evaluation, LeastSquaresProblem, Params

BAL_POINT_BLOCKS = (Block("point", 3),)
BAL_CAMERA_BLOCKS = (Block("rotation", 3), Block("translation", 3), Block("intrinsics", 3))

#: below this rotation angle (radians) the Rodrigues coefficients use their Taylor series; the
#: series' first neglected terms are ~theta^4 / 720 < 1e-19 there.
SMALL_ANGLE = 1e-4


#: observations per pass of :func:`project_snavely` (its ~100 temporaries stay in cache)
_CHUNK = 32768


def _rotation_coefficients(w: np.ndarray):
    """``a = sin t / t``, ``b = (1 - cos t) / t^2``, ``c = (t - sin t) / t^3`` of axis-angle rows
    ``w (N, 3)`` (``t = |w|``), by their Taylor series below ``SMALL_ANGLE``; and ``t^2``."""
    theta2 = np.einsum("ni,ni->n", w, w)
    theta = np.sqrt(theta2)
    small = theta < SMALL_ANGLE
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta2 / 24.0, (1.0 - np.cos(safe)) / safe ** 2)
    c = np.where(small, 1.0 / 6.0 - theta2 / 120.0, (safe - np.sin(safe)) / safe ** 3)
    return a, b, c, theta2


def project_snavely(cameras: np.ndarray, X: np.ndarray, jacobians: bool = True):
    """Snavely's projection of points ``X (N, 3)`` by cameras ``(N, 9)``.

    Written out per component: ``R X = X + a w x X + b w x (w x X)`` (Rodrigues), ``R = (1 - b t^2) I
    + a [w]x + b w w^T`` and ``d(R X)/dw = -[R X]x J_l(w)`` with the left Jacobian
    ``J_l = (1 - c t^2) I + b [w]x + c w w^T`` (``[Y]x [w]x = w Y^T - (Y.w) I``). The Jacobians are
    stored observation-last (their ``transpose(1, 2, 0)`` is contiguous).

    Returns
    -------
    u : (N, 2) pixels.
    J_X : (N, 2, 3) and J_cam : (N, 2, 9), if ``jacobians`` (else None).
    """
    n = X.shape[0]
    u = np.empty((n, 2))
    J_X = np.empty((2, 3, n)).transpose(2, 0, 1) if jacobians else None
    J_cam = np.empty((2, 9, n)).transpose(2, 0, 1) if jacobians else None
    for s in range(0, n, _CHUNK):
        rows = slice(s, min(s + _CHUNK, n))
        _project_rows(cameras[rows], X[rows], u[rows], J_X[rows] if jacobians else None,
                      J_cam[rows] if jacobians else None)
    return u, J_X, J_cam


def _project_rows(cam: np.ndarray, X: np.ndarray, u: np.ndarray, J_X, J_cam) -> None:
    w = [cam[:, i] for i in range(3)]
    x = [X[:, i] for i in range(3)]
    a, b, c, theta2 = _rotation_coefficients(cam[:, 0:3])
    wx = [w[1] * x[2] - w[2] * x[1], w[2] * x[0] - w[0] * x[2], w[0] * x[1] - w[1] * x[0]]
    wwx = [w[1] * wx[2] - w[2] * wx[1], w[2] * wx[0] - w[0] * wx[2], w[0] * wx[1] - w[1] * wx[0]]
    Y = [x[i] + a * wx[i] + b * wwx[i] for i in range(3)]                  # R X
    P = [Y[i] + cam[:, 3 + i] for i in range(3)]
    inv_z = 1.0 / P[2]
    p = [-P[0] * inv_z, -P[1] * inv_z]
    f, k1, k2 = cam[:, 6], cam[:, 7], cam[:, 8]
    n2 = p[0] * p[0] + p[1] * p[1]
    dist = 1.0 + k1 * n2 + k2 * n2 * n2
    fd = f * dist
    u[:, 0] = fd * p[0]
    u[:, 1] = fd * p[1]
    if J_X is None:
        return
    # du/dP = -(1/z) [A | A p] with A = du/dp = f dist I + g p p^T, g = 2 f (k1 + 2 k2 |p|^2)
    g = 2.0 * f * (k1 + 2.0 * k2 * n2)
    s_ = fd + g * n2
    D = [[-(fd + g * p[0] * p[0]) * inv_z, -(g * p[0] * p[1]) * inv_z, -(s_ * p[0]) * inv_z],
         [-(g * p[0] * p[1]) * inv_z, -(fd + g * p[1] * p[1]) * inv_z, -(s_ * p[1]) * inv_z]]
    diag = 1.0 - b * theta2
    R = [[diag + b * w[0] * w[0], -a * w[2] + b * w[0] * w[1], a * w[1] + b * w[0] * w[2]],
         [a * w[2] + b * w[0] * w[1], diag + b * w[1] * w[1], -a * w[0] + b * w[1] * w[2]],
         [-a * w[1] + b * w[0] * w[2], a * w[0] + b * w[1] * w[2], diag + b * w[2] * w[2]]]
    # d(R X)/dw = -[(1 - c t^2) [Y]x + b (w Y^T - (Y.w) I) + c (Y x w) w^T]
    e = 1.0 - c * theta2
    yw = Y[0] * w[0] + Y[1] * w[1] + Y[2] * w[2]
    ycw = [Y[1] * w[2] - Y[2] * w[1], Y[2] * w[0] - Y[0] * w[2], Y[0] * w[1] - Y[1] * w[0]]
    Yx = [[0.0, -Y[2], Y[1]], [Y[2], 0.0, -Y[0]], [-Y[1], Y[0], 0.0]]
    dPdw = [[-(e * Yx[i][j] + b * (w[i] * Y[j] - (yw if i == j else 0.0)) + c * ycw[i] * w[j])
             for j in range(3)] for i in range(3)]
    for r in range(2):
        for j in range(3):
            J_X[:, r, j] = D[r][0] * R[0][j] + D[r][1] * R[1][j] + D[r][2] * R[2][j]
            J_cam[:, r, j] = D[r][0] * dPdw[0][j] + D[r][1] * dPdw[1][j] + D[r][2] * dPdw[2][j]
            J_cam[:, r, 3 + j] = D[r][j]
        J_cam[:, r, 6] = dist * p[r]
        J_cam[:, r, 7] = f * n2 * p[r]
        J_cam[:, r, 8] = f * n2 * n2 * p[r]


class BALProblem(LeastSquaresProblem):
    """Bundle adjustment of BAL cameras (frames, 9 parameters) and points (3), unit weights.

    Parameters
    ----------
    camera_index, point_index : (N,) int, the camera and point of each observation.
    uv : (N, 2) observed image coordinates (BAL's convention, pixels).
    n_cameras, n_points : int
    frame_active : (n_cameras, 9) bool, optional; point_active : (n_points, 3) bool, optional.
    """

    def __init__(self, camera_index, point_index, uv, n_cameras: int, n_points: int,
                 frame_active=None, point_active=None):
        uv = np.asarray(uv, dtype=float)
        if uv.ndim != 2 or uv.shape[1] != 2:
            raise ValueError(f"uv must have shape (N, 2), got {uv.shape}")
        if not np.all(np.isfinite(uv)):
            raise ValueError("uv (the observations) contains NaN or inf")
        if np.shape(camera_index) != (uv.shape[0],):
            raise ValueError(f"camera_index must have shape ({uv.shape[0]},) like uv, got "
                             f"{np.shape(camera_index)}")
        self.uv = uv
        super().__init__(residual_dim=2, point_blocks=BAL_POINT_BLOCKS, frame_blocks=BAL_CAMERA_BLOCKS,
                         global_blocks=(), n_points=n_points, n_frames=n_cameras,
                         ipoint=point_index, iframe=camera_index, point_active=point_active,
                         frame_active=frame_active)

    def subset(self, index) -> "BALProblem":
        """The same problem restricted to observations ``index`` (same cameras, points, masks)."""
        return BALProblem(self.iframe[index], self.ipoint[index], self.uv[index], self.n_frames,
                          self.n_points, self.frame_active, self.point_active)

    def evaluate(self, params: Params, jacobians: bool = True) -> Evaluation:
        u, J_X, J_cam = project_snavely(params.frames[self.iframe], params.points[self.ipoint], jacobians)
        return Evaluation(u - self.uv, J_X, J_cam, None)


def read_bal(path) -> tuple[BALProblem, Params]:
    """Read a BAL text file (whitespace-separated tokens; blank lines allowed).

    Returns the problem and its starting parameters (``frames (n_cameras, 9)``, ``points (n_points, 3)``).
    Raises ``ValueError`` naming the first inconsistency.
    """
    path = Path(path)
    try:
        tokens = path.read_text().split()
    except OSError as err:
        raise ValueError(f"cannot read BAL file {path}: {err}") from None
    try:
        n_cam, n_pts, n_obs = (int(t) for t in tokens[:3])
    except ValueError:
        raise ValueError(f"{path}: the header must be three integers 'n_cameras n_points "
                         f"n_observations', got {tokens[:3]}") from None
    need = 3 + 4 * n_obs + 9 * n_cam + 3 * n_pts
    if len(tokens) != need:
        raise ValueError(f"{path}: expected {need} numbers for {n_cam} cameras, {n_pts} points and "
                         f"{n_obs} observations, got {len(tokens)}")
    try:
        values = np.array(tokens[3:], dtype=float)
    except ValueError as err:
        raise ValueError(f"{path}: not a number: {err}") from None
    obs = values[: 4 * n_obs].reshape(n_obs, 4)
    if np.any(obs[:, :2] != np.round(obs[:, :2])):
        raise ValueError(f"{path}: camera and point indices must be integers")
    cams = values[4 * n_obs: 4 * n_obs + 9 * n_cam].reshape(n_cam, 9)
    pts = values[4 * n_obs + 9 * n_cam:].reshape(n_pts, 3)
    problem = BALProblem(obs[:, 0].astype(np.int64), obs[:, 1].astype(np.int64), obs[:, 2:4], n_cam, n_pts)
    return problem, Params(pts.copy(), cams.copy(), np.zeros(0))
