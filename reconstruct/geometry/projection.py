"""Perspective projections P1 (eq. 5) and P2 (eq. 6) of Szeliski & Kang, with optional radial
distortion, as small vectorized stages each with its derivative beside it.

Both projections are written as ``u = a * m * D(beta^2 |m|^2) + pp``:

============  ===========================  ===============  ============
projection    ``m`` (2,)                   scale ``a``      ``beta``
============  ===========================  ===============  ============
P1 (eq. 5)    ``(x, y) / z``               ``f``            ``1``
P2 (eq. 6)    ``(x, y) / (1 + eta z)``     ``s``            ``eta``
============  ===========================  ===============  ============

``beta m`` is then the normalized image coordinate (``x / z`` of the camera frame; for P2 the
camera frame is the intermediate frame moved by ``t_z = 1 / eta``, so ``beta m = eta x / (1 + eta z)``
and ``f = s / eta``) and ``D(rho) = 1 + k1 rho + k2 rho^2`` is OpenCV's radial model with
``rho = |beta m|^2``. Without distortion (``k = 0``) both reduce exactly to eqs. 5 and 6, and P2 stays
finite at ``eta = 0`` (orthography).

All inputs broadcast over leading axes; ``x`` is ``(..., 3)``, ``m`` is ``(..., 2)``, scalars
``f, s, eta`` are floats or ``(...)`` arrays, ``k`` is ``(2,)`` or ``(..., 2)``. Pixels follow
docs/conventions.md.
"""

from __future__ import annotations

import numpy as np


# -- stage 1: normalization --------------------------------------------------------------------------

def p1_normalize(x) -> np.ndarray:
    """``m = (x / z, y / z)`` for camera-frame points ``x (..., 3)``; returns ``(..., 2)``."""
    x = np.asarray(x, dtype=float)
    return x[..., :2] / x[..., 2:3]


def p1_normalize_jacobian(x) -> np.ndarray:
    """``d m / d x`` of :func:`p1_normalize`, ``(..., 2, 3)``:
    ``[[1/z, 0, -x/z^2], [0, 1/z, -y/z^2]]`` (Appendix A)."""
    x = np.asarray(x, dtype=float)
    inv_z = 1.0 / x[..., 2]
    J = np.zeros(x.shape[:-1] + (2, 3))
    J[..., 0, 0] = inv_z
    J[..., 1, 1] = inv_z
    J[..., :, 2] = -x[..., :2] * (inv_z * inv_z)[..., None]
    return J


def p2_normalize(x, eta) -> np.ndarray:
    """``m = (x, y) / (1 + eta z)`` for intermediate-frame points ``x (..., 3)``; ``(..., 2)``."""
    x = np.asarray(x, dtype=float)
    return x[..., :2] / (1.0 + np.asarray(eta) * x[..., 2])[..., None]


def p2_normalize_jacobian(x, eta):
    """Derivatives of :func:`p2_normalize`.

    Returns
    -------
    dm_dx : (..., 2, 3), ``[[1/w, 0, -eta x/w^2], [0, 1/w, -eta y/w^2]]`` with ``w = 1 + eta z``.
    dm_deta : (..., 2), ``-(x, y) z / w^2``.
    """
    x = np.asarray(x, dtype=float)
    eta = np.asarray(eta, dtype=float)
    inv_w = 1.0 / (1.0 + eta * x[..., 2])
    J = np.zeros(x.shape[:-1] + (2, 3))
    J[..., 0, 0] = inv_w
    J[..., 1, 1] = inv_w
    J[..., :, 2] = -x[..., :2] * (eta * inv_w * inv_w)[..., None]
    dm_deta = -x[..., :2] * (x[..., 2] * inv_w * inv_w)[..., None]
    return J, dm_deta


# -- stage 2: radial distortion and scale ------------------------------------------------------------

def _squared_norm(m: np.ndarray) -> np.ndarray:
    """``|m|^2`` of ``(..., 2)`` vectors, ``(...)`` (two products: a sum over a length-2 axis is
    several times slower)."""
    return m[..., 0] * m[..., 0] + m[..., 1] * m[..., 1]


def radial_scale(m, scale, beta, k) -> np.ndarray:
    """``a m D(beta^2 |m|^2)`` with ``D(rho) = 1 + k1 rho + k2 rho^2``; ``(..., 2)``, pixels."""
    m = np.asarray(m, dtype=float)
    k = np.asarray(k, dtype=float)
    rho = np.asarray(beta) ** 2 * _squared_norm(m)
    D = 1.0 + k[..., 0] * rho + k[..., 1] * rho * rho
    return (np.asarray(scale) * D)[..., None] * m


