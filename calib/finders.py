"""OpenCV's target finders for the targets other than the paper's dot grid.

Each image is searched whole by OpenCV's own detector, with OpenCV's own refinement:

* ``chessboard``: ``cv2.findChessboardCornersSB`` (the sector-based detector, with
  ``CALIB_CB_EXHAUSTIVE | CALIB_CB_ACCURACY``; its corners are sub-pixel as returned, OpenCV
  documents them as more accurate than ``findChessboardCorners`` + ``cornerSubPix``);
* ``circles`` / ``asymmetric-circles``: ``cv2.findCirclesGrid`` with ``CALIB_CB_SYMMETRIC_GRID`` or
  ``CALIB_CB_ASYMMETRIC_GRID`` (and ``CALIB_CB_CLUSTERING`` as a second try), its blob centres as
  returned;
* ``charuco``: ``cv2.aruco.CharucoDetector`` (markers, then the chessboard corners between them
  interpolated and refined by ``cornerSubPix``); a board partly out of view gives the corners seen.

The finders return points in OpenCV's order, which for a grid is defined only up to the grid's
symmetries (a chessboard's corners may come back turned by 180 degrees, or mirrored). Each frame is
relabelled to the project's convention (:mod:`calib.target`: ``+z`` towards the camera): of the
grid's symmetries that keep the object's handedness in the image, the first found frame takes the
one whose ``+x`` points most to the right, every later frame the one nearest the last found frame
(so that the labels stay continuous on a turntable). ChArUco corners carry their ids and need none
of this. The result is the same :class:`calib.calibrate.GridObservations` the dot grid gives, so one
solver serves every target.
"""

from __future__ import annotations

import cv2
import numpy as np

from calib.grid import apply_homography, fit_homography

#: fewest ChArUco corners of a frame that is used (a homography needs 4; 6 leave some redundancy)
MIN_CHARUCO_CORNERS = 6


def gray_u8(image) -> np.ndarray:
    """``(H, W)`` uint8 grey copy of a grey or BGR(A) image (uint16 / float scaled to 0..255)."""
    img = np.asarray(image)
    if img.ndim == 3:
        img = img[:, :, 0] if img.shape[2] == 1 else cv2.cvtColor(
            img, cv2.COLOR_BGR2GRAY if img.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    if img.dtype != np.uint8:
        img = cv2.normalize(img.astype(np.float64), None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    return img


def find_chessboard(gray: np.ndarray, target):
    """``(uv (rows*cols, 2) in OpenCV's order or None, status)`` of one image."""
    flags = cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
    ok, corners = cv2.findChessboardCornersSB(gray, (target.cols, target.rows), flags=flags)
    if not ok:
        return None, f"not found: no {target.rows}x{target.cols} chessboard (findChessboardCornersSB)"
    return corners.reshape(-1, 2).astype(float), "found"


def find_circles(gray: np.ndarray, target):
    """``(uv (rows*cols, 2) in OpenCV's order or None, status)`` of one image."""
    grid = cv2.CALIB_CB_ASYMMETRIC_GRID if target.kind == "asymmetric-circles" else cv2.CALIB_CB_SYMMETRIC_GRID
    for flags in (grid, grid | cv2.CALIB_CB_CLUSTERING):
        ok, centres = cv2.findCirclesGrid(gray, (target.cols, target.rows), flags=flags)
        if ok:
            return centres.reshape(-1, 2).astype(float), "found"
    return None, f"not found: no {target.rows}x{target.cols} {target.kind} grid (findCirclesGrid)"


def find_charuco(gray: np.ndarray, target, detector=None):
    """``(uv (n_points, 2) in our point order, NaN where not seen, or None, status)``."""
    detector = detector or cv2.aruco.CharucoDetector(target.opencv_board())
    corners, ids, _, marker_ids = detector.detectBoard(gray)
    n = 0 if ids is None else len(ids)
    if n < MIN_CHARUCO_CORNERS:
        markers = 0 if marker_ids is None else len(marker_ids)
        return None, f"not found: {n} ChArUco corners ({markers} markers), need {MIN_CHARUCO_CORNERS}"
    uv = np.full((target.n_dots, 2), np.nan)
    uv[target.point_of_opencv_id(ids.ravel())] = corners.reshape(-1, 2)
    return uv, "found"


def grid_symmetries(points_xy: np.ndarray) -> list:
    """Permutations of a planar point set that are symmetries of it: the turns by 90, 180, 270
    degrees and the four mirrors about its centre that map it onto itself (the identity first).

    ``perm[i]`` is the point the symmetry takes point ``i`` to. Returns a list of ``(N,)`` int arrays.
    """
    xy = np.asarray(points_xy, float) - np.mean(points_xy, axis=0)
    scale = np.max(np.abs(xy)) + 1.0
    out = []
    for g in ([[1, 0], [0, 1]], [[0, -1], [1, 0]], [[-1, 0], [0, -1]], [[0, 1], [-1, 0]],
              [[1, 0], [0, -1]], [[-1, 0], [0, 1]], [[0, 1], [1, 0]], [[0, -1], [-1, 0]]):
        moved = xy @ np.array(g, float).T
        d = np.linalg.norm(moved[:, None, :] - xy[None, :, :], axis=2)
        perm = np.argmin(d, axis=1)
        if np.all(d[np.arange(len(xy)), perm] < 1e-9 * scale) and len(set(perm)) == len(xy):
            out.append(perm)
    return out


def _keeps_handedness(uv: np.ndarray, obj_xy: np.ndarray):
    """``(+x direction in the image, unit (2,))`` if the object's ``z = x × y`` points towards the
    camera under the homography of ``uv`` (``det[d uv/d x, d uv/d y] < 0``, ``v`` down), else None."""
    H = fit_homography(obj_xy, uv)
    if H is None:
        return None
    o, x, y = apply_homography(H, obj_xy.mean(axis=0) + np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]))
    ex, ey = x - o, y - o
    if ex[0] * ey[1] - ex[1] * ey[0] >= 0:
        return None
    return ex / np.linalg.norm(ex)


