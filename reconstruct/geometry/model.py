"""The vectorized forward model of Szeliski & Kang (eq. 4, 6, 7) as a :class:`LeastSquaresProblem`.

For observation ``k`` of point ``i = ipoint[k]`` in frame ``j = iframe[k]``::

    y = R_j (p_i - c) + t_j                      table frame        (frame motion)
    x = R_cam_table y + t                        camera frame       (eq. 4)
    u = P(x) + pp                                pixels             (eq. 5 or 6, optional k1, k2)
    r = W_k (u - uv_k)                           whitened residual  (eq. 13-14)

See docs/formulation.md for the layout, the gauge freedoms of each mode and how to fix them.

Performance: observations are evaluated in chunks of ``_CHUNK`` so temporaries stay in cache and
every matrix product stays small; a tall-skinny ``(N, 3) @ (3, 12)`` product over all ``N`` goes to
multi-threaded OpenBLAS, which on the loaded 2-core machine was measured 10-40x slower than one
thread.
"""

from __future__ import annotations

import numpy as np

from . import cameras
from .problem import QUATERNION, Block, Evaluation, LeastSquaresProblem, Params, block_slices
from .projection import project_p1, project_p1_jacobian, project_p2, project_p2_jacobian
from .rotations import (quat_plus, quat_plus_jacobian, quat_to_matrix, quat_to_matrix_jacobian,
                        rotate_jacobian_quat, rz, tilt_deg_of_quat)

MOTIONS = ("turntable", "rigid", "projective")
PROJECTIONS = ("p1", "p2", "opencv")
SCENARIOS = ("calibration", "sfm_known_camera", "sfm")
# Observations per vectorized pass: small enough that the temporaries stay in cache (at 1M
# observations one pass over everything was measured about 2x slower in CPU time).
_CHUNK = 32768

POINT_BLOCKS = (Block("xyz", 3),)
FRAME_BLOCKS = {
    "turntable": (Block("theta", 1),),
    "rigid": (Block("q_j", 4, QUATERNION), Block("t_j", 3)),
    "projective": (Block("M_j", 9), Block("t_xy_j", 2)),
}
GLOBAL_BLOCKS = {
    "p1": (Block("q_cam_table", 4, QUATERNION), Block("c", 3), Block("t", 3), Block("f", 1),
           Block("pp", 2), Block("k", 2)),
    "p2": (Block("q_cam_table", 4, QUATERNION), Block("c", 3), Block("t_xy", 2), Block("s", 1),
           Block("eta", 1), Block("pp", 2), Block("k", 2)),
}


def global_blocks(projection: str, camera_model: str | None = None, square_pixels: bool = False) -> tuple:
    """The global blocks of a projection: :data:`GLOBAL_BLOCKS` for P1 and P2; for ``"opencv"``
    ``q_cam_table (4), c (3), t (3)`` and one size-1 block per parameter of the COLMAP
    ``camera_model`` in its order (:data:`reconstruct.geometry.cameras.CAMERA_MODELS`; without ``fy`` with
    ``square_pixels``, :func:`reconstruct.geometry.cameras.estimated_names`)."""
    if projection != "opencv":
        return GLOBAL_BLOCKS[projection]
    names = cameras.estimated_names(camera_model, square_pixels)
    return (Block("q_cam_table", 4, QUATERNION), Block("c", 3), Block("t", 3),
            *(Block(name, 1) for name in names))


# -- whitening ---------------------------------------------------------------------------------------

def sqrt_info_point(sigma_px, n: int | None = None) -> np.ndarray:
    """Square-root information ``I / sigma`` of isotropic point observations.

    Parameters
    ----------
    sigma_px : float or (N,) array, standard deviation in pixels, > 0.
    n : int, the number of observations when ``sigma_px`` is a scalar.

    Returns
    -------
    (N, 2, 2) array ``W`` with ``W^T W = I / sigma^2`` (the paper's ``c_ij = sigma^-2``).
    """
    sigma = np.asarray(sigma_px, dtype=float)
    if sigma.ndim == 0:
        if n is None:
            raise ValueError("sqrt_info_point needs n when sigma_px is a scalar")
        sigma = np.full(n, float(sigma))
    if sigma.ndim != 1 or not np.all(np.isfinite(sigma)) or np.any(sigma <= 0):
        raise ValueError("sigma_px must be a positive finite scalar or an (N,) array of them")
    return np.eye(2)[None] / sigma[:, None, None]


def sqrt_info_line_endpoint(direction_uv, c_perp, c_par) -> np.ndarray:
    """Square-root information of line-segment endpoints, eq. 13-14: ``C = c⊥ n nᵀ + c∥ d dᵀ``.

    Parameters
    ----------
    direction_uv : (N, 2) the observed segment directions in the image (any non-zero length).
    c_perp : float or (N,), weight across the line, ``sigma_perp^-2`` in pixels^-2, > 0.
    c_par : float or (N,), weight along the line, ``>= 0``; the paper uses ``c_par << c_perp``
        (DESIGN: ``c_par < 0.005 c_perp``).

    Returns
    -------
    (N, 2, 2) symmetric ``W = sqrt(c⊥) n nᵀ + sqrt(c∥) d dᵀ`` with ``W^T W = C``.
    """
    d = np.asarray(direction_uv, dtype=float)
    if d.ndim != 2 or d.shape[1] != 2 or not np.all(np.isfinite(d)):
        raise ValueError(f"direction_uv must be a finite (N, 2) array, got shape {d.shape}")
    length = np.linalg.norm(d, axis=1)
    if np.any(length == 0):
        raise ValueError("direction_uv must not contain zero-length directions")
    d = d / length[:, None]
    n = np.stack([-d[:, 1], d[:, 0]], axis=1)
    c_perp = np.broadcast_to(np.asarray(c_perp, dtype=float), length.shape)
    c_par = np.broadcast_to(np.asarray(c_par, dtype=float), length.shape)
    if np.any(~np.isfinite(c_perp) | (c_perp <= 0)) or np.any(~np.isfinite(c_par) | (c_par < 0)):
        raise ValueError("c_perp must be > 0 and c_par >= 0, both finite")
    return (np.sqrt(c_perp)[:, None, None] * n[:, :, None] * n[:, None, :]
            + np.sqrt(c_par)[:, None, None] * d[:, :, None] * d[:, None, :])


# -- camera placement --------------------------------------------------------------------------------

