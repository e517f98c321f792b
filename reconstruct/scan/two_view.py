"""A start for free motion from two-view geometry, grown view by view (issue 14).

The flat start (every pose at rest, every point on one plane) reaches the right minimum for an
object turning in front of a camera, not for hand-held views of a scene (Merton: 3D errors of
24-44 % of the scene's size, exit 0). This start is the usual incremental one (COLMAP's, built from
OpenCV's pieces):

1. the first pair: frame 0 and the frame sharing most points with it; the essential matrix by
   RANSAC (``cv2.findEssentialMat``), the pose by ``cv2.recoverPose``, the inliers triangulated;
2. every further frame, most triangulated points first: its pose by ``cv2.solvePnPRansac`` on the
   points triangulated so far, then every point seen in two posed frames triangulated (linear,
   over all its posed frames) where it lies in front of them and reprojects within the threshold;
3. segments join once the views are posed: each is triangulated from the planes of its image lines
   (:func:`reconstruct.scan.initialise.triangulate_segments`);
4. a point never triangulated (an outlier of every RANSAC) starts on its first posed view's ray at
   that view's median depth, for the engine's 3-sigma pass to judge.

The result is a :class:`reconstruct.scan.initialise.Relative` (structure in camera 0's frame, poses
relative to camera 0, scale: the first pair's baseline 1), which ``initialise.relative_to_params``
turns into the model's parameters.
"""

from __future__ import annotations

import cv2
import numpy as np

#: fewest shared points of the first pair (the five-point RANSAC needs 5; 8 keep a few outliers from
#: deciding it), and of a frame's points with a known position for its PnP
MIN_PAIR_POINTS = 8
MIN_PNP_POINTS = 6
#: RANSAC's confidence and the PnP iterations
RANSAC_CONFIDENCE = 0.999
PNP_ITERATIONS = 500


def _in_front_and_close(X: np.ndarray, R: np.ndarray, t: np.ndarray, xy: np.ndarray,
                        tol: float) -> np.ndarray:
    """``(n,)`` bool: ``X (n, 3)`` lies in front of the camera ``(R, t)`` and projects within
    ``tol`` (normalised units) of ``xy (n, 2)``."""
    x = X @ R.T + t
    with np.errstate(divide="ignore", invalid="ignore"):
        err = np.linalg.norm(x[:, :2] / x[:, 2:] - xy, axis=1)
    return (x[:, 2] > 0) & (err < tol)


