"""Tangent-space layout of a :class:`~reconstruct.geometry.problem.LeastSquaresProblem`.

Each of the three parameter groups (points, frames, globals) has an *ambient* layout (the blocks of
``problem.py``) and a *tangent* layout: a Euclidean block keeps its size, a quaternion block has 3
tangent coordinates updated with the Ceres ``QuaternionManifold`` plus. Every item of a group keeps
the full tangent width, so all per-item work is batched; inactive point coordinates get a zero
Jacobian column (and a zero step), inactive frame coordinates are left out of the reduced system,
and inactive globals are dropped from it altogether (``Layout.g_cols``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from reconstruct.geometry.problem import QUATERNION, LeastSquaresProblem, Params, block_slices
from reconstruct.geometry.rotations import quat_plus, quat_plus_jacobian


@dataclass
class GroupLayout:
    """Ambient and tangent layout of one parameter group.

    Attributes
    ----------
    name : {"point", "frame", "global"}
    blocks : tuple of Block
    active : (n_items, dim) bool, ambient components being estimated.
    dim, tdim : ambient and tangent width of one item.
    t_active : (n_items, tdim) bool, tangent components being estimated.
    in_state : (n_items, dim) bool, ambient components of blocks that are not wholly inactive (what
        Ceres holds in its state vector; used for the parameter tolerance).
    """

    name: str
    blocks: tuple
    active: np.ndarray

    def __post_init__(self):
        self.active = np.atleast_2d(self.active) if self.active.ndim == 1 else self.active
        amb_sl = block_slices(self.blocks)
        self.dim = int(sum(b.size for b in self.blocks))
        self.quat = []          # (ambient slice, tangent slice) of each quaternion block
        euc_amb, euc_tan = [], []
        t = 0
        self.tangent_slices = {}
        for b in self.blocks:
            a = amb_sl[b.name]
            ts = slice(t, t + b.tangent_size)
            self.tangent_slices[b.name] = ts
            if b.manifold == QUATERNION:
                self.quat.append((a, ts))
            else:
                euc_amb.extend(range(a.start, a.stop))
                euc_tan.extend(range(ts.start, ts.stop))
            t += b.tangent_size
        self.tdim = t
        self.euc_amb = np.array(euc_amb, dtype=np.int64)
        self.euc_tan = np.array(euc_tan, dtype=np.int64)
        n = self.active.shape[0]
        self.t_active = np.zeros((n, self.tdim), bool)
        self.in_state = np.zeros((n, self.dim), bool)
        self.t_active[:, self.euc_tan] = self.active[:, self.euc_amb]
        for b in self.blocks:
            a, ts = amb_sl[b.name], self.tangent_slices[b.name]
            any_active = self.active[:, a].any(axis=1)
            self.in_state[:, a] = any_active[:, None]
            if b.manifold == QUATERNION:
                self.t_active[:, ts] = any_active[:, None]
        self.all_active = bool(self.t_active.all())

    def to_tangent(self, J: np.ndarray, values: np.ndarray) -> np.ndarray:
        """Map ambient Jacobians ``(N, k, dim)`` of points or frames to tangent ones ``(N, k, tdim)``,
        the quaternion blocks through their plus-Jacobians at ``values`` ``(N, dim)`` (the ambient
        parameters of each row's item). Inactive columns are not zeroed here."""
        if not self.quat:
            return J
        out = np.empty(J.shape[:2] + (self.tdim,))
        out[..., self.euc_tan] = J[..., self.euc_amb]
        for a, ts in self.quat:
            P = quat_plus_jacobian(values[:, a])                           # (N, 4, 3)
            out[..., ts] = np.matmul(J[..., a], P)
        return out

    def global_tangent_map(self, values: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """``(dim, len(cols))`` matrix taking ambient global Jacobian columns to the tangent
        coordinates ``cols`` (the active ones): identity columns for Euclidean components, the
        quaternion plus-Jacobian for quaternion blocks."""
        T = np.zeros((self.dim, self.tdim))
        T[self.euc_amb, self.euc_tan] = 1.0
        for a, ts in self.quat:
            T[a, ts] = quat_plus_jacobian(values[a])
        return T[:, cols]

    def plus(self, values: np.ndarray, delta: np.ndarray) -> np.ndarray:
        """``Plus(values, delta)``: ambient ``(n, dim)`` (or ``(dim,)``) moved by tangent ``delta``
        of matching shape ``(n, tdim)``; inactive components must have a zero ``delta``."""
        out = values.copy()
        out[..., self.euc_amb] += delta[..., self.euc_tan]
        for a, ts in self.quat:
            out[..., a] = quat_plus(values[..., a], delta[..., ts])
        return out

    def labels(self) -> list[tuple[str, str, int]]:
        """``(block name, manifold, component)`` of each tangent coordinate of one item."""
        out = []
        for b in self.blocks:
            out.extend((b.name, b.manifold, c) for c in range(b.tangent_size))
        return out


@dataclass
class Layout:
    """The three groups of a problem plus the flat layout of the reduced (frames + globals) system.

    The reduced vector ``c`` is the frames' tangent coordinates ``f_cols`` (those active in some
    frame; a coordinate inactive in every frame, such as BAL's intrinsics when they are known, is
    left out altogether), frame by frame, then the *active* global tangent coordinates ``g_cols``
    (inactive globals are left out likewise). ``c_active`` indexes the estimated coordinates of ``c``. Points enter the solve only if some point component
    is active (``points_solved``); otherwise (calibration) they are constants of the model.
    """

    problem: LeastSquaresProblem

    def __post_init__(self):
        p = self.problem
        self.point = GroupLayout("point", tuple(p.point_blocks), p.point_active)
        self.frame = GroupLayout("frame", tuple(p.frame_blocks), p.frame_active)
        self.glob = GroupLayout("global", tuple(p.global_blocks), p.global_active.reshape(1, -1))
        self.n_points = p.n_points if self.point.dim else 0
        self.n_frames = p.n_frames if self.frame.dim else 0
        self.points_solved = bool(self.n_points and self.point.t_active.any())
        self.g_cols = np.flatnonzero(self.glob.t_active[0])
        f_active = self.frame.t_active[: self.n_frames]
        self.f_cols = np.flatnonzero(f_active.any(axis=0))
        self.pt, self.ft, self.gt = self.point.tdim, int(self.f_cols.size), int(self.g_cols.size)
        self.nfft = self.n_frames * self.ft
        self.n_c = self.nfft + self.gt
        self.c_mask = np.concatenate([f_active[:, self.f_cols].ravel(), np.ones(self.gt, bool)])
        self.c_active = np.flatnonzero(self.c_mask)
        self.n_active = int(self.point.t_active[: self.n_points].sum() + self.c_mask.sum())

    def c_position(self, group: str, item: int, tangent_index: np.ndarray) -> np.ndarray:
        """Positions in ``c`` of tangent coordinates of frame ``item`` or of the globals."""
        if group == "frame":
            return item * self.ft + np.searchsorted(self.f_cols, tangent_index)
        return self.nfft + np.searchsorted(self.g_cols, tangent_index)

    def plus(self, x: Params, delta_points: np.ndarray, delta_c: np.ndarray) -> Params:
        """Move ``x`` by a tangent step: points ``(n_points, pt)``, reduced ``c`` ``(n_c,)``."""
        points = self.point.plus(x.points, delta_points) if self.points_solved else x.points.copy()
        frames = x.frames.copy()
        if self.n_frames:
            delta_f = np.zeros((self.n_frames, self.frame.tdim))
            delta_f[:, self.f_cols] = delta_c[: self.nfft].reshape(self.n_frames, self.ft)
            frames = self.frame.plus(x.frames, delta_f)
        glob = x.globals_.copy()
        if self.gt:
            delta_g = np.zeros(self.glob.tdim)
            delta_g[self.g_cols] = delta_c[self.nfft:]
            glob = self.glob.plus(x.globals_, delta_g)
        return Params(points, frames, glob)

    def state_vector(self, x: Params) -> np.ndarray:
        """The ambient components Ceres holds in its state (blocks not wholly inactive), flat."""
        parts = [x.points[self.point.in_state[: self.n_points]] if self.n_points else np.zeros(0),
                 x.frames[self.frame.in_state[: self.n_frames]] if self.n_frames else np.zeros(0),
                 x.globals_[self.glob.in_state[0]] if self.glob.dim else np.zeros(0)]
        return np.concatenate(parts)