def look_at(eye_in_table, target_in_table=(0.0, 0.0, 0.0)):
    """Camera pose looking from ``eye`` at ``target`` with the image ``v`` axis pointing down the
    table's ``z`` axis (upright view of the turntable).

    Parameters
    ----------
    eye_in_table, target_in_table : (3,) positions in the table frame, not on one vertical line.

    Returns
    -------
    R_cam_table : (3, 3) and t_cam_table : (3,), with ``p_in_cam = R_cam_table p_in_table + t_cam_table``.
    """
    eye = np.asarray(eye_in_table, dtype=float)
    forward = np.asarray(target_in_table, dtype=float) - eye
    if eye.shape != (3,) or forward.shape != (3,):
        raise ValueError("eye_in_table and target_in_table must have shape (3,)")
    right = np.cross(forward, [0.0, 0.0, 1.0])
    if np.linalg.norm(right) < 1e-12 * np.linalg.norm(forward) or not np.any(forward):
        raise ValueError("the viewing direction must not be vertical (or zero)")
    z_cam = forward / np.linalg.norm(forward)
    x_cam = right / np.linalg.norm(right)
    R_cam_table = np.stack([x_cam, np.cross(z_cam, x_cam), z_cam])
    return R_cam_table, -R_cam_table @ eye


# -- the model ---------------------------------------------------------------------------------------

def _as_index(name: str, values, n: int) -> np.ndarray:
    arr = np.asarray(values)
    if arr.shape != (n,):
        raise ValueError(f"{name} must have shape (N,) = ({n},), got {arr.shape}")
    if arr.dtype.kind not in "iu":
        if arr.dtype.kind != "f" or not np.all(np.isfinite(arr)) or np.any(arr != np.round(arr)):
            raise ValueError(f"{name} must hold integers, got dtype {arr.dtype}")
    return arr.astype(np.int64)


def _observation_last(n: int, k: int, m: int) -> np.ndarray:
    """An uninitialised ``(n, k, m)`` array stored observation-last: its ``transpose(1, 2, 0)``
    is C-contiguous, so each Jacobian entry is one contiguous row over the observations (chunks
    write contiguous runs and the engine's observation-last copy is a plain copy)."""
    return np.empty((k, m, n)).transpose(2, 0, 1)


def _cross_rows(x: np.ndarray, A: np.ndarray) -> np.ndarray:
    """``x_n x A[n, i]`` for ``x (n, 3)`` and every row of ``A (n, k, 3)``; ``(n, k, 3)``, the
    formulas of ``np.cross`` without its broadcasting copies (3x faster)."""
    out = np.empty(A.shape)
    x0, x1, x2 = x[:, None, 0], x[:, None, 1], x[:, None, 2]
    out[..., 0] = x1 * A[..., 2] - x2 * A[..., 1]
    out[..., 1] = x2 * A[..., 0] - x0 * A[..., 2]
    out[..., 2] = x0 * A[..., 1] - x1 * A[..., 0]
    return out


def _times_matrix(A: np.ndarray, M: np.ndarray) -> np.ndarray:
    """``A @ M`` for a stack ``A (n, k, a)`` and one matrix ``M (a, b)``, as a single 2-D product
    (the stacked product loops over ``n`` small products: 2-10x slower at 32k observations)."""
    return (A.reshape(-1, A.shape[-1]) @ M).reshape(A.shape[:-1] + M.shape[1:])


