"""Block-sparse normal equations and their Schur complement (Szeliski & Kang, Appendix B).

The tangent parameter vector is ordered points, then frames, then globals, so

    J^T J = [[V, W^T], [W, U]]       V = blockdiag_i V_i (points, pt x pt each)
                                      W = [W_fp; W_gp]   (frames+globals x points)
                                      U = [[U_ff, U_fg], [U_gf, U_gg]]   (U_ff block diagonal)

Points are eliminated per point with batched ``pt x pt`` inverses; the reduced system
``S = U - W V^-1 W^T`` over frames and globals is formed with sparse products and solved with a dense
Cholesky factorization. Rows of inactive components are removed from the reduced system
(compression); inactive point components keep a zero row and column in ``V_i`` and get a unit
diagonal, so their step is exactly zero.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
import scipy.sparse as sp

from reconstruct.engine.layout import Layout
from reconstruct.engine.loss import correction
from reconstruct.geometry.problem import Evaluation, LeastSquaresProblem, Params


def segment_sums(index: np.ndarray, M: np.ndarray, n: int) -> np.ndarray:
    """Per-item sums of observation-last rows: ``M (m, N)`` -> ``(n, m)``, ``out[i] = sum over k with
    index[k] = i of M[:, k]`` (one ``bincount`` per row: contiguous and fast)."""
    out = np.zeros((n, M.shape[0]))
    for row in range(M.shape[0]):
        out[:, row] = np.bincount(index, weights=M[row], minlength=n)
    return out


@dataclass
class Segments:
    """The grouping of observations by an item index (point, frame or pair) for per-item sums.

    When the index is sorted (observations stored item by item, as tracks usually are) the sums
    are one ``np.add.reduceat`` over all rows, about 3x faster than :func:`segment_sums`.
    """

    index: np.ndarray
    n: int

    def __post_init__(self):
        self.is_sorted = bool(np.all(self.index[1:] >= self.index[:-1]))
        if self.is_sorted:
            counts = np.bincount(self.index, minlength=self.n)
            self.present = np.flatnonzero(counts)              # items with observations
            self.starts = (np.cumsum(counts) - counts)[self.present]

    def sums(self, M: np.ndarray) -> np.ndarray:
        """``M (m, N)`` -> ``(n, m)`` per-item sums, as :func:`segment_sums`."""
        if not self.is_sorted:
            return segment_sums(self.index, M, self.n)
        out = np.zeros((self.n, M.shape[0]))
        if self.present.size:
            out[self.present] = np.add.reduceat(M, self.starts, axis=1).T
        return out


#: ``W`` (frames + globals x points) is held dense, ``(n_points, pt, n_c)``, up to this many entries
#: (80 MB): a turntable with 36 one-angle frames and 55k points needs 7e6. Beyond it (many cameras,
#: as in BAL) the frame part stays a block-sparse BSR matrix.
DENSE_W_MAX_ENTRIES = 10_000_000


@dataclass
class Structure:
    """Index structure shared by every iteration of one solve (depends on the used observations).

    Attributes
    ----------
    used : (N,) bool, observations in the cost (the others get zero weight).
    pair_of_obs : (N,) index of each observation's distinct (frame, point) pair; pairs are sorted by
        frame, ``pair_point``, ``pair_frame`` (n_pairs,) are the point and frame of each pair and
        ``pair_indptr`` (n_frames + 1,) delimits the pairs of each frame.
    dense_w : bool, hold ``W`` dense (default: when it has at most ``DENSE_W_MAX_ENTRIES`` entries).
    """

    layout: Layout
    ipoint: np.ndarray
    iframe: np.ndarray
    used: np.ndarray
    dense_w: bool | None = None
    _buffers: dict = field(default_factory=dict, repr=False)

    def __post_init__(self):
        lay = self.layout
        self.n_used = int(self.used.sum())
        if self.dense_w is None:
            self.dense_w = lay.n_points * lay.n_c * lay.pt <= DENSE_W_MAX_ENTRIES
        if lay.points_solved:
            self.by_point = Segments(self.ipoint, lay.n_points)
        if lay.n_frames:
            self.by_frame = Segments(self.iframe, lay.n_frames)
        if lay.points_solved and lay.n_frames:
            key = self.iframe * lay.n_points + self.ipoint
            uniq, self.pair_of_obs = np.unique(key, return_inverse=True)
            self.pair_point = uniq % lay.n_points
            self.pair_frame = uniq // lay.n_points
            self.pair_indptr = np.searchsorted(self.pair_frame, np.arange(lay.n_frames + 1))
            self.by_pair = Segments(self.pair_of_obs, uniq.size)

    def buffer(self, name: str, shape: tuple, zeros: bool = False) -> np.ndarray:
        """A work array kept for the whole solve (fresh 100-MB arrays every iteration cost page
        faults at a million observations); ``zeros``: a new one starts zeroed, so entries that
        are never written stay zero."""
        buf = self._buffers.get(name)
        if buf is None or buf.shape != shape:
            buf = self._buffers[name] = np.zeros(shape) if zeros else np.empty(shape)
        return buf

    def w_positions(self) -> np.ndarray:
        """Flat positions of the ``W_fp`` entries ``(n_pairs, ft, pt)`` in the dense
        ``(n_points, pt, n_c)`` ``W`` of :func:`dense_w`, computed once."""
        pos = self._buffers.get("w_positions")
        if pos is None:
            lay = self.layout
            row = self.pair_point[:, None, None] * lay.pt + np.arange(lay.pt)[None, None, :]
            col = (self.pair_frame[:, None] * lay.ft + np.arange(lay.ft))[:, :, None]
            pos = self._buffers["w_positions"] = (row * lay.n_c + col).ravel()
        return pos

    def bsr(self, blocks: np.ndarray) -> sp.bsr_matrix:
        """Frames x points block matrix with one ``(ft, pt)`` block per (frame, point) pair."""
        lay = self.layout
        return sp.bsr_matrix((blocks, self.pair_point, self.pair_indptr),
                             shape=(lay.n_frames * lay.ft, lay.n_points * lay.pt))


@dataclass
class Linearization:
    """Whitened, loss-corrected residuals and tangent Jacobians at one iterate, with the normal
    equations' blocks. Per-observation arrays are stored *observation-last* (``(k, ..., N)``) so
    every elementwise product runs over long contiguous rows.

    Attributes
    ----------
    cost : float, ``0.5 sum_used rho(|r_k|^2)``.
    rt : (k, N) corrected residuals (zero for unused observations).
    Jt : (k, pt + ft + gt, N) corrected tangent Jacobian rows w.r.t. the observation's point (A),
        frame (B) and the active globals (C); ``At``, ``Bt``, ``Ct`` are views of it. A work array
        of the :class:`Structure`: the next :func:`linearize` with the same structure overwrites it.
    V : (n_points, pt, pt); g_p : (n_points, pt); U : (n_c, n_c); g_c : (n_c,);
    W_fp : (n_pairs, ft, pt); W_gp : (n_points, gt, pt).
    W_dense : ``W^T`` per point, ``(n_points, pt, n_c)`` (:func:`dense_w`), built on first use.
    """

    cost: float
    rt: np.ndarray
    Jt: np.ndarray
    pt: int
    ft: int
    W_dense: np.ndarray | None = None

    @property
    def At(self) -> np.ndarray:
        return self.Jt[:, : self.pt]

    @property
    def Bt(self) -> np.ndarray:
        return self.Jt[:, self.pt: self.pt + self.ft]

    @property
    def Ct(self) -> np.ndarray:
        return self.Jt[:, self.pt + self.ft:]

    @property
    def diag_points(self) -> np.ndarray:
        return np.diagonal(self.V, axis1=1, axis2=2)

    @property
    def diag_c(self) -> np.ndarray:
        return np.diag(self.U)


def robust_cost(ev: Evaluation, loss: str, loss_scale: float, used: np.ndarray) -> float:
    """``0.5 sum_used rho(|r_k|^2)``; inf when a used residual is not finite."""
    r = ev.residuals if used.all() else ev.residuals[used]
    if not np.isfinite(r).all():
        return float("inf")
    if loss == "none":
        return 0.5 * float(np.einsum("nk,nk->", r, r))
    return float(correction(loss, loss_scale, r)[0].sum())


#: observations per chunk of the per-observation products (keeps einsum's operands in cache; at
#: 250k observations 8192 was measured 20 % faster than 65536)
CHUNK = 8192


def _outer(X: np.ndarray, Y: np.ndarray, out: np.ndarray) -> np.ndarray:
    """``out[a, b, n] = sum_k X[k, a, n] Y[k, b, n]``: ``(k, a, N), (k, b, N) -> (a, b, N)``,
    in chunks of observations."""
    for s in range(0, X.shape[2], CHUNK):
        np.einsum("kan,kbn->abn", X[:, :, s:s + CHUNK], Y[:, :, s:s + CHUNK], out=out[:, :, s:s + CHUNK])
    return out


def _sparse_map_rows(J: np.ndarray, T: np.ndarray, out: np.ndarray) -> None:
    """``out[:, t] = sum_a T[a, t] J[:, a]`` for observation-last ``J (k, dim, N)`` and a sparse map
    ``T (dim, c)`` (identity columns and quaternion plus-Jacobians): a few row operations over
    ``N`` instead of a matrix product."""
    for t in range(T.shape[1]):
        nz = np.flatnonzero(T[:, t])
        if not nz.size:
            out[:, t] = 0.0
            continue
        np.multiply(J[:, nz[0]], T[nz[0], t], out=out[:, t])
        for a in nz[1:]:
            out[:, t] += T[a, t] * J[:, a]


def linearize(problem: LeastSquaresProblem, st: Structure, x: Params, ev: Evaluation,
              loss: str, loss_scale: float) -> Linearization:
    """Map ``ev`` (at ``x``) to tangent space, apply the loss correction and form the normal equations."""
    lay = st.layout
    n, k = ev.residuals.shape
    pt = lay.pt if lay.points_solved else 0
    ft = lay.ft if lay.n_frames else 0
    Jt = st.buffer("Jt", (k, pt + ft + lay.gt, n))
    if pt:
        Jt[:, :pt] = lay.point.to_tangent(ev.J_point, x.points[st.ipoint]).transpose(1, 2, 0)
        if not lay.point.all_active:
            Jt[:, :pt] *= lay.point.t_active.T[:, st.ipoint]
    if ft:
        Jt[:, pt:pt + ft] = lay.frame.to_tangent(ev.J_frame, x.frames[st.iframe]).transpose(1, 2, 0)
    if lay.gt:
        T = lay.glob.global_tangent_map(x.globals_, lay.g_cols)           # (global_dim, gt)
        _sparse_map_rows(ev.J_global.transpose(1, 2, 0), T, Jt[:, pt + ft:])
    rt = np.ascontiguousarray(ev.residuals.T)
    if loss == "none":
        used_r = rt if st.n_used == n else rt[:, st.used]
        cost = 0.5 * float(np.einsum("kn,kn->", used_r, used_r))
    else:
        terms, _ = correction(loss, loss_scale, ev.residuals)
        cost = float(terms[st.used].sum())
    if loss != "none" or st.n_used < n:
        weight = correction(loss, loss_scale, ev.residuals)[1] * st.used
        Jt *= weight
        rt *= weight
    lin = Linearization(cost, rt, Jt, pt, ft)
    _normal_equations(lin, st)
    return lin


def _normal_equations(lin: Linearization, st: Structure) -> None:
    lay = st.layout
    Jt, rt = lin.Jt, lin.rt
    pt, ft, gt, nf, n_p = lin.pt, lin.ft, lay.gt, lay.n_frames, lay.n_points
    nfft = lay.nfft
    n = rt.shape[1]
    U = np.zeros((lay.n_c, lay.n_c))
    g_c = np.zeros(lay.n_c)
    g = np.einsum("kan,kn->an", Jt, rt)                                     # J^T r rows, (pt+ft+gt, N)
    if pt:
        P = _outer(Jt, lin.At, st.buffer("P", (Jt.shape[1], pt, n)))       # [A^T A; B^T A; C^T A]
        lin.V = st.by_point.sums(P[:pt].reshape(pt * pt, n)).reshape(n_p, pt, pt)
        lin.W_gp = st.by_point.sums(P[pt + ft:].reshape(gt * pt, n)).reshape(n_p, gt, pt)
        lin.g_p = st.by_point.sums(g[:pt])
        if ft:
            lin.W_fp = st.by_pair.sums(P[pt:pt + ft].reshape(ft * pt, n)).reshape(-1, ft, pt)
    if ft:
        Q = _outer(Jt[:, pt:], lin.Bt, st.buffer("Q", (ft + gt, ft, n)))    # [B^T B; C^T B]
        U_ff = st.by_frame.sums(Q[:ft].reshape(ft * ft, n)).reshape(nf, ft, ft)
        rows = (np.arange(nf)[:, None, None] * ft + np.arange(ft)[None, :, None]).repeat(ft, 2)
        cols = (np.arange(nf)[:, None, None] * ft + np.arange(ft)[None, None, :]).repeat(ft, 1)
        U[rows.ravel(), cols.ravel()] = U_ff.ravel()
        g_c[:nfft] = st.by_frame.sums(g[pt:pt + ft]).ravel()
        U_gf = st.by_frame.sums(Q[ft:].reshape(gt * ft, n)).reshape(nf, gt, ft)
        U_fg = U_gf.transpose(0, 2, 1).reshape(nfft, gt)
        U[:nfft, nfft:] = U_fg
        U[nfft:, :nfft] = U_fg.T
    Ct = lin.Ct
    U[nfft:, nfft:] = sum(Ct[kk] @ Ct[kk].T for kk in range(Ct.shape[0]))
    g_c[nfft:] = g[pt + ft:].sum(axis=1)
    lin.U, lin.g_c = U, g_c


def jacobi_scale(lin: Linearization, layout: Layout) -> tuple[np.ndarray, np.ndarray]:
    """Ceres' Jacobi column scaling ``1 / (1 + |J_i|)`` for points ``(n_points, pt)`` and ``c``."""
    dp = lin.diag_points if layout.points_solved else np.zeros((0, layout.pt))
    return 1.0 / (1.0 + np.sqrt(dp)), 1.0 / (1.0 + np.sqrt(lin.diag_c))


