"""Where a scan starts (section 8): the camera in the globals, points on the constant-depth plane, and the
turntable steps estimated from pairs of frames."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from reconstruct.geometry import cameras
from reconstruct.geometry.model import TurntableModel
from reconstruct.geometry.problem import Params
from reconstruct.geometry.rig import Camera
from reconstruct.geometry.rotations import quat_to_matrix, rz, skew
from reconstruct.scan.inputs import ProblemInputs

if TYPE_CHECKING:                   # the stages' compacted tracks are read here, not built
    from reconstruct.scan.stages import _Data


def camera_globals(model: TurntableModel, camera: Camera) -> Params:
    """Neutral parameters of ``model`` carrying ``camera`` in its globals (P1, P2 or OpenCV's)."""
    t = np.asarray(camera.t_cam_table)
    if model.projection == "opencv":
        values = dict(zip(cameras.CAMERA_MODELS[model.camera_model],
                          cameras.params_from_full(model.camera_model, camera.intrinsics)))
        return model.initial_params(q_cam_table=np.asarray(camera.q_cam_table), t=t, **values)
    values = dict(q_cam_table=np.asarray(camera.q_cam_table), pp=np.asarray(camera.pp),
                  k=np.asarray(camera.k))
    if model.projection == "p1":
        values.update(t=t, f=camera.f_px)
    else:
        values.update(t_xy=t[:2], s=camera.f_px / t[2], eta=1.0 / t[2])
    return model.initial_params(**values)


def plane_points(uv: np.ndarray, R: np.ndarray, t: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Back-project pixels onto the constant-depth plane through the object origin (section 8).

    Parameters
    ----------
    uv : (n, 2) pixels, one per point.
    R, t : (n, 3, 3), (n, 3), the pose ``p_in_cam = R p_in_obj + t`` of each pixel's frame.
    K : (3, 3) pinhole matrix (distortion ignored: this is only a start).

    Returns
    -------
    (n, 3) object-frame points at camera depth ``t_z`` (the depth of the object origin).
    """
    depth = t[:, 2]
    x_cam = np.stack([(uv[:, 0] - K[0, 2]) / K[0, 0] * depth,
                      (uv[:, 1] - K[1, 2]) / K[1, 1] * depth, depth], axis=1)
    return np.einsum("nba,nb->na", R, x_cam - t)


#: the pairs start (:func:`pair_step_angles`) replaces the flat start's zero angles (``angle_start
#: "auto"``) when the median estimated step exceeds this: well inside the 15 degrees per frame up to
#: which the flat start was measured to converge (docs/reliability.md), and far above the error of a
#: step estimated from a short baseline
PAIRS_MIN_STEP_DEG = 5.0


#: frame pairs sharing fewer tracks give no step estimate (the epipolar search fits one angle; eight
#: correspondences keep a few wrong ones from deciding it)
PAIRS_MIN_COMMON = 8


#: the step of a pair is searched with at most this many of its shared tracks, evenly spread (one
#: angle from hundreds of correspondences is plenty; the grid search costs 720 per track)
PAIRS_MAX_POINTS = 200


#: the epipolar error of one correspondence counts at most this many pixels (a truncated quadratic:
#: gross track errors do not decide the angle)
PAIRS_CAP_PX = 3.0


def epipolar_cost(x_a: np.ndarray, x_b: np.ndarray, R_cam_table: np.ndarray, t_cam_table: np.ndarray,
                  steps_rad: np.ndarray, f_px: float) -> np.ndarray:
    """Truncated Sampson cost of turning the table by each of ``steps_rad`` between two frames.

    With the camera fixed, a point seen in frame ``a`` at ``x_a = R_ct Rz(theta_a) p + t_ct`` is
    seen in frame ``b`` at ``R_rel (x_a - t_ct) + t_ct``, ``R_rel = R_ct Rz(theta_b - theta_a)
    R_ct^T``: the essential matrix is ``[t_ct - R_rel t_ct]_x R_rel``.

    Parameters
    ----------
    x_a, x_b : (n, 2) normalized image coordinates of the same n points in frames a and b.
    R_cam_table, t_cam_table : (3, 3), (3,) the rig.
    steps_rad : (G,) candidate ``theta_b - theta_a``, radians, none exactly 0.
    f_px : focal length (the Sampson distance is returned in pixels).

    Returns
    -------
    (G,) sum over the points of ``min(d^2, PAIRS_CAP_PX^2)``, ``d`` the Sampson distance in pixels.
    """
    x_a, x_b = np.asarray(x_a, float), np.asarray(x_b, float)
    if x_a.ndim != 2 or x_a.shape[1] != 2 or x_b.shape != x_a.shape:
        raise ValueError(f"x_a and x_b must be two (n, 2) arrays, got {x_a.shape} and {x_b.shape}")
    R_rel = np.einsum("ab,gbc,dc->gad", R_cam_table, rz(np.asarray(steps_rad, float)), R_cam_table)
    t_rel = t_cam_table - R_rel @ t_cam_table
    E = skew(t_rel) @ R_rel
    ha, hb = np.c_[x_a, np.ones(len(x_a))], np.c_[x_b, np.ones(len(x_b))]
    Ea = np.einsum("gij,nj->gni", E, ha)
    Eb = np.einsum("gji,nj->gni", E, hb)
    num = np.einsum("ni,gni->gn", hb, Ea) ** 2
    den = Ea[..., 0] ** 2 + Ea[..., 1] ** 2 + Eb[..., 0] ** 2 + Eb[..., 1] ** 2
    d2 = f_px ** 2 * num / np.maximum(den, 1e-300)
    return np.minimum(d2, PAIRS_CAP_PX ** 2).sum(axis=1)


def pair_step_angles(data: _Data, camera: Camera) -> np.ndarray | None:
    """``(F,)`` turntable angles (radians, frame 0 at 0) chained from frame-pair steps, or None
    when fewer than half of the frames have a pair to go by.

    Each frame is paired with the one of its two predecessors that shares more tracks (at least
    ``PAIRS_MIN_COMMON``; a tie: the nearer); the step is the minimum of :func:`epipolar_cost` of
    at most ``PAIRS_MAX_POINTS`` of the shared tracks over a 0.5 degree grid on (-180, 180],
    refined to 0.01 degree. A frame without a pair repeats the previous step.
    The camera (intrinsics, distortion, ``R_cam_table``, ``t_cam_table``) is taken as known.
    """
    import cv2
    x = cv2.undistortPoints(data.uv.reshape(-1, 1, 2), camera.K(), camera.dist()).reshape(-1, 2)
    R_ct, t_ct = quat_to_matrix(np.asarray(camera.q_cam_table)), np.asarray(camera.t_cam_table)
    F, P = data.frame_ids.size, data.track_ids.size
    row = np.full((F, P), -1, np.int64)
    row[data.iframe, data.ipoint] = np.arange(data.iframe.size)
    grid = np.radians(np.arange(-179.5, 180.01, 0.5))
    grid[np.abs(grid) < 1e-9] = np.radians(0.05)
    theta, step, paired = np.zeros(F), 0.0, 0
    for j in range(1, F):
        common = [(np.sum((row[i] >= 0) & (row[j] >= 0)), i) for i in range(max(0, j - 2), j)]
        n, i = max(common)
        if n >= PAIRS_MIN_COMMON:
            both = np.flatnonzero((row[i] >= 0) & (row[j] >= 0))
            both = both[np.linspace(0, both.size - 1, min(both.size, PAIRS_MAX_POINTS)).astype(int)]
            xa, xb = x[row[i, both]], x[row[j, both]]
            cost = epipolar_cost(xa, xb, R_ct, t_ct, grid, camera.f_px)
            best = grid[int(np.argmin(cost))]
            fine = best + np.radians(np.arange(-0.5, 0.5001, 0.01))
            fine[np.abs(fine) < 1e-9] = np.radians(0.005)
            delta = fine[int(np.argmin(epipolar_cost(xa, xb, R_ct, t_ct, fine, camera.f_px)))]
            theta[j] = theta[i] + delta
            paired += 1
        else:
            theta[j] = theta[j - 1] + step
        step = theta[j] - theta[j - 1]
    return theta if 2 * paired >= F - 1 else None


def flat_start(inputs: ProblemInputs, model: TurntableModel, camera: Camera) -> Params:
    """The section 8 start: motion at rest (angles 0 / identity poses), every point on the
    constant-depth plane through the object origin, back-projected from its observation nearest
    the middle frame (as :mod:`reconstruct.scan.sfm` does for its first window)."""
    params = camera_globals(model, camera)
    R, t = model.cam_from_object(params)
    fid = inputs.frame_ids[inputs.iframe].astype(float)
    key = np.abs(fid - np.median(inputs.frame_ids))
    order = np.lexsort((key, inputs.ipoint))
    first = np.r_[True, inputs.ipoint[order][1:] != inputs.ipoint[order][:-1]]
    pick = order[first]
    j = inputs.iframe[pick]
    params.points[inputs.ipoint[pick]] = plane_points(inputs.uv[pick], R[j], t[j], model.K(params))
    return params