class TurntableModel(LeastSquaresProblem):
    """Eq. 4 of Szeliski & Kang over ``N`` point observations, vectorized.

    Parameters
    ----------
    ipoint, iframe : (N,) integers, the point and frame of each observation.
    uv : (N, 2) observed pixels (u, v) (docs/conventions.md).
    n_points, n_frames : int, default ``max(index) + 1``.
    motion : {"turntable", "rigid", "projective"}
        Frame blocks: ``theta`` (1, radians, ``R_j = Rz(theta)``, ``t_j = 0``); ``q_j`` (4, quaternion)
        and ``t_j`` (3); or ``M_j`` (9, row-major 3x3) and ``t_xy_j`` (2) of eq. 7.
    projection : {"p1", "p2", "opencv"}, default "p1" ("p2" for projective motion, which requires it).
        Globals: ``q_cam_table (4), c (3), t (3), f (1), pp (2), k (2)`` for P1,
        ``q_cam_table (4), c (3), t_xy (2), s (1), eta (1), pp (2), k (2)`` for P2 and
        ``q_cam_table (4), c (3), t (3)`` then one block per parameter of ``camera_model`` for
        ``"opencv"`` (OpenCV's pinhole projection, :mod:`reconstruct.geometry.cameras`).
    camera_model : str, COLMAP's name of the camera model of ``"opencv"`` (default ``"OPENCV"``);
        None for P1 and P2.
    square_pixels : bool, ``"opencv"`` with a model that has ``fx, fy``: estimate one focal
        length ``fx`` for both (no ``fy`` block).
    sigma_px : float or (N,), isotropic standard deviation in pixels (default 1).
    sqrt_info : (N, 2, 2), square-root information ``W`` per observation (exclusive with sigma_px);
        see :func:`sqrt_info_point` and :func:`sqrt_info_line_endpoint`.
    point_active, frame_active, global_active : boolean masks, default all points and frames active
        and the globals of :meth:`default_global_active`. :func:`recommended_masks` gives gauge-free
        masks for the usual scenarios.
    """

    def __init__(self, ipoint, iframe, uv, *, n_points=None, n_frames=None, motion="turntable",
                 projection=None, camera_model=None, square_pixels=False, sigma_px=None,
                 sqrt_info=None, point_active=None, frame_active=None, global_active=None):
        if motion not in MOTIONS:
            raise ValueError(f"motion must be one of {MOTIONS}, got {motion!r}")
        if projection is None:
            projection = "p2" if motion == "projective" else "p1"
        if projection not in PROJECTIONS:
            raise ValueError(f"projection must be one of {PROJECTIONS}, got {projection!r}")
        if motion == "projective" and projection != "p2":
            raise ValueError("projective motion (eq. 7) uses projection 'p2'")
        if projection == "opencv":
            camera_model = cameras.check_model("OPENCV" if camera_model is None else camera_model)
        elif camera_model is not None:
            raise ValueError(f"a camera_model goes with projection 'opencv', not {projection!r}")
        uv = np.asarray(uv, dtype=float)
        if uv.ndim != 2 or uv.shape[1] != 2:
            raise ValueError(f"uv must have shape (N, 2), got {uv.shape}")
        if not np.all(np.isfinite(uv)):
            raise ValueError("uv must be finite (a missing observation is simply absent)")
        n = uv.shape[0]
        ipoint = _as_index("ipoint", ipoint, n)
        iframe = _as_index("iframe", iframe, n)
        if n == 0:
            raise ValueError("the problem has no observations (N = 0)")
        n_points = int(ipoint.max()) + 1 if n_points is None else int(n_points)
        n_frames = int(iframe.max()) + 1 if n_frames is None else int(n_frames)
        if sigma_px is not None and sqrt_info is not None:
            raise ValueError("give either sigma_px or sqrt_info, not both")
        if sqrt_info is None:
            sqrt_info = sqrt_info_point(1.0 if sigma_px is None else sigma_px, n)
        sqrt_info = np.asarray(sqrt_info, dtype=float)
        if sqrt_info.shape != (n, 2, 2) or not np.all(np.isfinite(sqrt_info)):
            raise ValueError(f"sqrt_info must be a finite (N, 2, 2) = ({n}, 2, 2) array, "
                             f"got shape {sqrt_info.shape}")
        self.motion = motion
        self.projection = projection
        self.camera_model = camera_model
        self.square_pixels = bool(square_pixels)
        self.uv = np.ascontiguousarray(uv)
        self.sqrt_info = np.ascontiguousarray(sqrt_info)
        isotropic = (np.all(sqrt_info[:, 0, 1] == 0) and np.all(sqrt_info[:, 1, 0] == 0)
                     and np.all(sqrt_info[:, 0, 0] == sqrt_info[:, 1, 1]))
        # isotropic whitening is a per-observation scalar: cheaper than a (N, 2, 2) product
        self._w_scalar = sqrt_info[:, 0, 0].copy() if isotropic else None
        if global_active is None:
            global_active = self.default_global_active(motion, projection, camera_model, square_pixels)
        super().__init__(residual_dim=2, point_blocks=POINT_BLOCKS, frame_blocks=FRAME_BLOCKS[motion],
                         global_blocks=global_blocks(projection, camera_model, square_pixels),
                         n_points=n_points, n_frames=n_frames, ipoint=ipoint, iframe=iframe,
                         point_active=point_active, frame_active=frame_active,
                         global_active=global_active)
        self._gsl = block_slices(self.global_blocks)
        self._fsl = block_slices(self.frame_blocks)
        if projection == "opencv":
            # the camera model's parameters follow t, contiguous; S maps them to OpenCV's 12
            self._intrinsics = slice(self._gsl["t"].stop, self.global_dim)
            self._S = cameras.selection(camera_model, square_pixels)

    def subset(self, index) -> "TurntableModel":
        """The same model restricted to observations ``index`` (same points, frames, masks)."""
        return TurntableModel(self.ipoint[index], self.iframe[index], self.uv[index],
                              n_points=self.n_points, n_frames=self.n_frames, motion=self.motion,
                              projection=self.projection, camera_model=self.camera_model,
                              square_pixels=self.square_pixels, sqrt_info=self.sqrt_info[index],
                              point_active=self.point_active, frame_active=self.frame_active,
                              global_active=self.global_active)

    def __repr__(self):
        model = f", camera_model={self.camera_model!r}" if self.camera_model else ""
        return (f"TurntableModel(motion={self.motion!r}, projection={self.projection!r}{model}, "
                f"N={self.n_observations}, n_points={self.n_points}, n_frames={self.n_frames})")

    @staticmethod
    def default_global_active(motion: str, projection: str, camera_model: str | None = None,
                              square_pixels: bool = False) -> np.ndarray:
        """Default global mask: everything but the distortion ``k`` of P1 and P2 (the camera
        model of ``"opencv"`` says what it estimates: all of its parameters); nothing for
        projective motion (its globals are the identity of eq. 7)."""
        blocks = global_blocks(projection, camera_model, square_pixels)
        sl = block_slices(blocks)
        mask = np.full(sum(b.size for b in blocks), motion != "projective")
        if projection != "opencv":
            mask[sl["k"]] = False
        return mask

    # -- parameters ----------------------------------------------------------------------------------
    def block(self, name: str):
        """``(kind, slice)`` of a named block, kind in ``{"point", "frame", "global"}``."""
        for kind, blocks in (("global", self.global_blocks), ("frame", self.frame_blocks),
                             ("point", self.point_blocks)):
            sl = block_slices(blocks)
            if name in sl:
                return kind, sl[name]
        raise ValueError(f"unknown block {name!r}; this model has "
                         f"{[b.name for b in self.global_blocks + self.frame_blocks + self.point_blocks]}")

    def value(self, params: Params, name: str):
        """A block's value: a float for size-1 globals, ``(size,)`` for other globals,
        ``(n_frames, size)`` / ``(n_points, size)`` for frame and point blocks (``theta`` as
        ``(n_frames,)``)."""
        kind, sl = self.block(name)
        if kind == "global":
            v = params.globals_[sl]
            return float(v[0]) if v.size == 1 else v.copy()
        arr = params.frames if kind == "frame" else params.points
        v = arr[:, sl].copy()
        return v[:, 0] if v.shape[1] == 1 else v

    def with_value(self, params: Params, name: str, value) -> Params:
        """A copy of ``params`` with block ``name`` set.

        ``value`` has the block's shape, or broadcasts to it: a ``(size,)`` value sets every frame or
        point; ``theta`` may be ``(n_frames,)`` and ``M_j`` ``(n_frames, 3, 3)``.
        """
        out = params.copy()
        kind, sl = self.block(name)
        if kind == "global":
            target = out.globals_[sl]
        else:
            target = (out.frames if kind == "frame" else out.points)[:, sl]
        value = np.asarray(value, dtype=float)
        rows = target.shape[0]
        if kind != "global" and value.shape[:1] == (rows,) and (
                value.ndim > 2 or (value.ndim == 1 and target.shape[1] == 1)):
            value = value.reshape(rows, -1)
        try:
            target[...] = np.broadcast_to(value, target.shape)  # target is a view into out
        except ValueError:
            raise ValueError(f"block {name!r} must have shape {target.shape}, got {value.shape}") from None
        return out

    def initial_params(self, xyz=None, **values) -> Params:
        """Parameters from named values; unnamed blocks take neutral defaults.

        Defaults: ``xyz`` zeros, ``theta`` 0, ``q_j`` and ``q_cam_table`` identity, ``t_j``, ``c``,
        ``t``, ``t_xy``, ``pp``, ``k`` zero, ``M_j`` identity, ``f = s = 1``, ``eta`` 1 for projective
        motion (eq. 7) else 0; for ``"opencv"`` ``f, fx, fy`` 1 and the rest 0. A usable P1 start
        needs at least ``t`` (with ``t_z > 0``) and ``f``.

        Parameters
        ----------
        xyz : (n_points, 3) points in the object frame.
        **values : any block by name, e.g. ``theta=(n_frames,)`` radians, ``M_j=(n_frames, 3, 3)``,
            ``q_cam_table=(4,)``, ``f=800.0``.
        """
        points = np.zeros((self.n_points, self.point_dim))
        frames = np.zeros((self.n_frames, self.frame_dim))
        globals_ = np.zeros(self.global_dim)
        globals_[self._gsl["q_cam_table"].start] = 1.0
        if self.projection == "p1":
            globals_[self._gsl["f"]] = 1.0
        elif self.projection == "opencv":
            for name in ("f", "fx", "fy"):
                if name in self._gsl:
                    globals_[self._gsl[name]] = 1.0
        else:
            globals_[self._gsl["s"]] = 1.0
            globals_[self._gsl["eta"]] = 1.0 if self.motion == "projective" else 0.0
        if self.motion == "rigid":
            frames[:, self._fsl["q_j"].start] = 1.0
        elif self.motion == "projective":
            frames[:, self._fsl["M_j"]] = np.eye(3).reshape(9)
        params = Params(points, frames, globals_)
        if xyz is not None:
            params = self.with_value(params, "xyz", xyz)
        for name, v in values.items():
            params = self.with_value(params, name, v)
        return params

    # -- the forward model ---------------------------------------------------------------------------
    def _globals(self, g: np.ndarray):
        """``q_cam_table, c, t (3; (t_x, t_y, 0) for P2), pp, k`` from the global vector (for
        ``"opencv"``: ``pp`` and ``k`` None, the intrinsics are :meth:`full_intrinsics`)."""
        sl = self._gsl
        if self.projection == "opencv":
            return g[sl["q_cam_table"]], g[sl["c"]], g[sl["t"]], None, None
        if self.projection == "p1":
            t3 = g[sl["t"]]
        else:
            t3 = np.array([g[sl["t_xy"]][0], g[sl["t_xy"]][1], 0.0])
        return g[sl["q_cam_table"]], g[sl["c"]], t3, g[sl["pp"]], g[sl["k"]]

    def _frame_rotations(self, frames: np.ndarray) -> np.ndarray:
        """``R_j`` (or ``M_j``) per frame, ``(n_frames, 3, 3)``."""
        if self.motion == "turntable":
            return rz(frames[:, 0])
        if self.motion == "rigid":
            return quat_to_matrix(frames[:, self._fsl["q_j"]])
        return frames[:, self._fsl["M_j"]].reshape(-1, 3, 3)

    def _frame_translations(self, frames: np.ndarray) -> np.ndarray:
        """``t_j`` per frame, ``(n_frames, 3)``."""
        if self.motion == "turntable":
            return np.zeros((self.n_frames, 3))
        if self.motion == "rigid":
            return frames[:, self._fsl["t_j"]]
        out = np.zeros((self.n_frames, 3))
        out[:, :2] = frames[:, self._fsl["t_xy_j"]]
        return out

    def _whiten(self, a: np.ndarray, rows: slice) -> np.ndarray:
        """``W_k a_k`` for the observations ``rows``; ``a`` is ``(n, 2)`` or ``(n, 2, m)``."""
        if self._w_scalar is not None:
            return a * self._w_scalar[rows].reshape((-1,) + (1,) * (a.ndim - 1))
        W = self.sqrt_info[rows]
        if a.ndim == 2:
            return W[:, :, 0] * a[:, 0, None] + W[:, :, 1] * a[:, 1, None]
        return W[:, :, 0, None] * a[:, None, 0, :] + W[:, :, 1, None] * a[:, None, 1, :]

    def _whiten_identity(self, rows: slice) -> np.ndarray:
        """``W_k I``, the whitened derivative with respect to the principal point, ``(n, 2, 2)``."""
        if self._w_scalar is not None:
            return self._w_scalar[rows, None, None] * np.eye(2)
        return self.sqrt_info[rows]

    def _pass(self, params: Params, jacobians: bool, whiten: bool = True):
        """Evaluate all observations in chunks; returns ``(u or r (N, 2), x_cam (N, 3),
        J_point, J_frame, J_global)`` (Jacobians None unless asked)."""
        g, sl = params.globals_, self._gsl
        q, c, t3, pp, k = self._globals(g)
        n = self.n_observations
        R_ct = quat_to_matrix(q)
        ctx = dict(R_ct=R_ct, t3=t3, c=c, pp=pp, k=k)
        if jacobians:
            # R(q) stays a rotation along any path q(s), so dR/dq_k R^T is skew: dR/dq_k y =
            # omega_k x (R y). omega (3, 4) turns d(R y)/dq into one cross product per observation.
            S = np.einsum("abk,cb->ack", quat_to_matrix_jacobian(q), R_ct)
            ctx["omega_ct"] = np.stack([S[2, 1], S[0, 2], S[1, 0]])
        if self.motion == "turntable":
            ctx["cos"], ctx["sin"] = np.cos(params.frames[:, 0]), np.sin(params.frames[:, 0])
        else:
            ctx["R_j"] = self._frame_rotations(params.frames)
            ctx["t_j"] = self._frame_translations(params.frames)
        if self.projection == "p1":
            ctx["f"] = g[sl["f"]][0]
        elif self.projection == "opencv":
            ctx["full"] = self._S @ g[self._intrinsics]
        else:
            ctx["s"], ctx["eta"] = g[sl["s"]][0], g[sl["eta"]][0]
        out = [np.empty((n, 2)), np.empty((n, 3))]
        if jacobians:
            out += [_observation_last(n, 2, dim) for dim in (self.point_dim, self.frame_dim,
                                                            self.global_dim)]
        else:
            out += [None, None, None]
        for start in range(0, n, _CHUNK):
            self._pass_rows(params, ctx, slice(start, min(n, start + _CHUNK)), whiten, *out)
        return out

    def _pass_rows(self, params, ctx, rows, whiten, r_out, x_out, J_point, J_frame, J_global):
        """One chunk of :meth:`_pass`, writing into the output arrays at ``rows``."""
        sl, fsl = self._gsl, self._fsl
        jf = self.iframe[rows]
        d = params.points[self.ipoint[rows]] - ctx["c"]
        if self.motion == "turntable":
            cos, sin = ctx["cos"][jf], ctx["sin"][jf]
            y = np.empty_like(d)
            y[:, 0] = cos * d[:, 0] - sin * d[:, 1]
            y[:, 1] = sin * d[:, 0] + cos * d[:, 1]
            y[:, 2] = d[:, 2]
        else:
            R_j = ctx["R_j"][jf]
            y = np.einsum("nij,nj->ni", R_j, d) + ctx["t_j"][jf]
        R_ct = ctx["R_ct"]
        x_rel = y @ R_ct.T  # R_cam_table y
        x = x_rel + ctx["t3"]
        x_out[rows] = x
        if self.projection == "p1":
            u = project_p1(x, ctx["f"], ctx["pp"], ctx["k"])
        elif self.projection == "opencv":
            u = cameras.project_opencv(x, ctx["full"])
        else:
            u = project_p2(x, ctx["s"], ctx["eta"], ctx["pp"], ctx["k"])
        r_out[rows] = self._whiten(u - self.uv[rows], rows) if whiten else u
        if J_global is None:
            return

        # Whiten the derivatives of u first: every block is (d u / d x) times a chain, so
        # W (du/dx) X = (W du/dx) X and the wide blocks need no separate whitening pass.
        Jg = J_global[rows]
        if self.projection == "opencv":
            du_dx, du_dfull = cameras.project_opencv_jacobian(x, ctx["full"])
            A = self._whiten(du_dx, rows)
            Jg[:, :, sl["t"]] = A
            Jg[:, :, self._intrinsics] = self._whiten(du_dfull, rows) @ self._S
        elif self.projection == "p1":
            du_dx, du_df, du_dk = project_p1_jacobian(x, ctx["f"], ctx["k"])
            A = self._whiten(du_dx, rows)
            Jg[:, :, sl["t"]] = A
            Jg[:, :, sl["f"]] = self._whiten(du_df, rows)[:, :, None]
        else:
            du_dx, du_ds, du_deta, du_dk = project_p2_jacobian(x, ctx["s"], ctx["eta"], ctx["k"])
            A = self._whiten(du_dx, rows)
            Jg[:, :, sl["t_xy"]] = A[:, :, :2]
            Jg[:, :, sl["s"]] = self._whiten(du_ds, rows)[:, :, None]
            Jg[:, :, sl["eta"]] = self._whiten(du_deta, rows)[:, :, None]
        if self.projection != "opencv":
            Jg[:, :, sl["pp"]] = self._whiten_identity(rows)
            Jg[:, :, sl["k"]] = self._whiten(du_dk, rows)
        # A d(R y)/dq_k = A (omega_k x x_rel) = (x_rel x A_i) . omega_k per row A_i of A
        Jg[:, :, sl["q_cam_table"]] = _times_matrix(_cross_rows(x_rel, A), ctx["omega_ct"])
        B = _times_matrix(A, R_ct)  # d r / d y

        Jp = J_point[rows]
        if self.motion == "turntable":
            # B Rz(theta): columns B0 c + B1 s, -B0 s + B1 c, B2
            Jp[:, :, 0] = B[:, :, 0] * cos[:, None] + B[:, :, 1] * sin[:, None]
            Jp[:, :, 1] = B[:, :, 1] * cos[:, None] - B[:, :, 0] * sin[:, None]
            Jp[:, :, 2] = B[:, :, 2]
            # d y / d theta = e_z x y = (-y1, y0, 0)
            J_frame[rows, :, 0] = B[:, :, 1] * y[:, None, 0] - B[:, :, 0] * y[:, None, 1]
        else:
            Jp[...] = B @ R_j
            Jf = J_frame[rows]
            if self.motion == "rigid":
                q_j = params.frames[jf, fsl["q_j"]]
                Jf[:, :, fsl["q_j"]] = B @ rotate_jacobian_quat(q_j, d)
                Jf[:, :, fsl["t_j"]] = B
            else:
                Jf[:, :, fsl["M_j"]] = (B[:, :, :, None] * d[:, None, None, :]).reshape(-1, 2, 9)
                Jf[:, :, fsl["t_xy_j"]] = B[:, :, :2]
        np.negative(Jp, out=Jg[:, :, sl["c"]])

    def evaluate(self, params: Params, jacobians: bool = True) -> Evaluation:
        """Whitened residuals ``W (u(a) - uv)`` ``(N, 2)`` and ambient Jacobian blocks
        ``J_point (N, 2, 3)``, ``J_frame (N, 2, frame_dim)``, ``J_global (N, 2, global_dim)``
        (stored observation-last: ``J.transpose(1, 2, 0)`` is contiguous)."""
        self.check_params(params)
        r, _, J_point, J_frame, J_global = self._pass(params, jacobians)
        return Evaluation(r, J_point, J_frame, J_global)

    def project(self, params: Params) -> np.ndarray:
        """Predicted pixels ``(N, 2)`` of every observation (not whitened)."""
        self.check_params(params)
        return self._pass(params, jacobians=False, whiten=False)[0]

    def in_front(self, params: Params) -> np.ndarray:
        """``(N,)`` bool: the observation's point lies in front of the camera (``z_cam > 0``)."""
        self.check_params(params)
        x = self._pass(params, jacobians=False, whiten=False)[1]
        if self.projection in ("p1", "opencv"):
            return x[:, 2] > 0
        # P2: the depth is 1/eta + z = (1 + eta z) / eta; eta = 0 is orthographic (all in front)
        eta = params.globals_[self._gsl["eta"]][0]
        if eta == 0.0:
            return np.ones(x.shape[0], bool)
        return eta * (1.0 + eta * x[:, 2]) > 0

    # -- reporting conversions -----------------------------------------------------------------------
    def R_cam_table(self, params: Params) -> np.ndarray:
        """``(3, 3)`` rotation taking table-frame vectors to the camera frame."""
        return quat_to_matrix(params.globals_[self._gsl["q_cam_table"]])

    def t_cam_table(self, params: Params) -> np.ndarray:
        """``(3,)`` translation of the camera from the table frame; for P2 ``(t_x, t_y, 1/eta)``
        (inf at ``eta = 0``)."""
        g = params.globals_
        if self.projection in ("p1", "opencv"):
            return g[self._gsl["t"]].copy()
        eta = g[self._gsl["eta"]][0]
        with np.errstate(divide="ignore"):
            return np.array([*g[self._gsl["t_xy"]], 1.0 / eta])

    def full_intrinsics(self, params: Params) -> np.ndarray:
        """OpenCV's 12 coefficients ``(fx, fy, cx, cy, k1, k2, p1, p2, k3, k4, k5, k6)``
        (:data:`reconstruct.geometry.cameras.FULL`) of the camera, any projection (P2: ``f = s / eta``)."""
        if self.projection == "opencv":
            return self._S @ params.globals_[self._intrinsics]
        f = self.f_px(params)
        full = np.zeros(len(cameras.FULL))
        full[:4] = f, f, *params.globals_[self._gsl["pp"]]
        full[4:6] = params.globals_[self._gsl["k"]]
        return full

    @property
    def camera_param_names(self) -> tuple:
        """The camera-model blocks (``"opencv"``): COLMAP's names, less ``fy`` with square pixels."""
        return cameras.estimated_names(self.camera_model, self.square_pixels)

    def camera_params(self, params: Params) -> np.ndarray:
        """All parameters of ``camera_model`` in COLMAP's order (``fy = fx`` with square pixels;
        ``"opencv"`` only)."""
        if self.projection != "opencv":
            raise ValueError(f"projection {self.projection!r} has no camera model; see full_intrinsics")
        return cameras.params_from_full(self.camera_model, self.full_intrinsics(params))

    def with_square_pixels(self, params: Params):
        """The same problem with one focal length: ``(model, params)`` without the ``fy`` block,
        ``fx`` as it was (its activity kept, the other masks too)."""
        if self.projection != "opencv" or self.square_pixels:
            raise ValueError("with_square_pixels needs an 'opencv' model with fx and fy")
        sl = self._gsl
        keep = np.ones(self.global_dim, bool)
        keep[sl["fy"]] = False
        model = TurntableModel(self.ipoint, self.iframe, self.uv, n_points=self.n_points,
                               n_frames=self.n_frames, motion=self.motion, projection="opencv",
                               camera_model=self.camera_model, square_pixels=True,
                               sqrt_info=self.sqrt_info, point_active=self.point_active.copy(),
                               frame_active=self.frame_active.copy(),
                               global_active=self.global_active[keep])
        return model, Params(params.points.copy(), params.frames.copy(), params.globals_[keep])

    def f_px(self, params: Params) -> float:
        """Focal length in pixels: ``f`` (P1), ``s / eta`` (P2; inf at ``eta = 0``), ``fx`` (opencv)."""
        g = params.globals_
        if self.projection == "opencv":
            return float(self.full_intrinsics(params)[0])
        if self.projection == "p1":
            return float(g[self._gsl["f"]][0])
        with np.errstate(divide="ignore"):
            return float(g[self._gsl["s"]][0] / g[self._gsl["eta"]][0])

    def K(self, params: Params) -> np.ndarray:
        """The equivalent ``(3, 3)`` pinhole matrix ``[[f, 0, cx], [0, f, cy], [0, 0, 1]]``
        (``fx, fy`` for ``"opencv"``)."""
        if self.projection == "opencv":
            return cameras.K_matrix(self.full_intrinsics(params))
        f = self.f_px(params)
        cx, cy = params.globals_[self._gsl["pp"]]
        return np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])

    def dist_coeffs(self, params: Params) -> np.ndarray:
        """OpenCV distortion vector ``(k1, k2, 0, 0)`` (``"opencv"``: ``(k1, k2, p1, p2, k3)``,
        and ``k4, k5, k6`` with FULL_OPENCV)."""
        if self.projection == "opencv":
            full = self.full_intrinsics(params)
            return cameras.opencv_dist(full, 8 if self.camera_model == "FULL_OPENCV" else 5)
        return np.array([*params.globals_[self._gsl["k"]], 0.0, 0.0])

    def tilt_deg(self, params: Params) -> float:
        """Angle between the optical axis and the table axis, degrees (docs/conventions.md: 90
        looking horizontally, 180 straight down)."""
        return float(tilt_deg_of_quat(params.globals_[self._gsl["q_cam_table"]]))

    def distance(self, params: Params) -> float:
        """``|t_cam_table|``, in the length unit of the points."""
        return float(np.linalg.norm(self.t_cam_table(params)))

    def cam_from_object(self, params: Params):
        """Per-frame pinhole pose: ``p_in_cam = R[j] p_in_obj + t[j]``.

        Returns ``R (n_frames, 3, 3)``, ``t (n_frames, 3)``; with :meth:`K` and :meth:`dist_coeffs`
        these reproduce :meth:`project` through ``cv2.projectPoints``. Not defined for projective
        motion (ValueError).
        """
        if self.motion == "projective":
            raise ValueError("projective motion (eq. 7) has no rigid camera pose")
        R_ct = self.R_cam_table(params)
        c = params.globals_[self._gsl["c"]]
        R_j = self._frame_rotations(params.frames)
        t_j = self._frame_translations(params.frames)
        R = R_ct @ R_j
        t = (t_j - R_j @ c) @ R_ct.T + self.t_cam_table(params)
        return R, t

    def to_projection(self, params: Params, projection: str, camera_model: str | None = None):
        """The same camera in another projection: ``f = s / eta``, ``t_z = 1 / eta`` between P1 and
        P2; P1 is OpenCV's with ``fx = fy = f``, ``(cx, cy) = pp``, ``k1, k2 = k`` (``"opencv"``
        with ``camera_model``, default OPENCV). ValueError when the target cannot hold the camera
        (``fx != fy`` or tangential terms in P1 or P2, :func:`reconstruct.geometry.cameras.params_from_full`).

        Returns ``(model, params)``; the masks follow (``f`` <-> ``s`` <-> ``fx, fy``, ``t_z`` <->
        ``eta``); parameters the source does not have are inactive (held at 0).
        """
        if projection not in PROJECTIONS:
            raise ValueError(f"projection must be one of {PROJECTIONS}, got {projection!r}")
        if self.motion == "projective" and projection != "p2":
            raise ValueError("projective motion (eq. 7) uses projection 'p2'")
        if "opencv" in (projection, self.projection):
            return self._to_or_from_opencv(params, projection, camera_model)
        g, a, sl = params.globals_, self.global_active, self._gsl
        new_sl = block_slices(GLOBAL_BLOCKS[projection])
        new_g = np.zeros(sum(b.size for b in GLOBAL_BLOCKS[projection]))
        new_a = np.zeros(new_g.shape, bool)
        for name in ("q_cam_table", "c", "pp", "k"):
            new_g[new_sl[name]], new_a[new_sl[name]] = g[sl[name]], a[sl[name]]
        if projection == self.projection:
            new_g, new_a = g.copy(), a.copy()
        elif projection == "p2":
            t_z = g[sl["t"]][2]
            if t_z == 0:
                raise ValueError("cannot convert to P2 with t_z = 0 (eta = 1/t_z)")
            new_g[new_sl["t_xy"]], new_a[new_sl["t_xy"]] = g[sl["t"]][:2], a[sl["t"]][:2]
            new_g[new_sl["s"]], new_a[new_sl["s"]] = g[sl["f"]] / t_z, a[sl["f"]]
            new_g[new_sl["eta"]], new_a[new_sl["eta"]] = 1.0 / t_z, a[sl["t"]][2]
        else:
            eta = g[sl["eta"]][0]
            if eta == 0:
                raise ValueError("cannot convert to P1 with eta = 0 (orthographic: t_z = inf)")
            new_g[new_sl["t"]] = [*g[sl["t_xy"]], 1.0 / eta]
            new_a[new_sl["t"]] = [*a[sl["t_xy"]], a[sl["eta"]][0]]
            new_g[new_sl["f"]], new_a[new_sl["f"]] = g[sl["s"]] / eta, a[sl["s"]]
        model = TurntableModel(self.ipoint, self.iframe, self.uv, n_points=self.n_points,
                               n_frames=self.n_frames, motion=self.motion, projection=projection,
                               sqrt_info=self.sqrt_info, point_active=self.point_active.copy(),
                               frame_active=self.frame_active.copy(), global_active=new_a)
        return model, Params(params.points.copy(), params.frames.copy(), new_g)

    def _to_or_from_opencv(self, params: Params, projection: str, camera_model: str | None):
        """:meth:`to_projection` where either side is ``"opencv"`` (through P1 for P2)."""
        if self.projection == "p2":
            return self.to_projection(params, "p1")[0]._to_or_from_opencv(
                self.to_projection(params, "p1")[1], projection, camera_model)
        if projection == "p2":
            model, p = self._to_or_from_opencv(params, "p1", None)
            return model.to_projection(p, "p2")
        g, a, sl = params.globals_, self.global_active, self._gsl
        full = self.full_intrinsics(params)
        # which of OpenCV's 12 coefficients the source estimates
        if self.projection == "opencv":
            full_active = self._S @ a[self._intrinsics] > 0
        else:
            full_active = np.zeros(len(cameras.FULL), bool)
            full_active[:2] = a[sl["f"]][0]
            full_active[2:4] = a[sl["pp"]]
            full_active[4:6] = a[sl["k"]]
        target = "RADIAL" if projection == "p1" else cameras.check_model(
            "OPENCV" if camera_model is None else camera_model)
        values = cameras.params_from_full(target, full)
        active = cameras.selection(target).T @ full_active > 0
        blocks = global_blocks("opencv", target)
        new_sl = block_slices(blocks)
        new_g = np.zeros(sum(b.size for b in blocks))
        new_a = np.zeros(new_g.shape, bool)
        for name in ("q_cam_table", "c", "t"):
            new_g[new_sl[name]], new_a[new_sl[name]] = g[sl[name]], a[sl[name]]
        new_g[new_sl["t"].stop:], new_a[new_sl["t"].stop:] = values, active
        if projection == "p1":  # (f, cx, cy, k1, k2) -> the blocks f, pp, k
            p1_sl = block_slices(GLOBAL_BLOCKS["p1"])
            g1 = np.zeros(sum(b.size for b in GLOBAL_BLOCKS["p1"]))
            a1 = np.zeros(g1.shape, bool)
            g1[:10], a1[:10] = new_g[:10], new_a[:10]
            for name, idx in (("f", [10]), ("pp", [11, 12]), ("k", [13, 14])):
                g1[p1_sl[name]], a1[p1_sl[name]] = new_g[idx], new_a[idx]
            new_g, new_a, target = g1, a1, None
        model = TurntableModel(self.ipoint, self.iframe, self.uv, n_points=self.n_points,
                               n_frames=self.n_frames, motion=self.motion, projection=projection,
                               camera_model=target, sqrt_info=self.sqrt_info,
                               point_active=self.point_active.copy(),
                               frame_active=self.frame_active.copy(), global_active=new_a)
        return model, Params(params.points.copy(), params.frames.copy(), new_g)


