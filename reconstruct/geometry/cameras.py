"""Camera models with COLMAP's names and parameter orders, all projected by OpenCV's pinhole model.

The general projection is OpenCV's (``cv2.projectPoints``) with the rational and tangential terms::

    m = (x / z, y / z),  r2 = |m|^2
    a = (1 + k1 r2 + k2 r2^2 + k3 r2^3) / (1 + k4 r2 + k5 r2^2 + k6 r2^3)
    m' = a m + (2 p1 m_x m_y + p2 (r2 + 2 m_x^2),  p1 (r2 + 2 m_y^2) + 2 p2 m_x m_y)
    u = (fx m'_x + cx,  fy m'_y + cy)

Its 12 coefficients, in the order :data:`FULL` (COLMAP's ``FULL_OPENCV``), are reached from every
named model by a constant linear map (:func:`selection`): a model is a choice of which of them exist,
with ``f`` standing for ``fx = fy``. Everything missing from a model is zero.

============== ============================================================ =====================
model          parameters (COLMAP's order)                                 OpenCV ``dist``
============== ============================================================ =====================
SIMPLE_PINHOLE ``f, cx, cy``                                                none
PINHOLE        ``fx, fy, cx, cy``                                           none
SIMPLE_RADIAL  ``f, cx, cy, k``                                             ``k1 = k``
RADIAL         ``f, cx, cy, k1, k2``                                        ``k1, k2``
OPENCV         ``fx, fy, cx, cy, k1, k2, p1, p2``                           ``k1, k2, p1, p2``
FULL_OPENCV    ``fx, fy, cx, cy, k1, k2, p1, p2, k3, k4, k5, k6``           all eight
============== ============================================================ =====================

The paper's P1 (``f``, a principal point, optional ``k1, k2``) is ``RADIAL``; P2 is the same camera
about an intermediate frame (:mod:`reconstruct.geometry.projection`). Pixels follow docs/conventions.md
(COLMAP's cameras.txt puts the origin at the top-left corner: add 0.5 to ``cx, cy`` there).
"""

from __future__ import annotations

import numpy as np

from .projection import p1_normalize, p1_normalize_jacobian

#: the 12 coefficients of the general projection, in COLMAP's FULL_OPENCV order
FULL = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")
#: OpenCV's distortion vector order (``cv2.projectPoints``' ``distCoeffs``), names of :data:`FULL`
OPENCV_DIST = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")

#: COLMAP's model names -> parameter names in COLMAP's order
CAMERA_MODELS = {
    "SIMPLE_PINHOLE": ("f", "cx", "cy"),
    "PINHOLE": ("fx", "fy", "cx", "cy"),
    "SIMPLE_RADIAL": ("f", "cx", "cy", "k"),
    "RADIAL": ("f", "cx", "cy", "k1", "k2"),
    "OPENCV": ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2"),
    "FULL_OPENCV": FULL,
}
#: which of :data:`FULL` a model parameter feeds (``f`` both focal lengths, ``k`` the first radial)
_FEEDS = {"f": ("fx", "fy"), "k": ("k1",)}


def check_model(name: str) -> str:
    """The COLMAP name of a camera model, from any case (``opencv`` -> ``OPENCV``); ValueError
    naming the models otherwise."""
    key = str(name).upper()
    if key not in CAMERA_MODELS:
        raise ValueError(f"camera model must be one of {', '.join(CAMERA_MODELS)} (any case), got {name!r}")
    return key


def estimated_names(model: str, square_pixels: bool = False) -> tuple:
    """The parameters a model estimates: its own, less ``fy`` with ``square_pixels`` (then ``fx``
    feeds both focal lengths: a model with ``fx, fy`` whose aspect a sequence cannot fix)."""
    names = CAMERA_MODELS[check_model(model)]
    if square_pixels:
        if "fy" not in names:
            raise ValueError(f"square_pixels ties fy to fx; {check_model(model)} has no fy")
        names = tuple(n for n in names if n != "fy")
    return names


def selection(model: str, square_pixels: bool = False) -> np.ndarray:
    """``(12, n)`` 0/1 matrix ``S`` with ``full = S @ params`` (:data:`FULL` order), ``params`` the
    :func:`estimated_names`."""
    names = estimated_names(model, square_pixels)
    S = np.zeros((len(FULL), len(names)))
    for j, name in enumerate(names):
        feeds = ("fx", "fy") if square_pixels and name == "fx" else _FEEDS.get(name, (name,))
        for target in feeds:
            S[FULL.index(target), j] = 1.0
    return S