def damping(lin: Linearization, layout: Layout, scale_p, scale_c, min_diag: float, max_diag: float):
    """Ceres' LM diagonal ``D`` in unscaled coordinates: ``clamp(s^2 diag(J^T J)) / s^2``."""
    dp = lin.diag_points if layout.points_solved else np.zeros((0, layout.pt))
    return (np.clip(scale_p ** 2 * dp, min_diag, max_diag) / scale_p ** 2,
            np.clip(scale_c ** 2 * lin.diag_c, min_diag, max_diag) / scale_c ** 2)


@dataclass
class Step:
    """A solved LM step in tangent coordinates, with the model's predicted cost decrease."""

    points: np.ndarray
    c: np.ndarray
    model_cost_change: float


def dense_w(lin: Linearization, st: Structure) -> np.ndarray:
    """``W^T`` per point as a dense ``(n_points, pt, n_c)`` array (frames' columns first, then the
    globals'): ``W[i] = W_i^T``, so the reduced system's products are single matrix products over
    ``(n_points * pt, n_c)`` without a transposing copy. A work array of the :class:`Structure`,
    overwritten by the next call."""
    lay = st.layout
    # zeroed once: every call writes the same entries (the (frame, point) pairs and the globals)
    W = st.buffer("W", (lay.n_points, lay.pt, lay.n_c), zeros=True)
    if lay.n_frames:
        W.reshape(-1)[st.w_positions()] = lin.W_fp.ravel()
    W[:, :, lay.nfft:] = lin.W_gp.transpose(0, 2, 1)
    return W