# -- gauge -------------------------------------------------------------------------------------------

def _flat_on_table(points_in_obj: np.ndarray) -> bool:
    """True if the points lie in one plane perpendicular to the turntable axis (a flat target on
    the table: equal object ``z``, to 1e-9 of the target's extent)."""
    z = points_in_obj[:, 2]
    extent = max(float(np.ptp(points_in_obj, axis=0).max()), 1e-300)
    return bool(np.ptp(z) <= 1e-9 * extent)


def recommended_masks(model: TurntableModel, scenario: str, params: Params | None = None):
    """Activity masks that remove the gauge freedoms of a scenario (docs/formulation.md, "Gauge").

    Parameters
    ----------
    model : TurntableModel
    scenario : {"calibration", "sfm_known_camera", "sfm"}
        ``calibration``: points known (fixed), camera and motion estimated. ``sfm_known_camera``:
        camera (``q_cam_table``, ``t``, intrinsics) known, points and motion estimated. ``sfm``:
        points and motion estimated, and for turntable motion also the camera pose and focal length
        (``q_cam_table``, ``t``/``t_xy``, ``f``/``s, eta``) with the principal point known; free
        (rigid, projective) motion absorbs the camera pose and keeps the intrinsics known, so there
        ``sfm`` equals ``sfm_known_camera``.
    params : Params, needed for free-motion SfM, where the fixed components are chosen from the
        current values. For turntable calibration with P1 or P2, if given and the known points
        are a flat target on the table (equal ``z``), the principal point is kept known: such views
        cannot fix it. With ``"opencv"`` calibration activates every parameter of the camera model
        (what a sequence cannot fix is found from the covariance by the caller:
        :func:`calib.calibrate.unobservable`); its SfM the focal lengths, as ``f`` of P1.

    Returns
    -------
    point_active (n_points, 3), frame_active (n_frames, frame_dim), global_active (global_dim,)
    """
    if scenario not in SCENARIOS:
        raise ValueError(f"scenario must be one of {SCENARIOS}, got {scenario!r}")
    m, sl, fsl = model, model._gsl, model._fsl
    points = np.full((m.n_points, 3), scenario != "calibration")
    frames = np.ones((m.n_frames, m.frame_dim), bool)
    glob = np.zeros(m.global_dim, bool)
    if m.projection == "opencv":
        intrinsics = m.camera_param_names
    else:
        intrinsics = ("f",) if m.projection == "p1" else ("s", "eta")
    translation = "t_xy" if m.projection == "p2" else "t"
    pp = ("pp",) if m.projection != "opencv" else ()

    if m.motion == "turntable":
        if scenario != "calibration" and m.n_frames < 2:
            raise ValueError("structure from motion needs at least 2 frames")
        frames[0] = False  # theta offset <-> rotation of the object about the axis
        if scenario == "calibration":
            for name in ("q_cam_table", "c", translation, *intrinsics, *pp):
                glob[sl[name]] = True
            if pp and params is not None and _flat_on_table(params.points):
                # a flat target lying on the table is seen in one plane in every frame: all views
                # carry a single homography's constraints, which cannot fix f and pp together
                glob[sl["pp"]] = False
            if m.n_frames == 1:
                glob[sl["c"]] = False  # c trades with t
            else:
                glob[sl["c"].start + 2] = False  # c_z trades with t along the axis
        elif scenario == "sfm":
            # pp stays known: with it free, turntable motion leaves a 1-dof family (pp_y, f, tilt)
            for name in ("q_cam_table", translation, *intrinsics):
                if name not in ("cx", "cy") and not name.startswith(("k", "p")):
                    glob[sl[name]] = True  # opencv: the focal lengths only, like f of P1
            points[0] = False  # scale, shift along the axis, turn about the axis
        return points, frames, glob

    if m.motion == "rigid":
        if scenario == "calibration":
            # q_cam_table, c and t are absorbed by the free frame poses
            for name in (*intrinsics, *pp):
                glob[sl[name]] = True
            if m.projection == "p2":
                # a common shift of every t_j along the optical axis trades with (s, eta): fix the
                # component of frame 0's t_j closest to the optical axis
                axis = m.R_cam_table(params if params is not None else m.initial_params())[2]
                frames[0, fsl["t_j"].start + int(np.argmax(np.abs(axis)))] = False
            return points, frames, glob
        if params is None:
            raise ValueError("free-motion SfM needs params to choose the component that fixes scale")
        if m.n_frames < 2:
            raise ValueError("free-motion SfM needs at least 2 frames")
        frames[0] = False
        # the scale gauge moves t_j along Rct^T (b_j - A_j A_0^T b_0) (camera pose A_j, b_j)
        R, t = m.cam_from_object(params)
        direction = (t - np.einsum("jab,cb,c->ja", R, R[0], t[0])) @ m.R_cam_table(params)
        j, a = np.unravel_index(np.argmax(np.abs(direction[1:])), direction[1:].shape)
        frames[1 + j, fsl["t_j"].start + a] = False
        return points, frames, glob

    # projective: the 15-dof projective gauge (frames: M_j, t_xy_j)
    if scenario == "calibration":
        return points, frames, glob
    if params is None:
        raise ValueError("projective SfM needs params to choose the fixed point coordinates")
    if m.n_points < 4:
        raise ValueError("projective SfM needs at least 4 points")
    frames[0] = False  # 11 dof; the remaining 4 move points along the rays of frame 0
    # with identity globals frame 0 is the camera [M0 | (t_x, t_y, 1)] acting on p - c; its centre
    # C solves M0 (C - c) + (t_x, t_y, 1) = 0
    M0 = params.frames[0, fsl["M_j"]].reshape(3, 3)
    T0 = np.array([*params.frames[0, fsl["t_xy_j"]], 1.0])
    centre = params.globals_[sl["c"]] - np.linalg.solve(M0, T0)
    for i in range(4):
        ray = params.points[i] - centre
        points[i, int(np.argmax(np.abs(ray)))] = False
    return points, frames, glob


