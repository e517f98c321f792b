"""The contract between a least-squares model and the engine that solves it.

A problem is a vectorized model over ``N`` observations. Every observation ``k`` depends on at most
one *point* (``ipoint[k]``), at most one *frame* (``iframe[k]``) and on the *globals*. One call of
:meth:`LeastSquaresProblem.evaluate` returns all whitened residuals and the three Jacobian blocks of
every observation as flat arrays, so no solver ever runs per-observation Python math.

Parameters live in three arrays (:class:`Params`):

* ``points``  ``(n_points, point_dim)``
* ``frames``  ``(n_frames, frame_dim)``
* ``globals_`` ``(global_dim,)``

Each of the three vectors is cut into named :class:`Block` s (e.g. a rigid frame is ``q (4)`` then
``t (3)``). A block is either Euclidean or a unit quaternion ``(w, x, y, z)``; Jacobians are always
with respect to the *ambient* coordinates, and the solvers map them to the tangent space with the
block's manifold (the same one Ceres' ``QuaternionManifold`` uses).

Which components are estimated is configuration, kept beside the data in boolean masks of the same
shapes (``point_active``, ``frame_active``, ``global_active``). A quaternion block is either wholly
active or wholly inactive.

Residuals are whitened: ``r_k = W_k (f_k(a) - u_k)`` with ``W_k`` the square root of the observation's
information matrix (eq. 14 of Szeliski & Kang), so the cost is ``0.5 * sum_k |r_k|^2`` (Ceres'
convention) and a unit residual is one standard deviation.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field

import numpy as np

EUCLIDEAN = "euclidean"
QUATERNION = "quaternion"


@dataclass(frozen=True)
class Block:
    """A named, contiguous run of parameters.

    Parameters
    ----------
    name : str
        Name used in results (e.g. ``"q_cam_table"``, ``"theta"``, ``"f"``).
    size : int
        Ambient size (4 for a quaternion).
    manifold : {"euclidean", "quaternion"}
        How the block is updated. A quaternion block has tangent size 3.
    """

    name: str
    size: int
    manifold: str = EUCLIDEAN

    def __post_init__(self):
        if self.manifold not in (EUCLIDEAN, QUATERNION):
            raise ValueError(f"block {self.name!r}: manifold must be 'euclidean' or 'quaternion', "
                             f"got {self.manifold!r}")
        if self.manifold == QUATERNION and self.size != 4:
            raise ValueError(f"block {self.name!r}: a quaternion block has size 4, got {self.size}")
        if self.size < 1:
            raise ValueError(f"block {self.name!r}: size must be >= 1, got {self.size}")

    @property
    def tangent_size(self) -> int:
        return 3 if self.manifold == QUATERNION else self.size


def block_slices(blocks) -> dict[str, slice]:
    """Map each block name to its slice in the concatenated vector."""
    out, start = {}, 0
    for b in blocks:
        out[b.name] = slice(start, start + b.size)
        start += b.size
    return out


def blocks_size(blocks) -> int:
    """Total ambient size of a sequence of blocks."""
    return int(sum(b.size for b in blocks))


@dataclass
class Params:
    """Parameter values: points ``(n_points, point_dim)``, frames ``(n_frames, frame_dim)``,
    globals ``(global_dim,)``, all float64."""

    points: np.ndarray
    frames: np.ndarray
    globals_: np.ndarray

    def copy(self) -> "Params":
        return Params(self.points.copy(), self.frames.copy(), self.globals_.copy())


@dataclass
class Evaluation:
    """One vectorized pass of the model.

    Attributes
    ----------
    residuals : (N, k) whitened residuals.
    J_point : (N, k, point_dim) or None, d r / d point (ambient).
    J_frame : (N, k, frame_dim) or None, d r / d frame (ambient).
    J_global : (N, k, global_dim) or None, d r / d globals (ambient).
    """

    residuals: np.ndarray
    J_point: np.ndarray | None = None
    J_frame: np.ndarray | None = None
    J_global: np.ndarray | None = None


@dataclass
class LeastSquaresProblem:
    """Base class of every model the engine solves.

    Subclasses set the block layouts and implement :meth:`evaluate`. The index arrays refer to
    points and frames; a problem without points (or frames) uses ``point_blocks=()`` and an
    ``ipoint`` of all zeros with ``n_points=0`` (the solver then ignores that block).

    Attributes
    ----------
    residual_dim : int
        ``k``, residual components per observation (2 for image points).
    point_blocks, frame_blocks, global_blocks : tuple of Block
    n_points, n_frames : int
    ipoint, iframe : (N,) int arrays
    point_active : (n_points, point_dim) bool
    frame_active : (n_frames, frame_dim) bool
    global_active : (global_dim,) bool
    """

    residual_dim: int
    point_blocks: tuple
    frame_blocks: tuple
    global_blocks: tuple
    n_points: int
    n_frames: int
    ipoint: np.ndarray
    iframe: np.ndarray
    point_active: np.ndarray = field(default=None)
    frame_active: np.ndarray = field(default=None)
    global_active: np.ndarray = field(default=None)

    def __post_init__(self):
        self.ipoint = np.ascontiguousarray(self.ipoint, dtype=np.int64)
        self.iframe = np.ascontiguousarray(self.iframe, dtype=np.int64)
        if self.point_active is None:
            self.point_active = np.ones((self.n_points, self.point_dim), bool)
        if self.frame_active is None:
            self.frame_active = np.ones((self.n_frames, self.frame_dim), bool)
        if self.global_active is None:
            self.global_active = np.ones(self.global_dim, bool)
        self.point_active = np.asarray(self.point_active, bool)
        self.frame_active = np.asarray(self.frame_active, bool)
        self.global_active = np.asarray(self.global_active, bool)
        self.check_layout()

    # -- layout ---------------------------------------------------------------------------------
    @property
    def point_dim(self) -> int:
        return blocks_size(self.point_blocks)

    @property
    def frame_dim(self) -> int:
        return blocks_size(self.frame_blocks)

    @property
    def global_dim(self) -> int:
        return blocks_size(self.global_blocks)

    @property
    def n_observations(self) -> int:
        return int(self.ipoint.shape[0])

    def with_masks(self, point_active: np.ndarray, frame_active: np.ndarray,
                   global_active: np.ndarray) -> "LeastSquaresProblem":
        """The same problem (same observations, shared arrays) with these activity masks (``False``:
        the parameter is held at its value), checked once here: one call instead of assigning the three
        masks and remembering :meth:`check_layout`."""
        out = copy.copy(self)
        out.point_active, out.frame_active, out.global_active = (
            np.asarray(a, bool) for a in (point_active, frame_active, global_active))
        out.check_layout()
        return out

    def check_layout(self) -> None:
        """Raise ``ValueError`` naming the first inconsistency in indices or masks."""
        n = self.ipoint.shape
        if self.ipoint.ndim != 1 or self.iframe.shape != n:
            raise ValueError(f"ipoint and iframe must both have shape (N,), got {self.ipoint.shape} "
                             f"and {self.iframe.shape}")
        if n[0] == 0:
            raise ValueError("the problem has no observations (N = 0)")
        for name, idx, count, dim in (("ipoint", self.ipoint, self.n_points, self.point_dim),
                                      ("iframe", self.iframe, self.n_frames, self.frame_dim)):
            if dim and (idx.min() < 0 or idx.max() >= count):
                raise ValueError(f"{name} must lie in [0, {count}), got range "
                                 f"[{idx.min()}, {idx.max()}]")
        for name, mask, shape in (("point_active", self.point_active, (self.n_points, self.point_dim)),
                                  ("frame_active", self.frame_active, (self.n_frames, self.frame_dim)),
                                  ("global_active", self.global_active, (self.global_dim,))):
            if mask.shape != shape:
                raise ValueError(f"{name} must have shape {shape}, got {mask.shape}")
        for blocks, mask, what in ((self.point_blocks, self.point_active, "point"),
                                   (self.frame_blocks, self.frame_active, "frame"),
                                   (self.global_blocks, self.global_active[None, :], "global")):
            sl = block_slices(blocks)
            for b in blocks:
                if b.manifold == QUATERNION and mask.size:
                    part = mask[:, sl[b.name]]
                    if np.any(part.any(axis=1) != part.all(axis=1)):
                        raise ValueError(f"{what} block {b.name!r} is a quaternion: make it wholly "
                                         "active or wholly inactive")
        names = [b.name for b in (*self.point_blocks, *self.frame_blocks, *self.global_blocks)]
        if len(set(names)) != len(names):
            raise ValueError(f"block names must be unique across points, frames and globals, got {names}")
        if not (self.point_active.any() or self.frame_active.any() or self.global_active.any()):
            raise ValueError("every parameter is inactive: there is nothing to estimate")

    def check_params(self, params: Params) -> None:
        """Raise ``ValueError`` if ``params`` does not fit this problem or is not finite."""
        for name, arr, shape in (("points", params.points, (self.n_points, self.point_dim)),
                                 ("frames", params.frames, (self.n_frames, self.frame_dim)),
                                 ("globals_", params.globals_, (self.global_dim,))):
            if np.shape(arr) != shape:
                raise ValueError(f"params.{name} must have shape {shape}, got {np.shape(arr)}")
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"params.{name} contains NaN or inf")

    def named(self, params: Params) -> dict:
        """Parameter values by block name: globals as arrays ``(size,)`` (a float for size 1),
        frame blocks as ``(n_frames, size)``, point blocks as ``(n_points, size)``."""
        out = {}
        for blocks, arr, per in ((self.global_blocks, params.globals_, False),
                                 (self.frame_blocks, params.frames, True),
                                 (self.point_blocks, params.points, True)):
            for b in blocks:
                v = arr[..., block_slices(blocks)[b.name]]
                out[b.name] = float(v[0]) if (not per and b.size == 1) else np.array(v)
        return out

    # -- model ------------------------------------------------------------------------------------
    def evaluate(self, params: Params, jacobians: bool = True) -> Evaluation:
        """Whitened residuals ``(N, k)`` and, if asked, the ambient Jacobian blocks."""
        raise NotImplementedError

    def subset(self, index) -> "LeastSquaresProblem":
        """The same problem (same points, frames, globals and masks) restricted to the observations
        ``index`` (an integer array into ``0..N-1``). The ceres adapter evaluates single
        observations this way when Ceres asks for one whose blocks are not in its cache."""
        raise NotImplementedError