def full_from_params(model: str, params) -> np.ndarray:
    """The 12 general coefficients (:data:`FULL`) of a model's parameters ``(n,)``."""
    params = np.asarray(params, dtype=float)
    S = selection(model)
    if params.shape != (S.shape[1],):
        raise ValueError(f"{check_model(model)} has {S.shape[1]} parameters "
                         f"{CAMERA_MODELS[check_model(model)]}, got shape {params.shape}")
    return S @ params


def params_from_full(model: str, full, atol: float = 1e-9) -> np.ndarray:
    """A model's parameters from the 12 general coefficients; ValueError naming the coefficient the
    model cannot hold (``fx != fy`` in a ``SIMPLE_*``/``RADIAL`` model, a distortion term it lacks).

    ``atol`` is relative to the focal length for ``fx, fy`` and absolute for the distortion terms.
    """
    key = check_model(model)
    full = np.asarray(full, dtype=float)
    if full.shape != (len(FULL),):
        raise ValueError(f"the general camera has {len(FULL)} coefficients {FULL}, got shape {full.shape}")
    S = selection(key)
    params = np.array([full[np.flatnonzero(S[:, j])[0]] for j in range(S.shape[1])])
    back = S @ params
    scale = np.ones(len(FULL))
    scale[:4] = max(abs(full[0]), abs(full[1]), 1.0)
    for i in np.flatnonzero(np.abs(back - full) > atol * scale):
        what = "fx != fy" if FULL[i] == "fy" else f"{FULL[i]} = {full[i]:.6g}"
        raise ValueError(f"the {key} camera model cannot hold {what}; use a model with "
                         f"{'fx, fy' if FULL[i] == 'fy' else FULL[i]} (e.g. OPENCV or FULL_OPENCV)")
    return params


def K_matrix(full) -> np.ndarray:
    """``(3, 3)`` ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` of the general coefficients."""
    fx, fy, cx, cy = np.asarray(full, dtype=float)[:4]
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def opencv_dist(full, n: int | None = None) -> np.ndarray:
    """OpenCV's ``distCoeffs`` of the general coefficients: ``(k1, k2, p1, p2, k3)``, or all eight
    (with ``k4, k5, k6``) when ``n = 8`` or, with ``n`` None, when any rational term is non-zero."""
    full = np.asarray(full, dtype=float)
    d = np.array([full[FULL.index(name)] for name in OPENCV_DIST])
    if n is None:
        n = 8 if np.any(d[5:]) else 5
    if n not in (4, 5, 8):
        raise ValueError(f"OpenCV's distortion vector has 4, 5 or 8 entries, asked for {n}")
    return d[:n]


def full_from_opencv(K, dist=()) -> np.ndarray:
    """The general coefficients of an OpenCV camera: ``K (3, 3)`` (no skew) and ``distCoeffs`` with
    0, 4, 5 or 8 entries (ValueError naming the problem otherwise: skew, a 12- or 14-entry thin-prism
    or tilted model, a K that is no pinhole matrix)."""
    K = np.asarray(K, dtype=float)
    dist = np.asarray(dist, dtype=float).reshape(-1)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise ValueError(f"K must be a finite 3x3 matrix, got shape {K.shape}")
    if K[0, 1] != 0.0:
        raise ValueError(f"K has skew K[0][1] = {K[0, 1]:.6g}: the camera models hold fx, fy, cx, cy "
                         "without skew")
    if np.any(K[1:, 0] != 0) or K[2, 1] != 0 or K[2, 2] != 1 or not (K[0, 0] > 0 and K[1, 1] > 0):
        raise ValueError("K must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0")
    if dist.size not in (0, 4, 5, 8) or not np.all(np.isfinite(dist)):
        raise ValueError(f"the distortion coefficients must be 0, 4, 5 or 8 finite numbers "
                         f"(k1 k2 p1 p2 [k3 [k4 k5 k6]]), got {dist.size}")
    full = np.zeros(len(FULL))
    full[:4] = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    for name, value in zip(OPENCV_DIST, dist):
        full[FULL.index(name)] = value
    return full


def smallest_model(full) -> str:
    """The simplest named model that holds the general coefficients exactly."""
    for name in CAMERA_MODELS:
        try:
            params_from_full(name, full)
        except ValueError:
            continue
        return name
    raise AssertionError("FULL_OPENCV holds every coefficient vector")  # pragma: no cover


# -- the general projection and its derivatives ----------------------------------------------------