def radial_scale_jacobian(m, scale, beta, k):
    """Derivatives of :func:`radial_scale`.

    Returns
    -------
    du_dm : (..., 2, 2), ``a (D I + 2 beta^2 D'(rho) m m^T)``, ``D' = k1 + 2 k2 rho``.
    du_dscale : (..., 2), ``m D``.
    du_dbeta : (..., 2), ``2 a beta |m|^2 D' m``.
    du_dk : (..., 2, 2), columns ``a m rho`` and ``a m rho^2``.
    """
    m = np.asarray(m, dtype=float)
    k = np.asarray(k, dtype=float)
    scale = np.asarray(scale, dtype=float)
    beta = np.asarray(beta, dtype=float)
    m2 = _squared_norm(m)
    rho = beta * beta * m2
    D = 1.0 + k[..., 0] * rho + k[..., 1] * rho * rho
    dD = k[..., 0] + 2.0 * k[..., 1] * rho
    if np.any(k):
        du_dm = (2.0 * scale * beta * beta * dD)[..., None, None] * m[..., :, None] * m[..., None, :]
    else:                                   # no distortion: D' = 0 and du/dm = a I
        du_dm = np.zeros(m.shape + (2,))
    du_dm[..., 0, 0] += scale * D
    du_dm[..., 1, 1] += scale * D
    du_dscale = D[..., None] * m
    du_dbeta = (2.0 * scale * beta * m2 * dD)[..., None] * m
    am = scale[..., None] * m
    du_dk = np.empty(m.shape + (2,))
    np.multiply(am, rho[..., None], out=du_dk[..., 0])
    np.multiply(am, (rho * rho)[..., None], out=du_dk[..., 1])
    return du_dm, du_dscale, du_dbeta, du_dk


def _chain_2x2(du_dm: np.ndarray, dm_dx: np.ndarray, k: np.ndarray) -> np.ndarray:
    """``du_dm @ dm_dx`` for ``(..., 2, 2)`` and ``(..., 2, 3)``; without distortion (``k = 0``)
    ``du_dm`` is ``a I`` and the product is a scaling (a stacked 2x2 product costs ~4x more)."""
    if np.any(k):
        return du_dm @ dm_dx
    return du_dm[..., :1, :1] * dm_dx


# -- whole projections -------------------------------------------------------------------------------

def project_p1(x, f, pp, k=(0.0, 0.0)) -> np.ndarray:
    """P1 (eq. 5) with distortion and principal point: ``f m D(|m|^2) + pp``, ``m = (x, y)/z``.

    Parameters
    ----------
    x : (..., 3) camera-frame points (OpenCV axes), any length unit.
    f : float or (...), focal length in pixels.
    pp : (2,) or (..., 2), principal point (cx, cy) in pixels.
    k : (2,) or (..., 2), radial coefficients k1, k2 (OpenCV's).

    Returns
    -------
    (..., 2) pixels (u, v).
    """
    return radial_scale(p1_normalize(x), f, 1.0, k) + np.asarray(pp, dtype=float)


def project_p1_jacobian(x, f, k=(0.0, 0.0)):
    """Derivatives of :func:`project_p1` (the principal point enters with the identity).

    Returns
    -------
    du_dx : (..., 2, 3); du_df : (..., 2); du_dk : (..., 2, 2).
    """
    m = p1_normalize(x)
    du_dm, du_df, _, du_dk = radial_scale_jacobian(m, f, 1.0, k)
    return _chain_2x2(du_dm, p1_normalize_jacobian(x), np.asarray(k)), du_df, du_dk


def project_p2(x, s, eta, pp, k=(0.0, 0.0)) -> np.ndarray:
    """P2 (eq. 6) with distortion and principal point: ``s m D(eta^2 |m|^2) + pp``,
    ``m = (x, y) / (1 + eta z)``.

    Parameters
    ----------
    x : (..., 3) points in the intermediate frame (camera axes, origin moved ``1/eta`` along +z).
    s : float or (...), scale ``f / t_z`` in pixels per length unit.
    eta : float or (...), ``1 / t_z`` per length unit.
    pp, k : as in :func:`project_p1`.
    """
    return radial_scale(p2_normalize(x, eta), s, eta, k) + np.asarray(pp, dtype=float)


def project_p2_jacobian(x, s, eta, k=(0.0, 0.0)):
    """Derivatives of :func:`project_p2`.

    Returns
    -------
    du_dx : (..., 2, 3); du_ds : (..., 2); du_deta : (..., 2); du_dk : (..., 2, 2).
    """
    m = p2_normalize(x, eta)
    dm_dx, dm_deta = p2_normalize_jacobian(x, eta)
    du_dm, du_ds, du_dbeta, du_dk = radial_scale_jacobian(m, s, eta, k)
    du_deta = du_dbeta + du_dm[..., 0] * dm_deta[..., :1] + du_dm[..., 1] * dm_deta[..., 1:]
    return _chain_2x2(du_dm, dm_dx, np.asarray(k)), du_ds, du_deta, du_dk