# -- dense utilities for tests and gauge analysis ----------------------------------------------------

def _tangent_maps(blocks, values: np.ndarray, active: np.ndarray):
    """Per-row ``(ambient_dim, n_active_tangent)`` maps from active tangent steps to ambient ones."""
    rows = []
    sl = block_slices(blocks)
    for v, a in zip(values, active):
        cols = []
        for b in blocks:
            s = sl[b.name]
            if b.manifold == QUATERNION:
                if a[s].all():
                    E = np.zeros((v.size, 3))
                    E[s] = quat_plus_jacobian(v[s])
                    cols.append(E)
            else:
                for i in np.flatnonzero(a[s]):
                    E = np.zeros((v.size, 1))
                    E[s.start + i, 0] = 1.0
                    cols.append(E)
        rows.append(np.hstack(cols) if cols else np.zeros((v.size, 0)))
    return rows


def dense_jacobian(problem: LeastSquaresProblem, params: Params) -> np.ndarray:
    """The whole ``(N k, n_active)`` Jacobian with respect to the active parameters in tangent
    coordinates (points, then frames, then globals; quaternions through the Ceres plus-Jacobian).

    For small problems only (tests, gauge counting by SVD).
    """
    ev = problem.evaluate(params, jacobians=True)
    n, k = ev.residuals.shape
    pieces = []
    for J, blocks, values, active, index in (
            (ev.J_point, problem.point_blocks, params.points, problem.point_active, problem.ipoint),
            (ev.J_frame, problem.frame_blocks, params.frames, problem.frame_active, problem.iframe),
            (ev.J_global, problem.global_blocks, params.globals_[None], problem.global_active[None],
             np.zeros(n, int))):
        if not len(blocks):
            continue
        for row, E in enumerate(_tangent_maps(blocks, values, active)):
            if E.shape[1] == 0:
                continue
            D = np.zeros((n, k, E.shape[1]))
            sel = index == row
            D[sel] = J[sel] @ E
            pieces.append(D.reshape(n * k, -1))
    return np.hstack(pieces)


