"""Rotations: unit quaternions ``(w, x, y, z)`` (Hamilton, active) and turntable rotations ``Rz``.

Conventions (docs/conventions.md): ``R(q)`` equals
``scipy.spatial.transform.Rotation.from_quat([x, y, z, w]).as_matrix()``; the matrix printed as
eq. 3 in Szeliski & Kang is its transpose and is not used. ``Rz(theta)`` turns counter-clockwise
seen from +z.

Every function is vectorized over leading axes. Derivatives are with respect to the four *ambient*
quaternion components. :func:`quat_to_matrix` normalizes its input, ``R(q) = R(q / |q|)``, so the
derivative along ``q`` itself is zero; solvers move on the unit sphere with the Ceres
``QuaternionManifold`` (:func:`quat_plus`, :func:`quat_plus_jacobian`).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def _check_quat(q) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    if q.shape[-1:] != (4,):
        raise ValueError(f"a quaternion array must have shape (..., 4) as (w, x, y, z), got {q.shape}")
    return q


def skew(v) -> np.ndarray:
    """Cross-product matrix ``[v]x`` with ``[v]x a = v x a``; ``(..., 3) -> (..., 3, 3)``."""
    v = np.asarray(v, dtype=float)
    out = np.zeros(v.shape + (3,))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


# -- quaternion -> matrix ----------------------------------------------------------------------------

def quat_to_matrix(q) -> np.ndarray:
    """Rotation matrix of a quaternion, normalized first.

    Parameters
    ----------
    q : (..., 4) array, (w, x, y, z), any non-zero norm.

    Returns
    -------
    (..., 3, 3) array, ``R(q / |q|)``, Hamilton, active.
    """
    q = _check_quat(q)
    w, x, y, z = np.moveaxis(q, -1, 0)
    n2 = w * w + x * x + y * y + z * z
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = w * w + x * x - y * y - z * z
    R[..., 0, 1] = 2 * (x * y - w * z)
    R[..., 0, 2] = 2 * (x * z + w * y)
    R[..., 1, 0] = 2 * (x * y + w * z)
    R[..., 1, 1] = w * w - x * x + y * y - z * z
    R[..., 1, 2] = 2 * (y * z - w * x)
    R[..., 2, 0] = 2 * (x * z - w * y)
    R[..., 2, 1] = 2 * (y * z + w * x)
    R[..., 2, 2] = w * w - x * x - y * y + z * z
    return R / n2[..., None, None]


def quat_to_matrix_jacobian(q) -> np.ndarray:
    """Derivative of :func:`quat_to_matrix`: ``(..., 4) -> (..., 3, 3, 4)``, ``[..., a, b, k] =
    dR_ab / dq_k``."""
    q = _check_quat(q)
    n2 = np.sum(q * q, axis=-1)
    # R = H(q) / |q|^2 with H homogeneous quadratic; dR = dH / |q|^2 - 2 H q^T / |q|^4.
    H = quat_to_matrix(q) * n2[..., None, None]
    w, x, y, z = np.moveaxis(q, -1, 0)
    dH = np.empty(q.shape[:-1] + (3, 3, 4))
    dH[..., 0, 0, :] = np.stack([w, x, -y, -z], -1)
    dH[..., 0, 1, :] = np.stack([-z, y, x, -w], -1)
    dH[..., 0, 2, :] = np.stack([y, z, w, x], -1)
    dH[..., 1, 0, :] = np.stack([z, y, x, w], -1)
    dH[..., 1, 1, :] = np.stack([w, -x, y, -z], -1)
    dH[..., 1, 2, :] = np.stack([-x, -w, z, y], -1)
    dH[..., 2, 0, :] = np.stack([-y, z, -w, x], -1)
    dH[..., 2, 1, :] = np.stack([x, w, z, y], -1)
    dH[..., 2, 2, :] = np.stack([w, -x, -y, z], -1)
    dH *= 2
    return (dH / n2[..., None, None, None]
            - 2 * H[..., None] * q[..., None, None, :] / (n2 * n2)[..., None, None, None])


def _h_times(q, x):
    """``H(q) x = (w^2 - v.v) x + 2 (v.x) v + 2 w v x x`` for broadcast ``q (..., 4)``, ``x (..., 3)``;
    equals ``|q|^2 R(q) x``."""
    w, v = q[..., 0], q[..., 1:]
    vx = np.sum(v * x, axis=-1)
    return ((w * w - np.sum(v * v, axis=-1))[..., None] * x + 2 * vx[..., None] * v
            + 2 * w[..., None] * np.cross(v, x))


def rotate(q, x) -> np.ndarray:
    """``R(q) x`` without forming matrices; ``q (..., 4)``, ``x (..., 3)`` broadcast against each other."""
    q = _check_quat(q)
    x = np.asarray(x, dtype=float)
    return _h_times(q, x) / np.sum(q * q, axis=-1)[..., None]


def rotate_jacobian_quat(q, x) -> np.ndarray:
    """Derivative of :func:`rotate` with respect to the ambient quaternion, ``(..., 3, 4)``.

    ``d(H x)/dw = 2 (w x + v x x)``, ``d(H x)/dv = 2 ((v.x) I + v x^T - x v^T - w [x]x)`` and
    ``R x = H x / |q|^2``. The derivative with respect to ``x`` is ``quat_to_matrix(q)``.
    """
    q = _check_quat(q)
    x = np.asarray(x, dtype=float)
    shape = np.broadcast_shapes(q.shape[:-1], x.shape[:-1])
    q = np.broadcast_to(q, shape + (4,))
    x = np.broadcast_to(x, shape + (3,))
    w, v = q[..., 0], q[..., 1:]
    n2 = np.sum(q * q, axis=-1)
    vx = np.sum(v * x, axis=-1)
    dHx = np.empty(shape + (3, 4))
    dHx[..., :, 0] = 2 * (w[..., None] * x + np.cross(v, x))
    dHx[..., :, 1:] = 2 * (vx[..., None, None] * np.eye(3) + v[..., :, None] * x[..., None, :]
                          - x[..., :, None] * v[..., None, :] - w[..., None, None] * skew(x))
    Hx = _h_times(q, x)
    return dHx / n2[..., None, None] - 2 * Hx[..., :, None] * q[..., None, :] / (n2 * n2)[..., None, None]


# -- turntable rotation ------------------------------------------------------------------------------

def rz(theta) -> np.ndarray:
    """``Rz(theta)``, theta in radians ``(...)``, returns ``(..., 3, 3)``; positive = counter-clockwise
    seen from +z."""
    theta = np.asarray(theta, dtype=float)
    c, s = np.cos(theta), np.sin(theta)
    R = np.zeros(theta.shape + (3, 3))
    R[..., 0, 0], R[..., 0, 1] = c, -s
    R[..., 1, 0], R[..., 1, 1] = s, c
    R[..., 2, 2] = 1.0
    return R


def rz_derivative(theta) -> np.ndarray:
    """``d Rz / d theta``, ``(...) -> (..., 3, 3)``, per radian."""
    theta = np.asarray(theta, dtype=float)
    c, s = np.cos(theta), np.sin(theta)
    D = np.zeros(theta.shape + (3, 3))
    D[..., 0, 0], D[..., 0, 1] = -s, -c
    D[..., 1, 0], D[..., 1, 1] = c, -s
    return D


# -- composition and conversions ---------------------------------------------------------------------

def quat_multiply(a, b) -> np.ndarray:
    """Hamilton product ``a ⊗ b`` of ``(..., 4)`` arrays; ``R(a ⊗ b) = R(a) R(b)``."""
    a, b = _check_quat(a), _check_quat(b)
    aw, av = a[..., :1], a[..., 1:]
    bw, bv = b[..., :1], b[..., 1:]
    w = aw * bw - np.sum(av * bv, axis=-1, keepdims=True)
    v = aw * bv + bw * av + np.cross(av, bv)
    return np.concatenate([w, v], axis=-1)


def quat_conjugate(q) -> np.ndarray:
    """``(w, -x, -y, -z)``: the inverse rotation of a unit quaternion."""
    q = _check_quat(q)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_normalize(q) -> np.ndarray:
    """Unit quaternion with ``w >= 0`` (the same rotation)."""
    q = _check_quat(q)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def quat_to_scipy(q) -> Rotation:
    """``scipy.spatial.transform.Rotation`` of ``(..., 4)`` quaternions ``(w, x, y, z)``."""
    q = _check_quat(q)
    return Rotation.from_quat(q[..., [1, 2, 3, 0]])


def quat_from_scipy(rotation: Rotation) -> np.ndarray:
    """Quaternions ``(w, x, y, z)`` with ``w >= 0`` of a scipy ``Rotation``."""
    xyzw = rotation.as_quat()
    return quat_normalize(xyzw[..., [3, 0, 1, 2]])


def quat_from_matrix(R) -> np.ndarray:
    """Unit quaternion ``(w, x, y, z)``, ``w >= 0``, of rotation matrices ``(..., 3, 3)``."""
    R = np.asarray(R, dtype=float)
    if R.shape[-2:] != (3, 3):
        raise ValueError(f"rotation matrices must have shape (..., 3, 3), got {R.shape}")
    return quat_from_scipy(Rotation.from_matrix(R))


def quat_from_rotvec(rotvec) -> np.ndarray:
    """Unit quaternion of an axis-angle vector ``(..., 3)`` in radians."""
    rotvec = np.asarray(rotvec, dtype=float)
    if rotvec.shape[-1:] != (3,):
        raise ValueError(f"rotation vectors must have shape (..., 3), got {rotvec.shape}")
    angle = np.linalg.norm(rotvec, axis=-1, keepdims=True)
    # sin(a/2)/a -> 1/2 as a -> 0; np.sinc(x) = sin(pi x)/(pi x).
    half_sinc = 0.5 * np.sinc(angle / (2 * np.pi))
    return np.concatenate([np.cos(angle / 2), half_sinc * rotvec], axis=-1)


def tilt_deg_of_quat(q) -> np.ndarray:
    """Angle between the camera's optical axis and the table axis, degrees, in ``[0, 180]``.

    For ``R = R(q)`` (table to camera) the table axis in the camera frame is ``R e_z``, so the tilt is
    ``acos(R_22) = acos(1 - 2 (x^2 + y^2))`` for a unit ``q = (w, x, y, z)``. It does not change with a
    turn of the table frame about its axis (``R Rz(phi)``), which is a gauge of the turntable model,
    and it equals the rotation angle of ``R`` when the rotation axis lies in the table plane (the
    simulator's ``Rx(tilt)``, and the paper's Table 1 quaternion). ``(..., 4) -> (...)``.
    """
    q = quat_normalize(q)
    s = np.clip(np.hypot(q[..., 1], q[..., 2]), 0.0, 1.0)
    return np.degrees(2.0 * np.arcsin(s))


def tilt_deg_gradient(q) -> np.ndarray:
    """Derivative of :func:`tilt_deg_of_quat` with respect to the Ceres quaternion tangent step at ``q``,
    ``(3,)`` degrees per unit step; NaN at tilt 0 or 180 (camera axis along the table axis), where
    the angle has a kink."""
    q = quat_normalize(np.asarray(q, float))
    x, y = q[1], q[2]
    s = np.hypot(x, y)
    if s <= 1e-12 or s >= 1.0 - 1e-12:
        return np.full(3, np.nan)
    # tilt = 2 asin(s), s = |(x, y)|: d tilt / d(x, y) = 2 (x, y) / (s sqrt(1 - s^2))
    d_dq = np.array([0.0, x, y, 0.0]) * (2.0 / (s * np.sqrt(1.0 - s * s)))
    return np.degrees(d_dq @ quat_plus_jacobian(q))


# -- the Ceres QuaternionManifold --------------------------------------------------------------------

def quat_plus(q, delta) -> np.ndarray:
    """Ceres ``QuaternionManifold::Plus``: ``[cos|d|, sin|d|/|d| d] ⊗ q`` (left multiplication).

    Parameters
    ----------
    q : (..., 4) unit quaternions (w, x, y, z).
    delta : (..., 3) tangent steps, radians of *half* angle (Ceres' definition: a step ``d`` turns by
        ``2 |d|``).
    """
    q = _check_quat(q)
    delta = np.asarray(delta, dtype=float)
    if delta.shape[-1:] != (3,):
        raise ValueError(f"quaternion tangent steps must have shape (..., 3), got {delta.shape}")
    norm = np.linalg.norm(delta, axis=-1, keepdims=True)
    sinc = np.sinc(norm / np.pi)  # sin|d| / |d|, 1 at d = 0
    q_delta = np.concatenate([np.cos(norm), sinc * delta], axis=-1)
    return quat_multiply(q_delta, q)


def quat_plus_jacobian(q) -> np.ndarray:
    """Ceres ``QuaternionManifold::PlusJacobian``: ``d plus(q, d) / d d`` at ``d = 0``, ``(..., 4, 3)``."""
    q = _check_quat(q)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([np.stack([-x, -y, -z], -1),
                     np.stack([w, z, -y], -1),
                     np.stack([-z, w, x], -1),
                     np.stack([y, -x, w], -1)], axis=-2)
