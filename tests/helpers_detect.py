"""Test helpers: exact, supersampled renderings of dot grids seen through a homography.

A plain module (not a test file) that the detection and grid tests import (``from helpers_detect
import ...``); ``tests/test_detect_render.py`` checks the renderer itself, so that the detector is
judged against a trustworthy picture.

Pixel convention (docs/conventions.md): pixel ``(i_row, j_col)`` covers ``[j-0.5, j+0.5] x
[i-0.5, i+0.5]`` in ``(u, v)``.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree
import cv2

from turntable_sim.rig import rot_x, rot_z  # noqa: F401  (re-exported for the tests)


def apply_h(H, xy):
    """Map ``(N, 2)`` points through the homography ``H`` (3, 3)."""
    xy = np.asarray(xy, float)
    p = np.c_[xy, np.ones(len(xy))] @ np.asarray(H, float).T
    return p[:, :2] / p[:, 2:3]


# The object frame seen frontally: x_obj -> x_cam (right), y_obj -> -y_cam (up), z_obj -> -z_cam
# (towards the camera), see calib/target.py.
R_CAM_OBJ_FRONTAL = np.diag([1.0, -1.0, -1.0])


def camera_homography(f_px, pp_uv, R_cam_obj, t_cam_obj_mm):
    """``H_img_obj = K [r1 r2 t]`` mapping object-plane millimetres ``(x, y)`` to pixels."""
    K = np.array([[f_px, 0, pp_uv[0]], [0, f_px, pp_uv[1]], [0, 0, 1.0]])
    R = np.asarray(R_cam_obj, float)
    return K @ np.c_[R[:, 0], R[:, 1], np.asarray(t_cam_obj_mm, float)]


def render_coverage(H_img_obj, centres_xy_mm, radius_mm, shape_hw, supersample=16):
    """Fraction of each pixel covered by the image of the dots (exact up to the supersampling).

    Pixels whose footprint lies entirely inside or outside every disc are 1 or 0 exactly; the
    others are sampled on a ``supersample x supersample`` sub-grid.
    """
    h, w = shape_hw
    H_obj_img = np.linalg.inv(H_img_obj)
    tree = cKDTree(np.asarray(centres_xy_mm, float))
    vv, uu = np.mgrid[0:h, 0:w]
    uv = np.c_[uu.ravel(), vv.ravel()].astype(float)
    xy = apply_h(H_obj_img, uv)
    corners_r = np.zeros(len(uv))
    for du, dv in ((-0.5, -0.5), (0.5, -0.5), (-0.5, 0.5), (0.5, 0.5)):
        corners_r = np.maximum(corners_r, np.hypot(*(apply_h(H_obj_img, uv + [du, dv]) - xy).T))
    dist, _ = tree.query(xy, k=2)
    coverage = (dist[:, 0] <= radius_mm).astype(float)
    edge = np.any(np.abs(dist - radius_mm) <= corners_r[:, None] * 1.01, axis=1)
    offs = (np.arange(supersample) + 0.5) / supersample - 0.5
    ou, ov = np.meshgrid(offs, offs)
    sub = np.c_[ou.ravel(), ov.ravel()]
    idx = np.flatnonzero(edge)
    for chunk in np.array_split(idx, max(1, len(idx) // 4000)):
        if len(chunk) == 0:
            continue
        pts = (uv[chunk, None, :] + sub[None]).reshape(-1, 2)
        d, _ = tree.query(apply_h(H_obj_img, pts))
        coverage[chunk] = (d <= radius_mm).reshape(len(chunk), -1).mean(axis=1)
    return coverage.reshape(h, w)


def shade(coverage, *, white=220.0, black=30.0, gradient=(0.0, 0.0), blur_px=0.0, noise=0.0,
          seed=0, as_uint8=True):
    """Turn coverage into an image: reflectance times an illumination ``1 + gu*u/W + gv*v/H``
    (a multiplicative gradient), Gaussian blur of ``blur_px`` sigma, additive Gaussian noise."""
    h, w = coverage.shape
    vv, uu = np.mgrid[0:h, 0:w]
    illum = 1.0 + gradient[0] * (uu / w - 0.5) + gradient[1] * (vv / h - 0.5)
    img = illum * (white - (white - black) * coverage)
    if blur_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur_px)
    if noise > 0:
        img = img + np.random.default_rng(seed).normal(0.0, noise, img.shape)
    if as_uint8:
        return np.clip(np.rint(img), 0, 255).astype(np.uint8)
    return img


def intensity_centroid(coverage):
    """``(u, v)`` centroid of a coverage (darkness) image."""
    h, w = coverage.shape
    vv, uu = np.mgrid[0:h, 0:w]
    m = coverage.sum()
    return np.array([(coverage * uu).sum() / m, (coverage * vv).sum() / m])


def grid_view(rows, cols, pitch_mm, *, psi_deg=0.0, tilt_deg=0.0, f_px=800.0, size_hw=(480, 640),
              fill=0.6):
    """Homography of a ``rows x cols`` grid turned in plane by ``psi_deg`` about its z, tilted by
    ``tilt_deg`` about the camera x axis, at a distance where the grid spans ``fill`` of the image."""
    h, w = size_hw
    extent_mm = pitch_mm * np.hypot(rows - 1, cols - 1)
    dist_mm = f_px * extent_mm / (fill * min(h, w))
    R = rot_x(np.radians(tilt_deg)) @ R_CAM_OBJ_FRONTAL @ rot_z(np.radians(psi_deg))
    return camera_homography(f_px, ((w - 1) / 2, (h - 1) / 2), R, [0.0, 0.0, dist_mm])
