"""The ``ceres`` solver: the vectorized model handed to pyceres, one residual block per observation.

Every Block of every point, frame and the globals is its own Ceres parameter block (pyceres 2.6 has
no product manifold): a quaternion block gets ``QuaternionManifold``, a partially active Euclidean
block ``SubsetManifold``, a wholly inactive block is constant.

The parameter values Ceres passes to ``CostFunction.Evaluate`` are views into its candidate state,
not our arrays, so the residual blocks are fed from a cache (:class:`VectorizedFeed`): one
vectorized ``problem.evaluate`` at a state, with its residuals and Jacobians. A call whose blocks
equal the cached state's blocks returns the cached rows (right, because an observation depends only
on its own blocks). Otherwise the call's block values are staged and that observation is evaluated
alone (``problem.subset([k])``, the same ``evaluate`` on one observation); once every non-constant
block has been staged since the last vectorized pass, the next vectorized pass runs on the staged
state. Residual blocks are added in *cover order* -- first one observation of every point, then of
every frame not yet covered, then the rest -- so a new state is complete after ``~n_points``
single evaluations and the remaining ``N - n_points`` calls of that pass, and the whole Jacobian pass
that follows an accepted step, are cache hits. ``SPARSE_NORMAL_CHOLESKY`` keeps that residual order
(the Schur solvers reorder residual blocks by point).
"""

from __future__ import annotations

import numpy as np
import pyceres

from reconstruct.engine.checks import check_evaluation
from reconstruct.engine.history import Recorder
from reconstruct.engine.layout import Layout
from reconstruct.engine.options import SolveOptions
from reconstruct.geometry.problem import QUATERNION, LeastSquaresProblem, Params, block_slices

#: DENSE_QR for problems up to this many tangent parameters, SPARSE_NORMAL_CHOLESKY above.
DENSE_MAX_PARAMETERS = 200


def cover_order(ipoint: np.ndarray, iframe: np.ndarray, used: np.ndarray, has_points: bool,
                has_frames: bool) -> np.ndarray:
    """Indices of the used observations: first one per point, then one per frame not yet covered,
    then all others (each group in index order)."""
    obs = np.flatnonzero(used)
    first = np.zeros(obs.size, bool)
    if has_points:
        first[np.unique(ipoint[obs], return_index=True)[1]] = True
    if has_frames:
        covered = np.zeros(iframe.max() + 1, bool)
        covered[iframe[obs[first]]] = True
        _, idx = np.unique(iframe[obs], return_index=True)
        first[idx[~covered[iframe[obs[idx]]]]] = True
    if not (has_points or has_frames):
        first[0] = True
    return np.concatenate([obs[first], obs[~first]])