def _reduced_system(lin: Linearization, st: Structure, V_inv: np.ndarray, S: np.ndarray):
    """Subtract ``W V^-1 W^T`` from ``S`` in place; return ``W V^-1 g_p`` ``(n_c,)`` and a function
    ``delta_c -> W^T delta_c`` ``(n_points, pt)`` for the back-substitution."""
    lay = st.layout
    nfft, n_c, n_p = lay.nfft, lay.n_c, lay.n_points
    if st.dense_w:
        if lin.W_dense is None:                 # once per linearization, reused by rejected steps
            lin.W_dense = dense_w(lin, st)
        W = lin.W_dense                                                    # (n_p, pt, n_c)
        T = np.matmul(V_inv.transpose(0, 2, 1), W).reshape(-1, n_c)       # rows of (W V^-1)^T
        S -= T.T @ W.reshape(-1, n_c)
        return T.T @ lin.g_p.ravel(), lambda delta_c: W @ delta_c
    extra = np.zeros(n_c)
    Tg = np.matmul(lin.W_gp, V_inv)                                        # (n_p, gt, pt)
    S[nfft:, nfft:] -= np.tensordot(Tg, lin.W_gp, axes=([0, 2], [0, 2]))
    extra[nfft:] = np.tensordot(Tg, lin.g_p, axes=([0, 2], [0, 1]))
    W_bsr = None
    if lay.n_frames:
        W_bsr = st.bsr(lin.W_fp)
        T_bsr = st.bsr(np.matmul(lin.W_fp, V_inv[st.pair_point]))
        S[:nfft, :nfft] -= (T_bsr @ W_bsr.T).toarray()
        S_fg = T_bsr @ lin.W_gp.transpose(0, 2, 1).reshape(n_p * lay.pt, lay.gt)
        S[:nfft, nfft:] -= S_fg
        S[nfft:, :nfft] -= S_fg.T
        extra[:nfft] = T_bsr @ lin.g_p.ravel()

    def w_transpose_dot(delta_c):
        out = np.tensordot(lin.W_gp, delta_c[nfft:], axes=([1], [0]))
        if W_bsr is not None:
            out += (W_bsr.T @ delta_c[:nfft]).reshape(n_p, lay.pt)
        return out
    return extra, w_transpose_dot


