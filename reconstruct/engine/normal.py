"""Block-sparse normal equations and their Schur complement (Szeliski & Kang, Appendix B).

The tangent parameter vector is ordered points, then frames, then globals, so

    J^T J = [[V, W^T], [W, U]]       V = blockdiag_i V_i (points, pt x pt each)
                                      W = [W_fp; W_gp]   (frames+globals x points)
                                      U = [[U_ff, U_fg], [U_gf, U_gg]]   (U_ff block diagonal)

Points are eliminated per point with batched ``pt x pt`` inverses; the reduced system
``S = U - W V^-1 W^T`` over frames and globals is formed with dense products (``W`` dense, or per
chunk of points over the frames they see) or block-sparse ones, and solved by one of the solvers of
:mod:`reconstruct.engine.linear` (dense or sparse Cholesky, or conjugate gradients on ``S``'s
products without forming it). Rows of inactive components are removed from the reduced system
(compression); inactive point components keep a zero row and column in ``V_i`` and get a unit
diagonal, so their step is exactly zero.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
import scipy.sparse as sp

from reconstruct.engine.layout import Layout
from reconstruct.engine.linear import block_inverses, pcg, solve_dense, solve_sparse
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
    are one ``np.add.reduceat`` over all rows, about 3x faster than :func:`segment_sums`; when it
    is a permutation (each (frame, point) pair observed once, the usual case) they are one gather.
    """

    index: np.ndarray
    n: int

    def __post_init__(self):
        self.is_sorted = bool(np.all(self.index[1:] >= self.index[:-1]))
        counts = np.bincount(self.index, minlength=self.n)
        self.order = None
        if not self.is_sorted and self.index.size == self.n and np.all(counts == 1):
            self.order = np.argsort(self.index)                # item i is observation order[i]
        if self.is_sorted:
            self.present = np.flatnonzero(counts)              # items with observations
            self.starts = (np.cumsum(counts) - counts)[self.present]

    @property
    def chunkable(self) -> bool:
        """Whether :meth:`add_sums` can take the observations a run at a time."""
        return self.is_sorted or self.order is not None

    def add_sums(self, M: np.ndarray, start: int, out: np.ndarray) -> None:
        """Add the per-item sums of observations ``start ..`` (``M (m, n_run)``) into ``out (n, m)``;
        :attr:`chunkable` only. One run over all observations gives exactly :meth:`sums`."""
        idx = self.index[start:start + M.shape[1]]
        if self.order is not None:
            out[idx] = M.T
            return
        if idx.size:
            first = np.flatnonzero(np.r_[True, idx[1:] != idx[:-1]])
            out[idx[first]] += np.add.reduceat(M, first, axis=1).T

    def sums(self, M: np.ndarray) -> np.ndarray:
        """``M (m, N)`` -> ``(n, m)`` per-item sums, as :func:`segment_sums`."""
        if self.order is not None:
            return M[:, self.order].T
        if not self.is_sorted:
            return segment_sums(self.index, M, self.n)
        out = np.zeros((self.n, M.shape[0]))
        if self.present.size:
            out[self.present] = np.add.reduceat(M, self.starts, axis=1).T
        return out


#: ``W`` (frames + globals x points) is held dense, ``(n_points, pt, n_c)``, up to this many entries
#: (80 MB): a turntable with 36 one-angle frames and 55k points needs 7e6. Beyond it (many cameras,
#: as in BAL) ``W V^-1 W^T`` is summed over chunks of points (:class:`PointChunk`), or, where the
#: points of a chunk share few frames, formed as a block-sparse BSR product.
DENSE_W_MAX_ENTRIES = 10_000_000
#: a chunk's dense ``W^T`` ``(points, pt, columns)`` has about this many entries at most (16 MB)
CHUNK_W_MAX_ENTRIES = 2_000_000
#: chunks are used when their dense products take at most this many times the multiply-adds of
#: the per-point products ``W_i V_i^-1 W_i^T`` over each point's own frames
CHUNK_WASTE_MAX = 3.0
W_FORMS = ("dense", "chunks", "bsr")


