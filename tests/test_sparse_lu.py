"""The cells' sparse LU: the block LU (3 x 3 blocks, no pivoting between them) against a dense
solve, and its fall-back to KLU where it breaks down."""
import numpy as np
import pytest
import scipy.sparse as sp

from yade_fe2 import _core


def block_matrix(nb, pairs, rng, diagonal=10.0):
    """A matrix of 3 x 3 blocks: diagonal blocks ``diagonal * I + noise`` and random
    nonsymmetric blocks (i, j), (j, i) for every pair."""
    rows, cols, vals = [], [], []

    def block(i, j, values):
        for a in range(3):
            for b in range(3):
                rows.append(3 * i + a)
                cols.append(3 * j + b)
                vals.append(values[a, b])

    for i in range(nb):
        block(i, i, diagonal * np.eye(3) + rng.normal(size=(3, 3)))
    for i, j in pairs:
        block(i, j, rng.normal(size=(3, 3)))
        block(j, i, rng.normal(size=(3, 3)))
    return sp.csc_matrix((vals, (rows, cols)), shape=(3 * nb, 3 * nb))


def ring_with_chords(nb, rng):
    """Block pattern of a periodic cell: a ring of grains with random extra contacts."""
    pairs = {(i, (i + 1) % nb) for i in range(nb)}
    while len(pairs) < 2 * nb:
        i, j = rng.integers(nb, size=2)
        if i != j and (j, i) not in pairs:
            pairs.add((int(i), int(j)))
    return sorted(pairs)


def test_block_lu_solves_like_a_dense_solve():
    rng = np.random.default_rng(3)
    A = block_matrix(60, ring_with_chords(60, rng), rng)
    B = rng.normal(size=(180, 4))
    X, by_block = _core.sparse_lu_solve(A, B)
    assert by_block
    dense = np.linalg.solve(A.toarray(), B)
    assert np.allclose(X, dense, rtol=1e-10, atol=1e-12 * np.abs(dense).max())
    assert np.abs(A @ X - B).max() < 1e-12 * np.abs(B).max()


def test_a_zero_diagonal_block_falls_back_to_pivoting():
    """Block 0 is zero: elimination without pivoting between blocks breaks down at once, and
    KLU's partial pivoting solves the (nonsingular) matrix instead."""
    rng = np.random.default_rng(4)
    A = block_matrix(20, ring_with_chords(20, rng), rng).tolil()
    A[0:3, 0:3] = 0.0
    A = A.tocsc()
    A.eliminate_zeros()
    B = rng.normal(size=(60, 2))
    X, by_block = _core.sparse_lu_solve(A, B)
    assert not by_block
    assert np.abs(A @ X - B).max() < 1e-10 * np.abs(B).max()


def test_a_size_not_of_blocks_is_solved_by_klu():
    rng = np.random.default_rng(5)
    A = sp.csc_matrix(np.eye(7) * 4.0 + rng.normal(size=(7, 7)))
    b = rng.normal(size=(7, 1))
    X, by_block = _core.sparse_lu_solve(A, b)
    assert not by_block
    assert np.allclose(A @ X, b, atol=1e-12)


def test_a_singular_matrix_is_refused():
    A = sp.csc_matrix(np.zeros((6, 6)))
    with pytest.raises(RuntimeError, match="singular"):
        _core.sparse_lu_solve(A, np.ones((6, 1)))
