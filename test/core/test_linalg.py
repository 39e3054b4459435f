"""The numba-callable LAPACK/BLAS kernels against numpy, on full matrices and strided views."""

import numpy as np
import pytest

from humanoid_estimator.core import linalg


@pytest.fixture
def rng():
    return np.random.default_rng(7)


def spd(rng, m):
    A = rng.normal(size=(m, m))
    return A @ A.T + m * np.eye(m)


def test_cholesky_matches_numpy_and_reports_indefinite(rng):
    S = spd(rng, 30)
    L = S.copy()
    assert linalg.cholesky(L) == 0
    np.testing.assert_allclose(np.tril(L), np.linalg.cholesky(S), rtol=1e-12, atol=1e-12)
    bad = S.copy()
    bad[4, 4] = -1.0
    assert linalg.cholesky(bad) == 5
    assert linalg.cholesky(np.zeros((0, 0))) == 0


def test_cholesky_of_a_view_leaves_the_rest_alone(rng):
    big = rng.normal(size=(12, 12))
    S = spd(rng, 6)
    big[3:9, 2:8] = S
    before = big.copy()
    assert linalg.cholesky(big[3:9, 2:8]) == 0
    np.testing.assert_allclose(np.tril(big[3:9, 2:8]), np.linalg.cholesky(S), atol=1e-12)
    outside = np.ones_like(big, bool)
    outside[3:9, 2:8] = False
    assert (big[outside] == before[outside]).all()


@pytest.mark.parametrize('transpose', [True, False])
def test_solve_right(rng, transpose):
    S = spd(rng, 9)
    L = np.linalg.cholesky(S) + np.triu(rng.normal(size=(9, 9)), 1)   # upper part ignored
    B = rng.normal(size=(20, 9))
    X = B.copy()
    linalg.solve_right(L, X, transpose)
    Lt = np.tril(L)
    np.testing.assert_allclose(X @ (Lt.T if transpose else Lt), B, atol=1e-12)


def test_two_solves_are_a_cholesky_solve(rng):
    S = spd(rng, 8)
    L = S.copy()
    linalg.cholesky(L)
    B = rng.normal(size=(5, 8))
    X = B.copy()
    linalg.solve_right(L, X, True)
    linalg.solve_right(L, X, False)
    np.testing.assert_allclose(X, np.linalg.solve(S, B.T).T, rtol=1e-10)


@pytest.mark.parametrize('ta', [False, True])
@pytest.mark.parametrize('tb', [False, True])
def test_gemm_on_views(rng, ta, tb):
    A0 = rng.normal(size=(10, 12))
    B0 = rng.normal(size=(11, 13))
    A = A0[1:8, 2:7] if not ta else A0[1:6, 2:9]     # op(A): (7, 5)
    B = B0[0:5, 3:9] if not tb else B0[0:6, 3:8]     # op(B): (5, 6)
    C0 = rng.normal(size=(9, 9))
    C = C0[1:8, 2:8]
    expect = 0.5 * C + 2.0 * (A.T if ta else A) @ (B.T if tb else B)
    linalg.gemm(2.0, A, ta, B, tb, 0.5, C)
    np.testing.assert_allclose(C, expect, atol=1e-12)


def test_gemm_beta_zero_ignores_nan_and_empty_inner_dimension(rng):
    A = rng.normal(size=(4, 3))
    B = rng.normal(size=(3, 5))
    C = np.full((4, 5), np.nan)
    linalg.gemm(1.0, A, False, B, False, 0.0, C)
    np.testing.assert_allclose(C, A @ B, atol=1e-12)
    C2 = np.full((4, 5), 3.0)
    linalg.gemm(1.0, np.zeros((4, 0)), False, np.zeros((0, 5)), False, 2.0, C2)
    assert (C2 == 6.0).all()


def test_syrk_lower_and_symmetrise(rng):
    A = rng.normal(size=(7, 4))
    C = rng.normal(size=(7, 7))
    upper = np.triu(C, 1).copy()
    expect = -1.0 * A @ A.T + 2.0 * C
    linalg.syrk_lower(-1.0, A, 2.0, C)
    np.testing.assert_allclose(np.tril(C), np.tril(expect), atol=1e-12)
    np.testing.assert_array_equal(np.triu(C, 1), upper)
    linalg.symmetrise_lower(C)
    np.testing.assert_allclose(C, np.tril(expect) + np.tril(expect, -1).T, atol=1e-12)
    D = rng.normal(size=(5, 5))
    E = D.copy()
    linalg.symmetrise(E)
    np.testing.assert_allclose(E, 0.5 * (D + D.T), atol=0)


def test_column_strided_input_is_refused(rng):
    B = rng.normal(size=(6, 6))
    with pytest.raises(ValueError, match='row-contiguous'):
        linalg.solve_right(np.eye(6), B.T, True)


@pytest.mark.parametrize('transpose', [True, False])
def test_solve_columns_is_solve_right_on_the_transpose(rng, transpose):
    L = np.linalg.cholesky(spd(rng, 7)) + np.triu(rng.normal(size=(7, 7)), 1)
    B = rng.normal(size=(11, 7))
    BT = np.ascontiguousarray(B.T)
    linalg.solve_columns(L, BT, transpose)
    X = B.copy()
    linalg.solve_right(L, X, transpose)
    np.testing.assert_allclose(BT, X.T, atol=1e-12)


@pytest.mark.parametrize('m', [1, 7, 32])
def test_solve_columns_back_is_the_back_substitution(rng, m):
    L = np.linalg.cholesky(spd(rng, m)) + np.triu(rng.normal(size=(m, m)), 1)
    BT = rng.normal(size=(m, 13))
    back = BT.copy()
    linalg.solve_columns_back(L, back)
    expect = BT.copy()
    linalg.solve_columns(L, expect, False)
    np.testing.assert_allclose(back, expect, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(np.tril(L).T @ back, BT, atol=1e-12)