class CeresBlocks:
    """Contiguous float64 arrays, one per (group, item, block), kept alive for Ceres, and their
    manifolds. ``arrays[group][item][b]``; ``group`` in ``("point", "frame", "global")``."""

    def __init__(self, problem: LeastSquaresProblem, layout: Layout, x: Params, used: np.ndarray):
        self.layout = layout
        self.blocks = {"point": layout.point.blocks, "frame": layout.frame.blocks, "global": layout.glob.blocks}
        self.slices = {g: [block_slices(b)[blk.name] for blk in b] for g, b in self.blocks.items()}
        values = {"point": x.points, "frame": x.frames, "global": x.globals_[None, :]}
        active = {"point": problem.point_active, "frame": problem.frame_active,
                  "global": problem.global_active[None, :]}
        counts = {"point": layout.n_points, "frame": layout.n_frames, "global": 1 if layout.glob.dim else 0}
        self.arrays, self.kind = {}, {}
        self.seen = {"point": np.zeros(counts["point"], bool), "frame": np.zeros(counts["frame"], bool),
                     "global": np.array([counts["global"] > 0])}
        if counts["point"]:
            self.seen["point"][problem.ipoint[used]] = True
        if counts["frame"]:
            self.seen["frame"][problem.iframe[used]] = True
        for g in ("point", "frame", "global"):
            self.arrays[g] = [[np.ascontiguousarray(values[g][i, sl], dtype=np.float64).copy()
                               for sl in self.slices[g]] for i in range(counts[g])]
            # "constant", "free", "quaternion" or a list of constant indices (SubsetManifold)
            self.kind[g] = []
            for i in range(counts[g]):
                kinds = []
                for blk, sl in zip(self.blocks[g], self.slices[g]):
                    mask = active[g][i, sl]
                    if not mask.any():
                        kinds.append("constant")
                    elif blk.manifold == QUATERNION:
                        kinds.append("quaternion")
                    elif mask.all():
                        kinds.append("free")
                    else:
                        kinds.append([int(c) for c in np.flatnonzero(~mask)])
                self.kind[g].append(kinds)
        self.n_nonconstant = sum(1 for g in self.kind for i, kinds in enumerate(self.kind[g])
                                 if self.seen[g][i] for kd in kinds if kd != "constant")

    def observation_blocks(self, i: int, j: int) -> list[np.ndarray]:
        """Parameter arrays of an observation of point ``i`` in frame ``j``, in residual-block order."""
        out = []
        if self.layout.n_points:
            out += self.arrays["point"][i]
        if self.layout.n_frames:
            out += self.arrays["frame"][j]
        if self.layout.glob.dim:
            out += self.arrays["global"][0]
        return out

    def register(self, ceres_problem: "pyceres.Problem") -> None:
        """Set manifolds and constant blocks (after the residual blocks have been added)."""
        self._manifolds = []
        for g in ("point", "frame", "global"):
            for i, kinds in enumerate(self.kind[g]):
                if not self.seen[g][i]:
                    continue
                for arr, blk, kd in zip(self.arrays[g][i], self.blocks[g], kinds):
                    if kd == "constant":
                        ceres_problem.set_parameter_block_constant(arr)
                    elif kd == "quaternion":
                        m = pyceres.QuaternionManifold()
                        self._manifolds.append(m)
                        ceres_problem.set_manifold(arr, m)
                    elif kd != "free":
                        m = pyceres.SubsetManifold(blk.size, kd)
                        self._manifolds.append(m)
                        ceres_problem.set_manifold(arr, m)

    def params(self) -> Params:
        """The current values of the arrays as Params."""
        def gather(g, n, dim):
            out = np.zeros((n, dim))
            for i in range(n):
                for arr, sl in zip(self.arrays[g][i], self.slices[g]):
                    out[i, sl] = arr
            return out
        lay = self.layout
        glob = gather("global", 1, lay.glob.dim)[0] if lay.glob.dim else np.zeros(0)
        return Params(gather("point", lay.n_points, lay.point.dim), gather("frame", lay.n_frames, lay.frame.dim), glob)


