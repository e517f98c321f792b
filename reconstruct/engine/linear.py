"""Linear solvers of the reduced (frames + globals) system ``S delta_c = rhs`` (Ceres' names).

- ``dense_schur``: ``S`` dense, ``scipy.linalg.cho_factor``;
- ``sparse_schur``: ``S`` a ``scipy.sparse`` matrix, factored by SuperLU (``scipy.sparse.linalg.splu``)
  in its symmetric mode: a fill-reducing ordering of ``S + S^T`` applied to rows and columns alike
  and diagonal pivots only, which for a symmetric matrix is ``L D L^T``; ``S`` is positive definite
  exactly when every pivot is positive;
- ``iterative_schur``: ``S`` never formed, conjugate gradients on products ``S x`` with the block
  Jacobi preconditioner (the inverse of ``S``'s diagonal blocks, one per frame and one for the
  globals: Ceres' ``SCHUR_JACOBI``).

A solver returns None when ``S`` is not positive definite (the LM step is then invalid and the
damping grows), as the dense Cholesky does.
"""

from __future__ import annotations

import warnings
from typing import Callable

import numpy as np
import scipy.linalg
import scipy.sparse as sp
import scipy.sparse.linalg as spla

LINEAR_SOLVERS = ("auto", "dense_schur", "sparse_schur", "iterative_schur")

#: ``auto`` factors ``S`` dense up to this many active frame + global coordinates (a 2000 x 2000
#: matrix is 32 MB and its Cholesky ~0.3 s on one core); beyond, sparse (a 5,000-frame sequence has
#: 30,000: 7.2 GB dense).
DENSE_SCHUR_MAX = 2000


def resolve(linear_solver: str, n_active_c: int) -> str:
    """The linear solver ``auto`` stands for at this size."""
    if linear_solver != "auto":
        return linear_solver
    return "dense_schur" if n_active_c <= DENSE_SCHUR_MAX else "sparse_schur"


def solve_dense(S: np.ndarray, rhs: np.ndarray) -> np.ndarray | None:
    """``S^-1 rhs`` by Cholesky; None when ``S`` is not positive definite or not finite."""
    try:
        factor = scipy.linalg.cho_factor(S, check_finite=True)
    except (np.linalg.LinAlgError, ValueError):
        return None
    return scipy.linalg.cho_solve(factor, rhs)


def solve_sparse(S: sp.spmatrix, rhs: np.ndarray) -> np.ndarray | None:
    """``S^-1 rhs`` for a sparse symmetric ``S`` by SuperLU's symmetric ``L D L^T``; None when a pivot
    is not positive (``S`` not positive definite) or the factorization fails."""
    S = sp.csc_matrix(S)
    if not np.isfinite(S.data).all():
        return None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", spla.MatrixRankWarning)
            lu = spla.splu(S, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                           options={"SymmetricMode": True})
    except RuntimeError:                                   # exactly singular
        return None
    if not (np.array_equal(lu.perm_r, lu.perm_c) and np.all(lu.U.diagonal() > 0)):
        return None
    x = lu.solve(rhs)
    return x if np.isfinite(x).all() else None


def block_inverses(blocks: np.ndarray) -> np.ndarray | None:
    """Inverses of symmetric positive definite blocks ``(n, d, d)``; None if one is not."""
    try:
        L = np.linalg.cholesky(blocks)
    except np.linalg.LinAlgError:
        return None
    L_inv = np.linalg.inv(L)
    return np.matmul(L_inv.transpose(0, 2, 1), L_inv)


def pcg(apply_S: Callable[[np.ndarray], np.ndarray], rhs: np.ndarray,
        apply_M: Callable[[np.ndarray], np.ndarray], tolerance: float, max_iterations: int):
    """Preconditioned conjugate gradients for ``S x = rhs``, ``S`` symmetric positive definite.

    Stops when ``|rhs - S x| <= tolerance |rhs|`` or after ``max_iterations`` (the last iterate is
    returned, as Ceres does). Returns ``(x, iterations)``, or ``(None, iterations)`` when a search
    direction has ``p^T S p <= 0`` (``S`` not positive definite).
    """
    x = np.zeros_like(rhs)
    r = rhs.copy()
    stop = tolerance * np.linalg.norm(rhs)
    if np.linalg.norm(r) <= stop:
        return x, 0
    z = apply_M(r)
    p = z.copy()
    rz = float(r @ z)
    for it in range(1, max_iterations + 1):
        Sp = apply_S(p)
        curvature = float(p @ Sp)
        if not curvature > 0:
            return None, it
        alpha = rz / curvature
        x += alpha * p
        r -= alpha * Sp
        if np.linalg.norm(r) <= stop:
            return x, it
        z = apply_M(r)
        rz_new = float(r @ z)
        p *= rz_new / rz
        p += z
        rz = rz_new
    return x, max_iterations