def plus_active(problem: LeastSquaresProblem, params: Params, delta: np.ndarray) -> Params:
    """Apply a tangent step ``delta`` over the active parameters (the column order of
    :func:`dense_jacobian`); quaternions move by Ceres' ``QuaternionManifold::Plus``."""
    out = params.copy()
    delta = np.asarray(delta, dtype=float)
    pos = 0
    for name, blocks, active in (("points", problem.point_blocks, problem.point_active),
                                 ("frames", problem.frame_blocks, problem.frame_active),
                                 ("globals_", problem.global_blocks, problem.global_active[None])):
        arr = getattr(out, name)
        arr2 = arr if arr.ndim == 2 else arr[None]
        sl = block_slices(blocks)
        for r in range(arr2.shape[0]):
            for b in blocks:
                s, a = sl[b.name], active[r, sl[b.name]]
                if b.manifold == QUATERNION:
                    if a.all():
                        arr2[r, s] = quat_plus(arr2[r, s], delta[pos:pos + 3])
                        pos += 3
                else:
                    idx = s.start + np.flatnonzero(a)
                    arr2[r, idx] += delta[pos:pos + idx.size]
                    pos += idx.size
    if pos != delta.size:
        raise ValueError(f"delta must have {pos} entries (the active tangent size), got {delta.size}")
    return out