@dataclass
class PointChunk:
    """Points whose ``W_i V_i^-1 W_i^T`` are summed by one dense product over the frames they see.

    Attributes
    ----------
    points : (n,) the chunk's points; pairs : (m,) their (frame, point) pairs (``Structure``'s index).
    local_point, local_frame : (m,) each pair's point in ``points`` and frame in ``frames``.
    frames : (f,) the frames the chunk's points are seen in, sorted.
    cols : (f ft + gt,) positions in ``c`` of the chunk's columns: those frames', then the globals'.
    """

    points: np.ndarray
    pairs: np.ndarray
    local_point: np.ndarray
    local_frame: np.ndarray
    frames: np.ndarray
    cols: np.ndarray


def point_chunks(pair_point: np.ndarray, pair_frame: np.ndarray, layout: Layout) -> tuple[list, float]:
    """Chunks of points that see mostly the same frames, and the waste of their dense products.

    Points are ordered by the first frame they are seen in and cut where that frame moves by a
    quarter of the median track length (frames per point), and into pieces of at most
    ``CHUNK_W_MAX_ENTRIES`` dense entries. Every point seen in every frame (pycolmap's synthetic
    data): one chunk per ``CHUNK_W_MAX_ENTRIES``; a turntable sequence: chunks along the sequence.

    Returns
    -------
    chunks : list of PointChunk
    waste : float, multiply-adds of the chunks' products over those of the per-point products.
    """
    lay = layout
    ft, pt, gt = lay.ft, lay.pt, lay.gt
    track = np.bincount(pair_point, minlength=lay.n_points)
    seen, first_pair = np.unique(pair_point, return_index=True)       # pairs are sorted by frame
    first = pair_frame[first_pair]
    span = max(1, int(np.median(track[seen])) // 4)
    order = np.lexsort((seen, first))
    points, key = seen[order], first[order] // span
    width = (int(np.median(track[seen])) + span) * ft + gt
    max_points = max(1, CHUNK_W_MAX_ENTRIES // (pt * max(width, 1)))
    group_start = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    position = np.arange(points.size) - np.repeat(group_start, np.diff(np.r_[group_start, points.size]))
    label = np.cumsum(np.r_[True, (key[1:] != key[:-1]) | (position[1:] % max_points == 0)]) - 1
    chunk_of_point = np.full(lay.n_points, -1)
    chunk_of_point[points] = label
    chunk_of_pair = chunk_of_point[pair_point]
    pair_order = np.argsort(chunk_of_pair, kind="stable")
    n_chunks = int(label[-1]) + 1 if label.size else 0
    pair_bounds = np.searchsorted(chunk_of_pair[pair_order], np.arange(n_chunks + 1))
    point_bounds = np.searchsorted(label, np.arange(n_chunks + 1))
    local = np.zeros(lay.n_points, np.int64)
    chunks, dense_cost = [], 0.0
    for c in range(n_chunks):
        pts = points[point_bounds[c]:point_bounds[c + 1]]
        pairs = pair_order[pair_bounds[c]:pair_bounds[c + 1]]
        frames, local_frame = np.unique(pair_frame[pairs], return_inverse=True)
        local[pts] = np.arange(pts.size)
        cols = np.concatenate([(frames[:, None] * ft + np.arange(ft)).ravel(), lay.nfft + np.arange(gt)])
        chunks.append(PointChunk(pts, pairs, local[pair_point[pairs]], local_frame.ravel(), frames, cols))
        dense_cost += pts.size * float(cols.size) ** 2
    exact_cost = float(np.sum((track[seen] * ft + gt).astype(float) ** 2))
    return chunks, dense_cost / max(exact_cost, 1.0)


@dataclass
class Structure:
    """Index structure shared by every iteration of one solve (depends on the used observations).

    Attributes
    ----------
    used : (N,) bool, observations in the cost (the others get zero weight).
    linear_solver : {"dense_schur", "sparse_schur", "iterative_schur"}, how the reduced system is
        solved (:mod:`reconstruct.engine.linear`).
    w_form : {"dense", "chunks", "bsr"}, how ``W V^-1 W^T`` is formed (default: ``dense`` for a
        dense solve when ``W`` has at most ``DENSE_W_MAX_ENTRIES`` entries, else ``chunks`` when
        their waste is at most ``CHUNK_WASTE_MAX``, else ``bsr``; the iterative solver forms none).
    pair_of_obs : (N,) index of each observation's distinct (frame, point) pair; pairs are sorted by
        frame, ``pair_point``, ``pair_frame`` (n_pairs,) are the point and frame of each pair and
        ``pair_indptr`` (n_frames + 1,) delimits the pairs of each frame.
    chunks : list of PointChunk (``w_form == "chunks"``).
    iterative_tolerance, max_linear_iterations : the conjugate gradients' stopping rule
        (``iterative_schur``): relative residual, iterations.
    """

    layout: Layout
    ipoint: np.ndarray
    iframe: np.ndarray
    used: np.ndarray
    linear_solver: str = "dense_schur"
    w_form: str | None = None
    iterative_tolerance: float = 1e-10
    max_linear_iterations: int = 500
    _buffers: dict = field(default_factory=dict, repr=False)

    def __post_init__(self):
        lay = self.layout
        self.n_used = int(self.used.sum())
        self.linear_iterations = []                # conjugate-gradient iterations per iterative solve
        if lay.points_solved:
            self.by_point = Segments(self.ipoint, lay.n_points)
        if lay.n_frames:
            self.by_frame = Segments(self.iframe, lay.n_frames)
            self.frame_order = (np.arange(self.iframe.size) if self.by_frame.is_sorted
                                else np.argsort(self.iframe, kind="stable"))
            self.frame_bounds = np.searchsorted(self.iframe[self.frame_order], np.arange(lay.n_frames + 1))
        with_pairs = lay.points_solved and lay.n_frames
        if with_pairs:
            key = self.iframe * lay.n_points + self.ipoint
            uniq, self.pair_of_obs = np.unique(key, return_inverse=True)
            self.pair_point = uniq % lay.n_points
            self.pair_frame = uniq // lay.n_points
            self.pair_indptr = np.searchsorted(self.pair_frame, np.arange(lay.n_frames + 1))
            self.by_pair = Segments(self.pair_of_obs, uniq.size)
        if self.w_form is None:
            if (self.linear_solver == "dense_schur"
                    and lay.n_points * lay.n_c * lay.pt <= DENSE_W_MAX_ENTRIES) or not with_pairs:
                self.w_form = "dense"
            elif self.linear_solver == "iterative_schur":
                self.w_form = "bsr"
            else:
                self.chunks, waste = point_chunks(self.pair_point, self.pair_frame, lay)
                self.w_form = "chunks" if waste <= CHUNK_WASTE_MAX else "bsr"
        elif self.w_form == "chunks":
            self.chunks, _ = point_chunks(self.pair_point, self.pair_frame, lay)
        if self.w_form == "dense" and self.linear_solver != "dense_schur":
            self.w_form = "bsr" if with_pairs else "dense"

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
    V : (n_points, pt, pt); g_p : (n_points, pt); g_c : (n_c,);
    U_ff : (n_frames, ft, ft) the diagonal blocks of ``U``'s frame part; U_fg : (n_frames ft, gt);
    U_gg : (gt, gt); ``U`` (n_c, n_c) is them assembled dense (on first use).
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
        return np.concatenate([np.diagonal(self.U_ff, axis1=1, axis2=2).ravel(), np.diag(self.U_gg)])

    @property
    def U(self) -> np.ndarray:
        """``U`` dense ``(n_c, n_c)``, assembled once from its blocks."""
        if getattr(self, "_U", None) is None:
            nf, ft = self.U_ff.shape[:2]
            nfft = nf * ft
            U = np.zeros((nfft + self.U_gg.shape[0],) * 2)
            rows = (np.arange(nf)[:, None, None] * ft + np.arange(ft)[None, :, None]).repeat(ft, 2)
            U[rows.ravel(), rows.transpose(0, 2, 1).ravel()] = self.U_ff.ravel()
            U[:nfft, nfft:] = self.U_fg
            U[nfft:, :nfft] = self.U_fg.T
            U[nfft:, nfft:] = self.U_gg
            self._U = U
        return self._U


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
        J_frame = lay.frame.to_tangent(ev.J_frame, x.frames[st.iframe])
        if ft < lay.frame.tdim:                       # coordinates inactive in every frame: dropped
            J_frame = J_frame[:, :, lay.f_cols]
        Jt[:, pt:pt + ft] = J_frame.transpose(1, 2, 0)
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
    lin.U_ff = np.zeros((nf, ft, ft))
    lin.U_fg = np.zeros((nfft, gt))
    g_c = np.zeros(lay.n_c)
    g = np.einsum("kan,kn->an", Jt, rt)                                     # J^T r rows, (pt+ft+gt, N)
    if pt:
        lin.V, lin.W_gp, W_fp = _point_products(lin, st)
        lin.g_p = st.by_point.sums(g[:pt])
        if ft:
            lin.W_fp = W_fp
    if ft:
        G = _frame_products(Jt[:, pt:], ft, st)                              # [B^T B; C^T B]
        lin.U_ff = G[:, :ft]
        g_c[:nfft] = st.by_frame.sums(g[pt:pt + ft]).ravel()
        lin.U_fg = G[:, ft:].transpose(0, 2, 1).reshape(nfft, gt)
    Ct = lin.Ct
    lin.U_gg = np.zeros((gt, gt)) + sum(Ct[kk] @ Ct[kk].T for kk in range(Ct.shape[0]))
    g_c[nfft:] = g[pt + ft:].sum(axis=1)
    lin.g_c = g_c


#: observations per run of :func:`_point_products` (a problem up to this size is one run)
POINT_RUN = 65536


def _point_products(lin: Linearization, st: Structure):
    """``V`` ``(n_points, pt, pt)``, ``W_gp`` ``(n_points, gt, pt)`` and ``W_fp`` ``(n_pairs, ft, pt)``:
    the products ``[A^T A; B^T A; C^T A]`` per observation summed per point and pair. When both
    groupings allow it (:attr:`Segments.chunkable`) the products are formed and summed
    ``POINT_RUN`` observations at a time (no ``(pt + ft + gt, pt, N)`` array: 216 MB at a million
    BAL observations)."""
    lay = st.layout
    Jt, pt, ft, gt = lin.Jt, lin.pt, lin.ft, lay.gt
    rows, n = Jt.shape[1], Jt.shape[2]
    groups = [(st.by_point, slice(0, pt), lay.n_points), (st.by_point, slice(pt + ft, rows), lay.n_points)]
    if ft:
        groups.append((st.by_pair, slice(pt, pt + ft), st.pair_point.size))
    if all(seg.chunkable for seg, _, _ in groups):
        run = min(n, POINT_RUN)
        buf = st.buffer("P", (rows, pt, run))
        sums = [np.zeros((count, (sl.stop - sl.start) * pt)) for _, sl, count in groups]
        for s in range(0, n, run):
            e = min(n, s + run)
            P = _outer(Jt[:, :, s:e], lin.At[:, :, s:e], buf[:, :, :e - s])
            for (seg, sl, _), out in zip(groups, sums):
                seg.add_sums(P[sl].reshape(-1, e - s), s, out)
    else:
        P = _outer(Jt, lin.At, st.buffer("P", (rows, pt, n)))
        sums = [seg.sums(P[sl].reshape(-1, n)) for seg, sl, _ in groups]
    V = sums[0].reshape(lay.n_points, pt, pt)
    W_gp = sums[1].reshape(lay.n_points, gt, pt)
    W_fp = sums[2].reshape(st.pair_point.size, ft, pt) if ft else None
    return V, W_gp, W_fp


def _frame_products(JB: np.ndarray, ft: int, st: Structure) -> np.ndarray:
    """``sum_k [B; C]_k^T B_k`` per frame, ``(n_frames, ft + gt, ft)``, from the frame and global
    Jacobian rows ``JB (k, ft + gt, N)``: one matrix product over each frame's observations (no
    per-observation ``(ft + gt) x ft`` products held: 288 MB at a million BAL observations)."""
    nf = st.layout.n_frames
    out = np.zeros((nf, JB.shape[1], ft))
    for f in range(nf):
        a, b = st.frame_bounds[f], st.frame_bounds[f + 1]
        if a == b:
            continue
        obs = slice(a, b) if st.by_frame.is_sorted else st.frame_order[a:b]
        M = JB[:, :, obs].transpose(1, 0, 2).reshape(JB.shape[1], -1)        # (ft + gt, k n_f)
        out[f] = M @ M[:ft].T
    return out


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


def _chunk_products(lin: Linearization, st: Structure, V_inv: np.ndarray):
    """Per :class:`PointChunk`: ``(cols, W V^-1 W^T, W V^-1 g_p)`` over the chunk's points, restricted
    to its columns ``cols`` of ``c``; one dense product per chunk (each point's contribution to the
    reduced system is dense over the frames it is seen in)."""
    lay = st.layout
    pt, ft, gt = lay.pt, lay.ft, lay.gt
    comp = np.arange(pt)[None, :, None]
    for ch in st.chunks:
        n_loc = ch.cols.size
        W = np.zeros((ch.points.size, pt, n_loc))                           # W^T per point, local columns
        W[ch.local_point[:, None, None], comp, (ch.local_frame * ft)[:, None, None] + np.arange(ft)] = \
            lin.W_fp[ch.pairs].transpose(0, 2, 1)
        if gt:
            W[:, :, n_loc - gt:] = lin.W_gp[ch.points].transpose(0, 2, 1)
        T = np.matmul(V_inv[ch.points].transpose(0, 2, 1), W).reshape(-1, n_loc)
        yield ch.cols, T.T @ W.reshape(-1, n_loc), T.T @ lin.g_p[ch.points].ravel()


def _w_products(lin: Linearization, st: Structure):
    """``(delta_c -> W^T delta_c (n_points, pt), y (n_points, pt) -> W y (n_c,))`` with ``W``'s frame
    part a BSR matrix (one ``(ft, pt)`` block per (frame, point) pair)."""
    lay = st.layout
    nfft, n_p = lay.nfft, lay.n_points
    W_bsr = st.bsr(lin.W_fp) if lay.n_frames else None

    def w_transpose_dot(delta_c):
        out = np.tensordot(lin.W_gp, delta_c[nfft:], axes=([1], [0]))
        if W_bsr is not None:
            out += (W_bsr.T @ delta_c[:nfft]).reshape(n_p, lay.pt)
        return out

    def w_dot(y):
        out = np.zeros(lay.n_c)
        out[nfft:] = np.tensordot(lin.W_gp, y, axes=([0, 2], [0, 1]))
        if W_bsr is not None:
            out[:nfft] = W_bsr @ y.ravel()
        return out
    return w_transpose_dot, w_dot


def _reduced_system(lin: Linearization, st: Structure, V_inv: np.ndarray, S: np.ndarray):
    """Subtract ``W V^-1 W^T`` from the dense ``S`` in place; return ``W V^-1 g_p`` ``(n_c,)`` and a
    function ``delta_c -> W^T delta_c`` ``(n_points, pt)`` for the back-substitution."""
    lay = st.layout
    nfft, n_c, n_p = lay.nfft, lay.n_c, lay.n_points
    if st.w_form == "dense":
        if lin.W_dense is None:                 # once per linearization, reused by rejected steps
            lin.W_dense = dense_w(lin, st)
        W = lin.W_dense                                                    # (n_p, pt, n_c)
        T = np.matmul(V_inv.transpose(0, 2, 1), W).reshape(-1, n_c)       # rows of (W V^-1)^T
        S -= T.T @ W.reshape(-1, n_c)
        return T.T @ lin.g_p.ravel(), lambda delta_c: W @ delta_c
    w_transpose_dot, _ = _w_products(lin, st)
    extra = np.zeros(n_c)
    if st.w_form == "chunks":
        for cols, block, e in _chunk_products(lin, st, V_inv):
            S[np.ix_(cols, cols)] -= block
            extra[cols] += e
        return extra, w_transpose_dot
    S_fg, S_ff, extra = _bsr_products(lin, st, V_inv)
    S[:nfft, :nfft] -= S_ff.toarray()
    S[:nfft, nfft:] -= S_fg
    S[nfft:, :nfft] -= S_fg.T
    S[nfft:, nfft:] -= _globals_product(lin, V_inv)
    return extra, w_transpose_dot


def _globals_product(lin: Linearization, V_inv: np.ndarray) -> np.ndarray:
    """``W_gp V^-1 W_gp^T`` ``(gt, gt)``."""
    return np.tensordot(np.matmul(lin.W_gp, V_inv), lin.W_gp, axes=([0, 2], [0, 2]))


def _bsr_products(lin: Linearization, st: Structure, V_inv: np.ndarray):
    """``W_fp V^-1 W_gp^T`` dense ``(nfft, gt)``, ``W_fp V^-1 W_fp^T`` sparse and ``W V^-1 g_p`` by
    block-sparse products (for points that share few frames)."""
    lay = st.layout
    nfft, n_p = lay.nfft, lay.n_points
    extra = np.zeros(lay.n_c)
    extra[nfft:] = np.tensordot(np.matmul(lin.W_gp, V_inv), lin.g_p, axes=([0, 2], [0, 1]))
    if not lay.n_frames:
        return np.zeros((0, lay.gt)), sp.csr_matrix((0, 0)), extra
    W_bsr = st.bsr(lin.W_fp)
    T_bsr = st.bsr(np.matmul(lin.W_fp, V_inv[st.pair_point]))
    S_fg = T_bsr @ lin.W_gp.transpose(0, 2, 1).reshape(n_p * lay.pt, lay.gt)
    extra[:nfft] = T_bsr @ lin.g_p.ravel()
    return S_fg, (T_bsr @ W_bsr.T).tocsr(), extra


def _sparse_reduced_system(lin: Linearization, st: Structure, V_inv: np.ndarray | None, damp: np.ndarray):
    """``S = U + diag(damp) - W V^-1 W^T`` as a sparse matrix, with ``W V^-1 g_p`` and the
    back-substitution's ``delta_c -> W^T delta_c`` (as :func:`_reduced_system`)."""
    lay = st.layout
    nf, ft, gt, nfft, n_c = lay.n_frames, lay.ft, lay.gt, lay.nfft, lay.n_c
    rows_ff = (np.arange(nf)[:, None, None] * ft + np.arange(ft)[None, :, None]).repeat(ft, 2)
    fg_rows, fg_cols = np.repeat(np.arange(nfft), gt), np.tile(nfft + np.arange(gt), nfft)
    g_rows, g_cols = np.repeat(nfft + np.arange(gt), gt), np.tile(nfft + np.arange(gt), gt)
    rows = [rows_ff.ravel(), fg_rows, fg_cols, g_rows, np.arange(n_c)]
    cols = [rows_ff.transpose(0, 2, 1).ravel(), fg_cols, fg_rows, g_cols, np.arange(n_c)]
    vals = [lin.U_ff.ravel(), lin.U_fg.ravel(), lin.U_fg.ravel(), lin.U_gg.ravel(), damp]
    extra, w_transpose_dot = np.zeros(n_c), None
    if V_inv is not None and st.w_form == "dense":              # no frames: S is the globals' block
        S = np.zeros((n_c, n_c))
        extra, w_transpose_dot = _reduced_system(lin, st, V_inv, S)
        r, c = np.nonzero(np.ones((n_c, n_c), bool))
        rows, cols, vals = rows + [r], cols + [c], vals + [S.ravel()]
    elif V_inv is not None:
        w_transpose_dot, _ = _w_products(lin, st)
        if st.w_form == "chunks":
            for cc, block, e in _chunk_products(lin, st, V_inv):
                rows.append(np.repeat(cc, cc.size))
                cols.append(np.tile(cc, cc.size))
                vals.append(-block.ravel())
                extra[cc] += e
        else:
            S_fg, S_ff, extra = _bsr_products(lin, st, V_inv)
            S_ff = S_ff.tocoo()
            rows += [S_ff.row, fg_rows, fg_cols, g_rows]
            cols += [S_ff.col, fg_cols, fg_rows, g_cols]
            vals += [-S_ff.data, -S_fg.ravel(), -S_fg.ravel(), -_globals_product(lin, V_inv).ravel()]
    S = sp.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(n_c, n_c)).tocsc()
    return S, extra, w_transpose_dot


def _frame_blocks(lin: Linearization, st: Structure, V_inv: np.ndarray) -> np.ndarray:
    """``W_f V^-1 W_f^T`` per frame ``(n_frames, ft, ft)``: the frame blocks of ``W V^-1 W^T``
    (pairs are sorted by frame; summed in runs of ``CHUNK`` pairs)."""
    lay = st.layout
    out = np.zeros((lay.n_frames, lay.ft, lay.ft))
    for a in range(0, st.pair_frame.size, CHUNK):
        W = lin.W_fp[a:a + CHUNK]
        C = np.matmul(np.matmul(W, V_inv[st.pair_point[a:a + CHUNK]]), W.transpose(0, 2, 1))
        frames, starts = np.unique(st.pair_frame[a:a + CHUNK], return_index=True)
        out[frames] += np.add.reduceat(C, starts, axis=0)
    return out


def _iterative_delta_c(lin: Linearization, st: Structure, V_inv: np.ndarray | None, damp: np.ndarray,
                       rhs: np.ndarray):
    """Solve ``S delta_c = rhs`` by conjugate gradients without forming ``S`` (products
    ``U x + damp x - W V^-1 W^T x``), block Jacobi preconditioned; inactive coordinates are
    decoupled (identity rows). Returns ``(delta_c, w_transpose_dot)``; ``delta_c`` None when ``S``
    is not positive definite."""
    lay = st.layout
    nf, ft, nfft = lay.n_frames, lay.ft, lay.nfft
    mask = lay.c_mask
    w_transpose_dot = w_dot = None
    if V_inv is not None:
        w_transpose_dot, w_dot = _w_products(lin, st)

    def apply_S(x):
        x = x * mask
        out = damp * x
        out[:nfft] += np.einsum("fab,fb->fa", lin.U_ff, x[:nfft].reshape(nf, ft)).ravel() + lin.U_fg @ x[nfft:]
        out[nfft:] += lin.U_fg.T @ x[:nfft] + lin.U_gg @ x[nfft:]
        if V_inv is not None:
            out -= w_dot(np.matmul(V_inv, w_transpose_dot(x)[:, :, None])[:, :, 0])
        return np.where(mask, out, x)

    B_f = lin.U_ff + damp[:nfft].reshape(nf, ft)[:, :, None] * np.eye(ft)
    B_g = lin.U_gg + np.diag(damp[nfft:])
    if V_inv is not None:
        if nf:
            B_f -= _frame_blocks(lin, st, V_inv)
        B_g -= _globals_product(lin, V_inv)
    inactive = ~mask[:nfft].reshape(nf, ft)
    f_idx, a_idx = np.nonzero(inactive)
    B_f[f_idx, a_idx, :] = 0.0
    B_f[f_idx, :, a_idx] = 0.0
    B_f[f_idx, a_idx, a_idx] = 1.0
    M_f = block_inverses(B_f)
    M_g = block_inverses(B_g[None])
    if M_f is None or M_g is None:
        return None, w_transpose_dot
    M_g = M_g[0]

    def apply_M(r):
        out = np.empty_like(r)
        out[:nfft] = np.einsum("fab,fb->fa", M_f, r[:nfft].reshape(nf, ft)).ravel()
        out[nfft:] = M_g @ r[nfft:]
        return out

    delta_c, iterations = pcg(apply_S, rhs * mask, apply_M, st.iterative_tolerance, st.max_linear_iterations)
    st.linear_iterations.append(iterations)
    return delta_c, w_transpose_dot


def solve_step(lin: Linearization, st: Structure, D_p: np.ndarray, D_c: np.ndarray,
               mu: float) -> Step | None:
    """Solve ``(J^T J + D / mu) delta = -J^T r`` by eliminating the points, the reduced system by
    ``st.linear_solver``.

    Returns None when the reduced system is not positive definite or the step is not finite.
    """
    lay = st.layout
    V_inv = None
    if lay.points_solved:
        Vd = lin.V.copy()
        diag = np.diagonal(Vd, axis1=1, axis2=2).copy()
        diag += D_p / mu
        diag[~lay.point.t_active] = 1.0            # decoupled inactive components: zero step
        idx = np.arange(lay.pt)
        Vd[:, idx, idx] = diag
        V_inv = np.linalg.inv(Vd)
    act = lay.c_active
    delta_c = np.zeros(lay.n_c)
    w_transpose_dot = None
    if st.linear_solver == "iterative_schur":
        _, w_dot = _w_products(lin, st) if lay.points_solved else (None, None)
        extra = w_dot(np.matmul(V_inv, lin.g_p[:, :, None])[:, :, 0]) if lay.points_solved else 0.0
        delta_c, w_transpose_dot = _iterative_delta_c(lin, st, V_inv, D_c / mu, -lin.g_c + extra)
        if delta_c is None:
            return None
    else:
        if st.linear_solver == "sparse_schur":
            S, extra, w_transpose_dot = _sparse_reduced_system(lin, st, V_inv, D_c / mu)
            solve = solve_sparse
            S = S[act][:, act] if act.size < lay.n_c else S
        else:
            S = lin.U.copy()
            S[np.diag_indices_from(S)] += D_c / mu
            extra, w_transpose_dot = (_reduced_system(lin, st, V_inv, S) if lay.points_solved
                                      else (np.zeros(lay.n_c), None))
            solve = solve_dense
            S = S[np.ix_(act, act)]
        if act.size:
            solution = solve(S, (-lin.g_c + extra)[act])
            if solution is None:
                return None
            delta_c[act] = solution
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