def solve_step(lin: Linearization, st: Structure, D_p: np.ndarray, D_c: np.ndarray,
               mu: float) -> Step | None:
    """Solve ``(J^T J + D / mu) delta = -J^T r`` by eliminating the points.

    Returns None when the reduced system is not positive definite or the step is not finite.
    """
    lay = st.layout
    nfft = lay.nfft
    V_inv = None
    if lay.points_solved:
        Vd = lin.V.copy()
        diag = np.diagonal(Vd, axis1=1, axis2=2).copy()
        diag += D_p / mu
        diag[~lay.point.t_active] = 1.0            # decoupled inactive components: zero step
        idx = np.arange(lay.pt)
        Vd[:, idx, idx] = diag
        V_inv = np.linalg.inv(Vd)
    S = lin.U.copy()
    S[np.diag_indices_from(S)] += D_c / mu
    extra, w_transpose_dot = (_reduced_system(lin, st, V_inv, S) if lay.points_solved
                              else (np.zeros(lay.n_c), None))
    rhs = -lin.g_c + extra
    act = lay.c_active
    delta_c = np.zeros(lay.n_c)
    if act.size:
        try:
            factor = scipy.linalg.cho_factor(S[np.ix_(act, act)], check_finite=True)
        except (np.linalg.LinAlgError, ValueError):
            return None
        delta_c[act] = scipy.linalg.cho_solve(factor, rhs[act])
    delta_p = np.zeros((lay.n_points, lay.pt))
    if lay.points_solved:
        back = lin.g_p + w_transpose_dot(delta_c)
        delta_p = -np.matmul(V_inv, back[:, :, None])[:, :, 0] * lay.point.t_active
    if not (np.all(np.isfinite(delta_c)) and np.all(np.isfinite(delta_p))):
        return None
    Jd = model_change_rows(lin, st, delta_p, delta_c)
    return Step(delta_p, delta_c, float(-np.sum(Jd * (lin.rt + 0.5 * Jd))))