class VectorizedFeed:
    """The cache between Ceres' per-observation calls and the vectorized model (see module docstring).

    Attributes
    ----------
    hits, misses, passes : counters of cached calls, single-observation evaluations and vectorized
        passes (for benchmarks).
    """

    def __init__(self, problem: LeastSquaresProblem, layout: Layout, blocks: CeresBlocks, x: Params,
                 n_calls_per_pass: int):
        self.problem, self.layout, self.blocks = problem, layout, blocks
        self.n_calls_per_pass = n_calls_per_pass
        self.dims = (layout.point.dim if layout.n_points else 0, layout.frame.dim if layout.n_frames else 0,
                     layout.glob.dim)
        self.staged = x.copy()
        self.flags = {g: [[False] * len(k) for k in blocks.kind[g]] for g in blocks.kind}
        self.n_staged = 0
        self.calls = 0
        self.hits = self.misses = self.passes = 0
        self.single = {}
        sizes = [b.size for g, n in (("point", self.dims[0]), ("frame", self.dims[1]), ("global", self.dims[2]))
                 if n for b in blocks.blocks[g]]
        self.offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
        self._vectorized_pass(x)

    def _vectorized_pass(self, x: Params) -> None:
        ev = self.problem.evaluate(x, jacobians=True)
        p = self.problem
        parts_v, parts_j = [], []
        if self.dims[0]:
            parts_v.append(x.points[p.ipoint])
            parts_j.append(ev.J_point)
        if self.dims[1]:
            parts_v.append(x.frames[p.iframe])
            parts_j.append(ev.J_frame)
        if self.dims[2]:
            parts_v.append(np.broadcast_to(x.globals_, (p.n_observations, self.dims[2])))
            parts_j.append(ev.J_global)
        rows = np.ascontiguousarray(np.concatenate(parts_v, axis=1))           # (N, total) state per obs
        self.row_bytes = [row.tobytes() for row in rows]
        J = np.concatenate(parts_j, axis=2)                                     # (N, k, total)
        # one contiguous (N, k * size) array per parameter block of a residual block: a hit copies rows
        self.jac_blocks = [np.ascontiguousarray(J[:, :, a:b]).reshape(J.shape[0], -1)
                           for a, b in zip(self.offsets[:-1], self.offsets[1:])]
        self.res = np.ascontiguousarray(ev.residuals)
        self.res_finite = np.isfinite(self.res).all(axis=1)
        self.passes += 1
        self._clear_flags()

    def _clear_flags(self) -> None:
        for g in self.flags:
            for f in self.flags[g]:
                f[:] = [False] * len(f)
        self.n_staged = 0

    def _stage(self, i: int, j: int, values: np.ndarray) -> None:
        dp, df, _ = self.dims
        if dp:
            self.staged.points[i] = values[:dp]
        if df:
            self.staged.frames[j] = values[dp:dp + df]
        if self.dims[2]:
            self.staged.globals_[:] = values[dp + df:]
        for g, item in (("point", i), ("frame", j), ("global", 0)):
            if (g == "point" and not dp) or (g == "frame" and not df) or (g == "global" and not self.dims[2]):
                continue
            flags, kinds = self.flags[g][item], self.blocks.kind[g][item]
            for b, kd in enumerate(kinds):
                if kd != "constant" and not flags[b]:
                    flags[b] = True
                    self.n_staged += 1

    def _single(self, k: int):
        """Residuals ``(k,)`` and Jacobian ``(k, total)`` of observation ``k`` at the staged state."""
        sub = self.single.get(k)
        if sub is None:
            sub = self.single[k] = self.problem.subset(np.array([k]))
        ev = sub.evaluate(self.staged, jacobians=True)
        J = [a[0] for a, d in zip((ev.J_point, ev.J_frame, ev.J_global), self.dims) if d]
        return ev.residuals[0], np.concatenate(J, axis=1)

    def evaluate(self, k: int, i: int, j: int, parameters, residuals, jacobians) -> bool:
        """Ceres' ``Evaluate`` of observation ``k`` (point ``i``, frame ``j``); returns success."""
        if self.calls and self.calls % self.n_calls_per_pass == 0:
            self._clear_flags()                      # a new pass began: stale stagings do not count
        self.calls += 1
        values = np.concatenate(parameters)
        if values.tobytes() == self.row_bytes[k]:
            self.hits += 1
            return self.evaluate_cached(k, residuals, jacobians)
        self.misses += 1
        self._stage(i, j, values)
        r, J = self._single(k)
        if self.n_staged == self.blocks.n_nonconstant:
            self._vectorized_pass(self.staged.copy())
        if not np.isfinite(r).all():
            return False
        residuals[:] = r
        if jacobians is not None:
            for b, jac in enumerate(jacobians):
                if jac is not None:
                    jac[:] = J[:, self.offsets[b]:self.offsets[b + 1]].ravel()
        return True

    def evaluate_cached(self, k: int, residuals, jacobians) -> bool:
        """Copy observation ``k``'s cached rows (the cache is at its blocks' values)."""
        if not self.res_finite[k]:
            return False
        residuals[:] = self.res[k]
        if jacobians is not None:
            for b, jac in enumerate(jacobians):
                if jac is not None:
                    jac[:] = self.jac_blocks[b][k]
        return True


class _ObservationCost(pyceres.CostFunction):
    def __init__(self, feed: VectorizedFeed, k: int, i: int, j: int, sizes: list[int], n_res: int):
        super().__init__()
        self.set_num_residuals(n_res)
        self.set_parameter_block_sizes(sizes)
        self.feed, self.k, self.i, self.j = feed, k, i, j

    def Evaluate(self, parameters, residuals, jacobians):
        return self.feed.evaluate(self.k, self.i, self.j, parameters, residuals, jacobians)