def triangulate(xy: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Linear triangulation of one point from its normalised image positions.

    Parameters
    ----------
    xy : (m, 2) normalised coordinates in m >= 2 posed views; R, t : (m, 3, 3), (m, 3) the views'
        poses ``x_cam = R X + t``.

    Returns
    -------
    (3,) the point (NaN at infinity).
    """
    P = np.concatenate([R, t[:, :, None]], axis=2)
    A = np.concatenate([xy[:, :1] * P[:, 2] - P[:, 0], xy[:, 1:] * P[:, 2] - P[:, 1]])
    X = np.linalg.svd(A)[2][-1]
    return X[:3] / X[3] if abs(X[3]) > 1e-12 else np.full(3, np.nan)


def incremental_poses(xy: np.ndarray, threshold: float):
    """Poses and points from normalised point observations, grown view by view (module doc).

    Parameters
    ----------
    xy : (F, P, 2) normalised image coordinates (``K^-1`` applied), NaN where not seen.
    threshold : RANSAC and triangulation tolerance, normalised units (pixels over f).

    Returns
    -------
    (status, message, R (F, 3, 3), b (F, 3), X (P, 3), known (P,) bool): ``x_f = R_f X + b_f``
    with camera 0 at the identity; status ``"ok"``, or ``"degenerate"`` (no first pair, a frame that
    cannot be posed) with the message saying which.
    """
    F, P = xy.shape[:2]
    seen = ~np.isnan(xy[..., 0])
    R = np.tile(np.eye(3), (F, 1, 1))
    b = np.zeros((F, 3))
    X = np.full((P, 3), np.nan)
    posed = np.zeros(F, bool)
    common = (seen[0] & seen).sum(axis=1)
    common[0] = -1
    j = int(np.argmax(common))
    if common[j] < MIN_PAIR_POINTS:
        return ("degenerate", f"no frame shares {MIN_PAIR_POINTS} points with frame 0 (at most "
                f"{max(common[j], 0)})", R, b, X, np.zeros(P, bool))
    both = np.flatnonzero(seen[0] & seen[j])
    a0, aj = xy[0, both], xy[j, both]
    E, mask = cv2.findEssentialMat(a0, aj, np.eye(3), cv2.RANSAC, RANSAC_CONFIDENCE, threshold)
    if E is None or E.shape != (3, 3):
        return "degenerate", f"no essential matrix between frames 0 and {j}", R, b, X, np.zeros(P, bool)
    _, Rj, tj, mask = cv2.recoverPose(E, a0, aj, np.eye(3), mask=mask)
    R[j], b[j] = Rj, tj.ravel()
    posed[[0, j]] = True
    inl = both[mask.ravel() > 0]
    if inl.size < MIN_PAIR_POINTS:
        return ("degenerate", f"frames 0 and {j}: {inl.size} points agree with one relative pose "
                f"(< {MIN_PAIR_POINTS})", R, b, X, np.zeros(P, bool))
    _triangulate_new(xy, seen, R, b, posed, X, threshold)
    while not posed.all():
        known = np.all(np.isfinite(X), axis=1)
        counts = np.where(posed, -1, (seen & known).sum(axis=1))
        f = int(np.argmax(counts))
        if counts[f] < MIN_PNP_POINTS:
            missing = np.flatnonzero(~posed)
            return ("degenerate", f"frames {missing.tolist()[:10]} see {counts[f]} or fewer "
                    f"triangulated points (< {MIN_PNP_POINTS}): they cannot be posed", R, b, X, known)
        use = np.flatnonzero(seen[f] & known)
        ok, rvec, tvec, inliers = cv2.solvePnPRansac(
            X[use], xy[f, use], np.eye(3), None, iterationsCount=PNP_ITERATIONS,
            reprojectionError=threshold, confidence=RANSAC_CONFIDENCE, flags=cv2.SOLVEPNP_EPNP)
        if not ok or inliers is None or len(inliers) < MIN_PNP_POINTS:
            return ("degenerate", f"frame {f}: no pose agrees with {MIN_PNP_POINTS} of its "
                    f"{use.size} triangulated points", R, b, X, known)
        inl = use[inliers.ravel()]
        rvec, tvec = cv2.solvePnPRefineLM(X[inl], xy[f, inl], np.eye(3), None, rvec, tvec)
        R[f], b[f] = cv2.Rodrigues(rvec)[0], tvec.ravel()
        posed[f] = True
        _triangulate_new(xy, seen, R, b, posed, X, threshold)
    return "ok", f"two-view start from frames 0 and {j}, {F - 2} more by PnP", R, b, X, \
        np.all(np.isfinite(X), axis=1)


def _triangulate_new(xy, seen, R, b, posed, X, threshold) -> None:
    """Triangulate, in place, every point not yet in ``X`` that two posed frames see, kept where it
    lies in front of all of them and reprojects within ``threshold`` in each."""
    todo = np.flatnonzero(np.isnan(X[:, 0]) & ((seen & posed[:, None]).sum(axis=0) >= 2))
    for p in todo:
        fr = np.flatnonzero(seen[:, p] & posed)
        Xp = triangulate(xy[fr, p], R[fr], b[fr])
        if np.all(np.isfinite(Xp)) and all(_in_front_and_close(Xp[None], R[f], b[f], xy[f, p][None],
                                                                 threshold)[0] for f in fr):
            X[p] = Xp


def fill_unknown(xy: np.ndarray, R: np.ndarray, b: np.ndarray, X: np.ndarray) -> np.ndarray:
    """``X`` with every point not triangulated on the ray of its first view, at that view's median
    depth of the triangulated points (camera 0's frame)."""
    X = X.copy()
    known = np.all(np.isfinite(X), axis=1)
    seen = ~np.isnan(xy[..., 0])
    for p in np.flatnonzero(~known):
        f = int(np.argmax(seen[:, p]))
        vis = known & seen[f]
        depth = np.median((X[vis] @ R[f].T + b[f])[:, 2]) if vis.any() else 1.0
        X[p] = R[f].T @ (depth * np.r_[xy[f, p], 1.0] - b[f])
    return X