def distort(m, full) -> np.ndarray:
    """OpenCV's distortion of normalized coordinates ``m (..., 2)``: ``m' (..., 2)`` (module notes)."""
    m = np.asarray(m, dtype=float)
    c = dict(zip(FULL, np.asarray(full, dtype=float)))
    x, y = m[..., 0], m[..., 1]
    r2 = x * x + y * y
    a = ((1.0 + r2 * (c["k1"] + r2 * (c["k2"] + r2 * c["k3"])))
         / (1.0 + r2 * (c["k4"] + r2 * (c["k5"] + r2 * c["k6"]))))
    out = np.empty(m.shape)
    out[..., 0] = a * x + 2.0 * c["p1"] * x * y + c["p2"] * (r2 + 2.0 * x * x)
    out[..., 1] = a * y + c["p1"] * (r2 + 2.0 * y * y) + 2.0 * c["p2"] * x * y
    return out


def distort_jacobian(m, full):
    """Derivatives of :func:`distort`.

    Returns
    -------
    dmd_dm : (..., 2, 2), ``d m' / d m``.
    dmd_ddist : (..., 2, 8), ``d m' / d (k1, k2, p1, p2, k3, k4, k5, k6)`` (:data:`OPENCV_DIST`).
    """
    m = np.asarray(m, dtype=float)
    c = dict(zip(FULL, np.asarray(full, dtype=float)))
    x, y = m[..., 0], m[..., 1]
    r2 = x * x + y * y
    num = 1.0 + r2 * (c["k1"] + r2 * (c["k2"] + r2 * c["k3"]))
    den = 1.0 + r2 * (c["k4"] + r2 * (c["k5"] + r2 * c["k6"]))
    a = num / den
    dnum = c["k1"] + r2 * (2.0 * c["k2"] + 3.0 * r2 * c["k3"])     # d num / d r2
    dden = c["k4"] + r2 * (2.0 * c["k5"] + 3.0 * r2 * c["k6"])
    da = (dnum * den - num * dden) / (den * den)                   # d a / d r2; d r2 / d m = 2 m
    p1, p2 = c["p1"], c["p2"]
    J = np.empty(m.shape + (2,))
    J[..., 0, 0] = a + 2.0 * x * x * da + 2.0 * p1 * y + 6.0 * p2 * x
    J[..., 0, 1] = 2.0 * x * y * da + 2.0 * p1 * x + 2.0 * p2 * y
    J[..., 1, 0] = 2.0 * x * y * da + 2.0 * p1 * x + 2.0 * p2 * y
    J[..., 1, 1] = a + 2.0 * y * y * da + 6.0 * p1 * y + 2.0 * p2 * x
    D = np.empty(m.shape + (8,))
    r4, r6 = r2 * r2, r2 * r2 * r2
    for col, power in ((0, r2), (1, r4), (4, r6)):                 # k1, k2, k3: d a = power / den
        D[..., 0, col] = x * power / den
        D[..., 1, col] = y * power / den
    for col, power in ((5, r2), (6, r4), (7, r6)):                 # k4, k5, k6: d a = -a power / den
        D[..., 0, col] = -x * a * power / den
        D[..., 1, col] = -y * a * power / den
    D[..., 0, 2], D[..., 1, 2] = 2.0 * x * y, r2 + 2.0 * y * y      # p1
    D[..., 0, 3], D[..., 1, 3] = r2 + 2.0 * x * x, 2.0 * x * y      # p2
    return J, D


def project_opencv(x, full) -> np.ndarray:
    """OpenCV's projection of camera-frame points ``x (..., 3)`` with the general coefficients
    ``full (12,)`` (:data:`FULL`); returns pixels ``(..., 2)``, equal to ``cv2.projectPoints``."""
    full = np.asarray(full, dtype=float)
    md = distort(p1_normalize(x), full)
    return md * full[:2] + full[2:4]


def project_opencv_jacobian(x, full):
    """Derivatives of :func:`project_opencv`.

    Returns
    -------
    du_dx : (..., 2, 3); du_dfull : (..., 2, 12) in :data:`FULL` order.
    """
    full = np.asarray(full, dtype=float)
    m = p1_normalize(x)
    md = distort(m, full)
    dmd_dm, dmd_ddist = distort_jacobian(m, full)
    f = full[:2]
    du_dx = f[:, None] * (dmd_dm @ p1_normalize_jacobian(x))
    du_dfull = np.zeros(m.shape[:-1] + (2, len(FULL)))
    du_dfull[..., 0, 0] = md[..., 0]
    du_dfull[..., 1, 1] = md[..., 1]
    du_dfull[..., 0, 2] = 1.0
    du_dfull[..., 1, 3] = 1.0
    cols = [FULL.index(name) for name in OPENCV_DIST]
    du_dfull[..., cols] = f[:, None] * dmd_ddist
    return du_dx, du_dfull