def model_change_rows(lin: Linearization, st: Structure, delta_p: np.ndarray,
                      delta_c: np.ndarray) -> np.ndarray:
    """``J delta`` per observation, observation-last ``(k, N)``."""
    lay = st.layout
    parts = []
    if lin.pt:
        parts.append(delta_p.T[:, st.ipoint])                                      # (pt, N)
    if lin.ft:
        parts.append(delta_c[: lay.nfft].reshape(lay.n_frames, lay.ft).T[:, st.iframe])  # (ft, N)
    if lay.gt:
        parts.append(np.broadcast_to(delta_c[lay.nfft:, None], (lay.gt, st.ipoint.shape[0])))
    return np.einsum("kan,an->kn", lin.Jt, np.concatenate(parts, axis=0))


def gradient(lin: Linearization, layout: Layout) -> tuple[np.ndarray, np.ndarray]:
    """Tangent gradient ``J^T r`` of the estimated coordinates: points ``(n_points, pt)`` and
    reduced ``(n_c,)`` (inactive frame coordinates, whose Jacobian columns are kept, zeroed)."""
    gp = lin.g_p if layout.points_solved else np.zeros((layout.n_points, layout.pt))
    return gp, lin.g_c * layout.c_mask


def covariance_blocks(lin: Linearization, st: Structure):
    """Inverse of the undamped ``J^T J`` by the same elimination.

    Returns
    -------
    C_c : (n_active_c, n_active_c) covariance of the active frame and global coordinates.
    C_points : (n_points, pt, pt) marginal covariance of each point (None without points).
    Raises ``np.linalg.LinAlgError`` when the normal equations are singular.
    """
    lay = st.layout
    V_inv = None
    if lay.points_solved:
        Vd = lin.V.copy()
        inactive = ~lay.point.t_active
        pi, ci = np.nonzero(inactive)
        Vd[pi, ci, ci] = 1.0
        if np.any(np.linalg.eigvalsh(Vd)[:, 0] <= 1e-12 * np.maximum(1.0, np.abs(Vd).max(axis=(1, 2)))):
            # A point whose own block is singular is not determined by its observations.
            raise np.linalg.LinAlgError("a point's normal-equation block is singular")
        V_inv = np.linalg.inv(Vd)
        V_inv[pi, ci, :] = 0.0
        V_inv[pi, :, ci] = 0.0
    S = lin.U.copy()
    if lay.points_solved:
        _reduced_system(lin, st, V_inv, S)
    act = lay.c_active
    C_c = np.zeros((0, 0))
    if act.size:
        factor = scipy.linalg.cho_factor(S[np.ix_(act, act)])
        C_c = scipy.linalg.cho_solve(factor, np.eye(act.size))
    if not lay.points_solved:
        return C_c, None
    W = lin.W_dense if lin.W_dense is not None else dense_w(lin, st)       # built by the reduction
    Q = np.matmul(V_inv, W)[:, :, act]                                     # V^-1 W^T, (n_p, pt, n_act)
    C_points = V_inv + np.einsum("pia,ab,pjb->pij", Q, C_c, Q, optimize=True)
    return C_c, C_points