def oriented(uv_opencv: np.ndarray, target, symmetries, reference_uv=None):
    """The labelling of a full grid (``uv_opencv (n, 2)``, point ``i`` = OpenCV's point ``i``) among
    its symmetric relabellings that keeps the handedness: nearest ``reference_uv`` if given, else
    the one whose ``+x`` points most to the right. None if none keeps it."""
    obj_xy = target.points_in_obj()[:, :2]
    best, best_key = None, None
    for perm in symmetries:
        uv = np.empty_like(uv_opencv)
        uv[perm] = uv_opencv
        ex = _keeps_handedness(uv, obj_xy)
        if ex is None:
            continue
        key = -ex[0] if reference_uv is None else float(np.mean(np.sum((uv - reference_uv) ** 2, axis=1)))
        if best_key is None or key < best_key:
            best, best_key = uv, key
    return best


def find_target(gray: np.ndarray, target, *, symmetries=None, reference_uv=None, detector=None):
    """``(uv (n_points, 2) NaN where missing, status)`` of one grey uint8 image, labelled in the
    project's convention (see the module notes)."""
    if target.kind == "charuco":
        return find_charuco(gray, target, detector)
    finder = find_chessboard if target.kind == "chessboard" else find_circles
    uv, status = finder(gray, target)
    if uv is None:
        return np.full((target.n_dots, 2), np.nan), status
    symmetries = grid_symmetries(target.points_in_obj()[:, :2]) if symmetries is None else symmetries
    labelled = oriented(uv, target, symmetries, reference_uv)
    if labelled is None:
        return np.full((target.n_dots, 2), np.nan), "not found: no labelling keeps +z towards the camera"
    return labelled, status


def find_in_images(images, target, *, progress=None):
    """``(uv (n_images, n_points, 2), status list)`` of a sequence, relabelled continuously: each
    frame against the last frame found (see the module notes)."""
    symmetries = None if target.kind == "charuco" else grid_symmetries(target.points_in_obj()[:, :2])
    detector = cv2.aruco.CharucoDetector(target.opencv_board()) if target.kind == "charuco" else None
    uv_all, status_all, reference = [], [], None
    items = list(enumerate(images))
    for _, image in (items if progress is None else progress(items)):
        if image is None:
            uv_all.append(np.full((target.n_dots, 2), np.nan))
            status_all.append("not found: no image")
            continue
        uv, status = find_target(gray_u8(image), target, symmetries=symmetries, reference_uv=reference,
                                 detector=detector)
        if np.isfinite(uv).all(axis=1).sum() >= 4 and target.kind != "charuco":
            reference = uv
        uv_all.append(uv)
        status_all.append(status)
    return np.array(uv_all).reshape(len(items), target.n_dots, 2), status_all
