"""Alignment: exact recovery of known transforms, and the ordering similarity >= affine >= projective."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from reconstruct.geometry.align import (align_affine, align_projective, align_similarity, alignment_errors,
                               apply_homogeneous)


def _points(n=40, seed=0):
    return np.random.default_rng(seed).normal(size=(n, 3)) * 10


def test_similarity_recovers_a_scaled_rigid_transform():
    X = _points()
    R = Rotation.from_rotvec([0.3, -1.2, 0.7]).as_matrix()
    Y = 2.5 * X @ R.T + [1, -2, 3]
    a = align_similarity(X, Y)
    assert a.rms < 1e-9  # exact data: only rounding remains
    np.testing.assert_allclose(a.matrix[:3, :3], 2.5 * R, atol=1e-9)


def test_similarity_never_returns_a_reflection():
    X = _points()
    Y = X * [1, 1, -1]  # a mirror image: the best proper rotation cannot fit it exactly
    a = align_similarity(X, Y)
    assert np.linalg.det(a.matrix[:3, :3]) > 0
    assert a.rms > 1.0


def test_affine_and_projective_recover_their_transforms():
    X = _points()
    A = np.array([[1.2, 0.3, -0.1], [0.0, 0.8, 0.4], [0.2, -0.5, 1.5]])
    Y = X @ A.T + [4, 5, 6]
    assert align_affine(X, Y).rms < 1e-9  # exact affine data
    H = np.eye(4)
    H[:3, :3] = A
    H[3, :3] = [0.004, -0.003, 0.002]  # mild projective distortion, denominators stay positive
    Yp = apply_homogeneous(H, X)
    assert align_projective(X, Yp).rms < 1e-6  # iterative refinement converges to rounding level


def test_error_ordering_with_noise():
    rng = np.random.default_rng(3)
    X = _points(60, 1)
    Y = X + rng.normal(scale=0.5, size=X.shape)
    e = alignment_errors(X, Y)
    # more general transforms have more freedom, so they fit at least as well (small slack for the
    # projective optimiser's tolerance)
    assert e["similarity"] >= e["affine"] - 1e-9
    assert e["affine"] >= e["projective"] - 1e-6


def test_bad_shapes_raise():
    with pytest.raises(ValueError, match=r"\(n, 3\)"):
        align_similarity(np.zeros((4, 2)), np.zeros((4, 2)))
    with pytest.raises(ValueError, match="at least"):
        align_projective(np.zeros((4, 3)), np.zeros((4, 3)))
