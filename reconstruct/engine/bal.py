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
from reconstruct.geometry.rotations import skew

BAL_POINT_BLOCKS = (Block("point", 3),)
BAL_CAMERA_BLOCKS = (Block("rotation", 3), Block("translation", 3), Block("intrinsics", 3))

#: below this rotation angle (radians) the Rodrigues coefficients use their Taylor series; the
#: series' first neglected terms are ~theta^4 / 720 < 1e-19 there.
SMALL_ANGLE = 1e-4


def rodrigues(rotvec: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(N, 3, 3)`` of axis-angle vectors ``(N, 3)`` (radians)."""
    theta2 = np.einsum("ni,ni->n", rotvec, rotvec)
    theta = np.sqrt(theta2)
    small = theta < SMALL_ANGLE
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta2 / 24.0, (1.0 - np.cos(safe)) / safe ** 2)
    K = skew(rotvec)
    return np.eye(3) + a[:, None, None] * K + b[:, None, None] * (K @ K)


def rodrigues_right_jacobian(rotvec: np.ndarray) -> np.ndarray:
    """Right Jacobian ``J_r (N, 3, 3)`` of SO(3): ``R(w + d) ~= R(w) exp([J_r(w) d]x)``, so
    ``d (R(w) X) / d w = -R(w) [X]x J_r(w)``."""
    theta2 = np.einsum("ni,ni->n", rotvec, rotvec)
    theta = np.sqrt(theta2)
    small = theta < SMALL_ANGLE
    safe = np.where(small, 1.0, theta)
    b = np.where(small, 0.5 - theta2 / 24.0, (1.0 - np.cos(safe)) / safe ** 2)
    c = np.where(small, 1.0 / 6.0 - theta2 / 120.0, (safe - np.sin(safe)) / safe ** 3)
    K = skew(rotvec)
    return np.eye(3) - b[:, None, None] * K + c[:, None, None] * (K @ K)


def project_snavely(cameras: np.ndarray, X: np.ndarray, jacobians: bool = True):
    """Snavely's projection of points ``X (N, 3)`` by cameras ``(N, 9)``.

    Returns
    -------
    u : (N, 2) pixels.
    J_X : (N, 2, 3) and J_cam : (N, 2, 9), if ``jacobians``.
    """
    R = rodrigues(cameras[:, 0:3])
    P = np.einsum("nij,nj->ni", R, X) + cameras[:, 3:6]
    z = P[:, 2]
    p = -P[:, :2] / z[:, None]
    f, k1, k2 = cameras[:, 6], cameras[:, 7], cameras[:, 8]
    n2 = np.einsum("ni,ni->n", p, p)
    dist = 1.0 + k1 * n2 + k2 * n2 * n2
    u = (f * dist)[:, None] * p
    if not jacobians:
        return u, None, None
    # dp/dP for p = -P_xy / P_z
    dp_dP = np.zeros((X.shape[0], 2, 3))
    dp_dP[:, 0, 0] = dp_dP[:, 1, 1] = -1.0 / z
    dp_dP[:, :, 2] = P[:, :2] / (z * z)[:, None]
    # du/dp = f (dist I + 2 (k1 + 2 k2 |p|^2) p p^T)
    du_dp = (f * dist)[:, None, None] * np.eye(2) + \
        (2.0 * f * (k1 + 2.0 * k2 * n2))[:, None, None] * np.einsum("ni,nj->nij", p, p)
    du_dP = du_dp @ dp_dP
    J_cam = np.empty((X.shape[0], 2, 9))
    J_cam[:, :, 0:3] = -du_dP @ R @ skew(X) @ rodrigues_right_jacobian(cameras[:, 0:3])
    J_cam[:, :, 3:6] = du_dP
    J_cam[:, :, 6] = dist[:, None] * p
    J_cam[:, :, 7] = (f * n2)[:, None] * p
    J_cam[:, :, 8] = (f * n2 * n2)[:, None] * p
    return u, du_dP @ R, J_cam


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