def _loss(options: SolveOptions):
    if options.loss == "huber":
        return pyceres.HuberLoss(options.loss_scale)
    if options.loss == "cauchy":
        return pyceres.CauchyLoss(options.loss_scale)
    return None


def build(problem: LeastSquaresProblem, x: Params, options: SolveOptions, used: np.ndarray):
    """A pyceres Problem over the used observations at ``x``; returns (ceres problem, blocks, feed,
    keep-alive list)."""
    layout = Layout(problem)
    blocks = CeresBlocks(problem, layout, x, used)
    order = cover_order(problem.ipoint, problem.iframe, used, bool(layout.n_points), bool(layout.n_frames))
    feed = VectorizedFeed(problem, layout, blocks, x, order.size)
    cp = pyceres.Problem()
    loss = _loss(options)
    costs = []
    for k in order:
        i, j = int(problem.ipoint[k]), int(problem.iframe[k])
        arrays = blocks.observation_blocks(i, j)
        cost = _ObservationCost(feed, int(k), i, j, [a.shape[0] for a in arrays], problem.residual_dim)
        costs.append(cost)
        cp.add_residual_block(cost, loss, arrays)
    blocks.register(cp)
    return cp, blocks, feed, (costs, loss)


def solver_options(options: SolveOptions, n_tangent: int) -> "pyceres.SolverOptions":
    o = pyceres.SolverOptions()
    o.trust_region_strategy_type = pyceres.TrustRegionStrategyType.LEVENBERG_MARQUARDT
    o.linear_solver_type = (pyceres.LinearSolverType.DENSE_QR if n_tangent <= DENSE_MAX_PARAMETERS
                            else pyceres.LinearSolverType.SPARSE_NORMAL_CHOLESKY)
    o.max_num_iterations = options.max_iterations
    o.function_tolerance = options.function_tolerance
    o.gradient_tolerance = options.gradient_tolerance
    o.parameter_tolerance = options.parameter_tolerance
    o.initial_trust_region_radius = options.initial_trust_radius
    o.max_trust_region_radius = options.max_trust_radius
    o.min_trust_region_radius = options.min_trust_radius
    o.min_relative_decrease = options.min_relative_decrease
    o.min_lm_diagonal = options.min_diagonal
    o.max_lm_diagonal = options.max_diagonal
    o.jacobi_scaling = options.jacobi_scaling
    o.max_num_consecutive_invalid_steps = options.max_consecutive_invalid_steps
    o.use_nonmonotonic_steps = False
    o.use_inner_iterations = False
    o.num_threads = 1                     # Python callbacks hold the GIL: more threads are slower
    o.logging_type = pyceres.LoggingType.SILENT
    o.minimizer_progress_to_stdout = False
    o.update_state_every_iteration = True
    return o


class _Callback(pyceres.IterationCallback):
    def __init__(self, problem, blocks: CeresBlocks, recorder: Recorder):
        super().__init__()
        self.problem, self.blocks, self.recorder = problem, blocks, recorder
        self.cost = None

    def __call__(self, summary):
        if summary.step_is_successful or self.cost is None:
            self.cost = summary.cost
        x = self.blocks.params()
        residuals = self.problem.evaluate(x, jacobians=False).residuals
        self.recorder.record(iteration=summary.iteration, x=x, residuals=residuals, cost=self.cost,
                             mu=summary.trust_region_radius, step_norm=summary.step_norm,
                             accepted=summary.step_is_successful)
        return pyceres.CallbackReturnType.SOLVER_CONTINUE


_STATUS = {"CONVERGENCE": "converged", "NO_CONVERGENCE": "max_iterations", "FAILURE": "failed",
           "USER_SUCCESS": "converged", "USER_FAILURE": "failed"}


