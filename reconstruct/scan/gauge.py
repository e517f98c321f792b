"""The gauge of a scan: which parameters are held so that no motion of the whole scene is left free."""

from __future__ import annotations

import numpy as np

from reconstruct.geometry.model import TurntableModel, recommended_masks
from reconstruct.geometry.problem import Params


def scale_component(model: TurntableModel, params: Params) -> int:
    """The coordinate of point 0 that fixes the scale gauge of free-motion SfM.

    With frame 0's pose fixed, the remaining gauge scales the scene about frame 0's camera centre
    ``C_0``: point 0 moves along ``p_0 - C_0``, so fixing its largest component removes the scale.
    This is used instead of :func:`recommended_masks`' choice of a ``t_j`` component, because at
    the flat start (every frame at the identity) that choice has no scale direction to go by, and a
    ``t_j`` component held at 0 can pull the solution to scale 0 (seen on the sphere test at 1°).
    """
    R, t = model.cam_from_object(params)
    centre = -R[0].T @ t[0]
    return int(np.argmax(np.abs(params.points[0] - centre)))


def _focal_blocks(model: TurntableModel) -> tuple:
    """The focal-length blocks of a P1 or OpenCV-projection model (``f``, or ``fx`` and ``fy``)."""
    return tuple(b.name for b in model.global_blocks if b.name in ("f", "fx", "fy"))


def gauge_masks(model: TurntableModel, params: Params, refine_camera: bool = False,
                refine_intrinsics: bool = True):
    """``(point_active, frame_active, global_active)`` of a scan: the one gauge fix of every scan
    driver (points, segments, both, and the starts' probes).

    ``recommended_masks(..., "sfm")`` with ``refine_camera``, else ``"sfm_known_camera"``, for the
    turntable; for rigid motion frame 0's pose and the scale component of point 0
    (:func:`scale_component`), the other frames' poses free, and with ``refine_camera`` the focal
    length (``f``, or ``fx`` and ``fy``); ``refine_intrinsics`` False holds the focal length (and
    P2's ``s, eta``) at the camera's. A frame that no observation of ``model`` sees keeps its start.
    """
    pa, fa, ga = recommended_masks(model, "sfm" if refine_camera else "sfm_known_camera", params)
    if model.motion == "rigid":
        fa[:] = True
        fa[0] = False
        pa[0, scale_component(model, params)] = False
        if refine_camera:
            for name in _focal_blocks(model):
                ga[model.block(name)[1]] = True
    if refine_camera and not refine_intrinsics:
        for name in _focal_blocks(model) + (("s", "eta") if model.projection == "p2" else ()):
            ga[model.block(name)[1]] = False
    fa[np.bincount(model.iframe, minlength=model.n_frames) == 0] = False
    return pa, fa, ga