def run_ceres(problem: LeastSquaresProblem, x0: Params, options: SolveOptions, used: np.ndarray,
              recorder: Recorder) -> tuple[Params, str, str]:
    """Minimize with pyceres from ``x0`` over the observations ``used``; returns (params, status, message)."""
    ev = problem.evaluate(x0, jacobians=True)
    check_evaluation(problem, ev)
    parts = [ev.residuals] + [J for J in (ev.J_point, ev.J_frame, ev.J_global) if J is not None]
    if not all(np.all(np.isfinite(a[used])) for a in parts):
        return x0.copy(), "nonfinite", "the model returned NaN or inf residuals or Jacobians at the start"
    cp, blocks, feed, keep = build(problem, x0, options, used)
    o = solver_options(options, Layout(problem).n_active)
    callback = _Callback(problem, blocks, recorder)
    o.callbacks = [callback]
    summary = pyceres.SolverSummary()
    level = pyceres.logging.minloglevel
    pyceres.logging.minloglevel = 3   # silence "cost is not finite" for trial steps Ceres rejects anyway
    try:
        pyceres.solve(o, cp, summary)
    finally:
        pyceres.logging.minloglevel = level
    status = _STATUS.get(str(summary.termination_type).split(".")[-1], "failed")
    for name in ("hits", "misses", "passes", "calls"):
        recorder.stats[f"cache_{name}"] = recorder.stats.get(f"cache_{name}", 0) + getattr(feed, name)
    del keep, feed
    return blocks.params(), status, summary.message


def ceres_covariance(problem: LeastSquaresProblem, x: Params, options: SolveOptions, used: np.ndarray):
    """Covariance of the active parameters at ``x`` by ``pyceres.Covariance`` (tangent space, with the
    loss applied as in the solve): ``(C_c, C_points)`` as ``normal.covariance_blocks`` returns them, for
    ``api.build_covariance``; raises ``np.linalg.LinAlgError`` when it is rank deficient."""
    layout = Layout(problem)
    cp, blocks, feed, keep = build(problem, x, options, used)
    # Tangent coordinates of each non-constant block in the reduced vector c (frames, globals) or in
    # its point's tangent vector.
    entries = []                      # (array, group, item, tangent indices within the item)
    for g, group in (("point", layout.point), ("frame", layout.frame), ("global", layout.glob)):
        for i, kinds in enumerate(blocks.kind[g]):
            if not blocks.seen[g][i]:
                continue
            for arr, blk, kd in zip(blocks.arrays[g][i], blocks.blocks[g], kinds):
                if kd == "constant":
                    continue
                ts = group.tangent_slices[blk.name]
                tidx = np.arange(ts.start, ts.stop)
                tidx = tidx[group.t_active[i, ts]]
                entries.append((arr, g, i, tidx))
    reduced = [e for e in entries if e[1] != "point"]
    pairs = [(a[0], b[0]) for n, a in enumerate(reduced) for b in reduced[n:]]
    point_entries = [e for e in entries if e[1] == "point"]
    pairs += [(a[0], b[0]) for a in point_entries for b in point_entries if a[2] == b[2]]
    co = pyceres.CovarianceOptions()
    co.algorithm_type = pyceres.CovarianceAlgorithmType.DENSE_SVD
    co.apply_loss_function = True
    cov = pyceres.Covariance(co)
    if not cov.compute(pairs, cp):
        raise np.linalg.LinAlgError("pyceres.Covariance reports a rank-deficient Jacobian")
    pos = np.full(layout.n_c, -1)
    pos[layout.c_active] = np.arange(layout.c_active.size)

    def c_index(e):
        return pos[layout.c_position(e[1], e[2], e[3])]

    C_c = np.zeros((layout.c_active.size,) * 2)
    for n, a in enumerate(reduced):
        for b in reduced[n:]:
            block = np.asarray(cov.get_covariance_block_tangent_space(a[0], b[0], cp))
            C_c[np.ix_(c_index(a), c_index(b))] = block
            C_c[np.ix_(c_index(b), c_index(a))] = block.T
    C_points = None
    if layout.points_solved:
        C_points = np.zeros((layout.n_points, layout.pt, layout.pt))
        for a in point_entries:
            for b in point_entries:
                if a[2] == b[2]:
                    block = np.asarray(cov.get_covariance_block_tangent_space(a[0], b[0], cp))
                    C_points[a[2]][np.ix_(a[3], b[3])] = block
    del keep, feed
    return C_c, C_points
