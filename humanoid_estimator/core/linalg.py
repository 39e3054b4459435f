"""LAPACK and BLAS kernels callable from numba-compiled filter code (scipy's own libraries).

The filters' per-tick work is a few dozen small dense products, Cholesky factorisations and
triangular solves. Called from Python each costs 1-3 us of interpreter and wrapper overhead,
more than the arithmetic at these sizes, so the estimators run their linear algebra in
``numba.njit`` functions that call these kernels: scipy's LAPACK ``dpotrf`` and BLAS ``dgemm``,
``dsyrk`` and ``dtrsm`` (the ones ``scipy.linalg.lapack``/``scipy.linalg.blas`` wrap), bound by
address from ``scipy.linalg.cython_lapack``/``cython_blas`` so that compiled code calls them
directly. Nothing is re-implemented: the arithmetic is LAPACK's and BLAS's.

Conventions: every matrix is a C-ordered 2-D float64 array, or a view of one whose rows are
contiguous (``P[:, :6]``, ``P[3:9]``: inner stride one, any row stride). The functions take and
return matrices in that (row-major) view and translate to Fortran order internally: a C-ordered
A is the Fortran-ordered A^T, so ``C = A B`` is computed as ``C^T = B^T A^T``.

Compiled functions are cached on disk (``cache=True``); the addresses are registered with the
JIT linker at import, before any cached code is loaded.
"""

from __future__ import annotations

import llvmlite.binding as llvm
import numpy as np
from numba import njit, types
from numba.extending import get_cython_function_address

_VP = types.voidptr
for _module, _name in (('scipy.linalg.cython_lapack', 'dpotrf'),
                       ('scipy.linalg.cython_blas', 'dgemm'),
                       ('scipy.linalg.cython_blas', 'dsyrk'),
                       ('scipy.linalg.cython_blas', 'dtrsm')):
    llvm.add_symbol('humanoid_estimator_' + _name,
                    get_cython_function_address(_module, _name))

# Fortran signatures: every argument by pointer.
_dpotrf = types.ExternalFunction('humanoid_estimator_dpotrf', types.void(*[_VP] * 5))
_dgemm = types.ExternalFunction('humanoid_estimator_dgemm', types.void(*[_VP] * 13))
_dsyrk = types.ExternalFunction('humanoid_estimator_dsyrk', types.void(*[_VP] * 10))
_dtrsm = types.ExternalFunction('humanoid_estimator_dtrsm', types.void(*[_VP] * 11))

_N, _T, _U, _L, _R = ord('N'), ord('T'), ord('U'), ord('L'), ord('R')


_F64 = np.dtype(np.float64)
_STRIDE = (8,)   # a contiguous float64 vector


def plain_vector(a: object) -> bool:
    """Return whether ``a`` is a contiguous float64 vector (the layout the kernels take)."""
    if a.__class__ is not np.ndarray:
        return False
    dtype = a.dtype  # type: ignore[attr-defined]
    return (dtype is _F64 or dtype == _F64) and a.strides == _STRIDE  # type: ignore[attr-defined]


def contiguous_pair(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return ``a`` and ``b`` as contiguous float64 vectors for the kernels (copies if needed).

    Another layout (a strided view, a list, float32) would make numba compile another version
    of each kernel at run time; arrays already in the kernels' layout are returned as they are.
    """
    if (a.__class__ is not np.ndarray or b.__class__ is not np.ndarray
            or a.dtype is not _F64 or b.dtype is not _F64
            or a.strides != _STRIDE or b.strides != _STRIDE):
        return np.ascontiguousarray(a, dtype=float), np.ascontiguousarray(b, dtype=float)
    return a, b


@njit(cache=True, inline='always')
def _ld(a: np.ndarray) -> int:
    """Return the leading dimension of a row-contiguous view (elements per row stride)."""
    if a.shape[1] > 1 and a.strides[1] != 8:
        raise ValueError('linalg kernels need row-contiguous matrices (inner stride 1)')
    return max(a.strides[0] // 8, a.shape[1], 1)


@njit(cache=True)
def cholesky(S: np.ndarray) -> int:
    """Factorise S = L L^T in place (LAPACK dpotrf); L is left in the lower triangle.

    Only the lower triangle of ``S`` is read and written; the strict upper triangle keeps its
    old values (callers use only the lower triangle afterwards).

    Args:
        S: Symmetric positive-definite matrix (m, m), row-contiguous.

    Returns:
        LAPACK's info: 0 on success, k > 0 when the leading minor of order k is not positive
        definite (S is then partly overwritten).

    """
    m = S.shape[0]
    if m == 0:
        return 0
    ints = np.empty(3, np.int32)
    ints[0] = m
    ints[1] = _ld(S)
    ints[2] = 0
    ch = np.empty(1, np.uint8)
    ch[0] = _U   # Fortran's upper triangle of S^T = the lower triangle of S
    _dpotrf(ch.ctypes, ints[0:].ctypes, S.ctypes, ints[1:].ctypes, ints[2:].ctypes)
    return ints[2]


@njit(cache=True)
def _trsm(side: int, trans: int, L: np.ndarray, B: np.ndarray) -> None:
    """Call dtrsm on a row-major B (n, m) with U = L^T as the Fortran triangle (alpha 1).

    In BLAS's column-major view B is (m, n), whatever the side, so both solves below share it.
    """
    n, m = B.shape
    if n == 0 or m == 0:
        return
    ints = np.empty(4, np.int32)
    ints[0] = m
    ints[1] = n
    ints[2] = _ld(L)
    ints[3] = _ld(B)
    ch = np.empty(4, np.uint8)
    ch[0] = side
    ch[1] = _U
    ch[2] = trans
    ch[3] = _N
    one = np.ones(1)
    _dtrsm(ch[0:].ctypes, ch[1:].ctypes, ch[2:].ctypes, ch[3:].ctypes, ints[0:].ctypes,
           ints[1:].ctypes, one.ctypes, L.ctypes, ints[2:].ctypes, B.ctypes, ints[3:].ctypes)


@njit(cache=True)
def solve_right(L: np.ndarray, B: np.ndarray, transpose: bool) -> None:
    """Overwrite B with B L^-T (``transpose``) or B L^-1, L lower triangular (BLAS dtrsm).

    With S = L L^T: B L^-T L^-1 = B S^-1, so two calls give a Cholesky solve from the right.

    Args:
        L: Lower-triangular factor (m, m) (strict upper triangle ignored), row-contiguous.
        B: Right-hand sides (n, m), row-contiguous; overwritten with the solution.
        transpose: Solve X L^T = B when true, X L = B when false.

    """
    # Fortran view: B^T (m, n) and U = L^T. X L^T = B  <=>  L X^T = B^T  <=>  U^T X^T = B^T.
    _trsm(_L, _T if transpose else _N, L, B)


@njit(cache=True)
def solve_columns(L: np.ndarray, BT: np.ndarray, transpose: bool) -> None:
    """Overwrite BT with (B L^-T)^T (``transpose``) or (B L^-1)^T, given BT = B^T (BLAS dtrsm).

    ``solve_right`` for right-hand sides stored as columns: BT (m, n), row-contiguous, is
    B (n, m) in BLAS's column-major view, so the solve is dtrsm from the right, about twice as
    fast at the filters' sizes as ``solve_right`` on a transposed copy. With S = L L^T, two
    calls (``transpose`` true, then false) give S^-1 BT.

    Args:
        L: Lower-triangular factor (m, m), row-contiguous (strict upper triangle ignored).
        BT: Right-hand sides as columns (m, n), row-contiguous; overwritten.
        transpose: Apply L^-1 to the columns when true, L^-T when false.

    """
    # Column-major view: B (n, m), U = L^T upper. X L^T = B  <=>  X U = B; X L = B  <=>  X U^T.
    _trsm(_R, _N if transpose else _T, L, BT)


@njit(cache=True)
def solve_columns_back(L: np.ndarray, BT: np.ndarray) -> None:
    """Overwrite BT with L^-T BT, i.e. ``solve_columns(L, BT, False)``, by a forward dtrsm.

    The back substitution written as a forward one: with J the reversal of the m indices,
    L^-T = J (J L^T J)^-1 J and J L^T J is lower triangular, so the solve is dtrsm's forward
    variant (the one ``solve_columns(L, BT, True)`` calls) on BT's rows in reverse order.
    OpenBLAS runs that variant about twice as fast as the back substitution at the filters'
    sizes; the reversed copies of L and BT cost a few percent of that.

    Args:
        L: Lower-triangular factor (m, m), row-contiguous (strict upper triangle ignored).
        BT: Right-hand sides as columns (m, n), row-contiguous; overwritten.

    """
    m, n = BT.shape
    if m == 0 or n == 0:
        return
    M = np.empty((m, m))
    for i in range(m):
        for j in range(i + 1):
            M[i, j] = L[m - 1 - j, m - 1 - i]
    R = np.empty((m, n))
    for i in range(m):
        R[i] = BT[m - 1 - i]
    solve_columns(M, R, True)
    for i in range(m):
        BT[i] = R[m - 1 - i]


@njit(cache=True)
def gemm(alpha: float, A: np.ndarray, trans_a: bool, B: np.ndarray, trans_b: bool,
         beta: float, C: np.ndarray) -> None:
    """Compute C = alpha op(A) op(B) + beta C in place (BLAS dgemm); op(X) = X or X^T.

    Args:
        alpha: Scale of the product.
        A: Left factor, row-contiguous; op(A) is (m, k).
        trans_a: Use A^T.
        B: Right factor, row-contiguous; op(B) is (k, n).
        trans_b: Use B^T.
        beta: Scale of the old C (0 ignores its contents, NaN included).
        C: Result (m, n), row-contiguous, not overlapping A or B.

    """
    m, n = C.shape
    k = A.shape[0] if trans_a else A.shape[1]
    if m == 0 or n == 0:
        return
    if k == 0:
        if beta == 0.0:
            C[:] = 0.0
        else:
            C *= beta
        return
    ints = np.empty(6, np.int32)
    ints[0] = n
    ints[1] = m
    ints[2] = k
    ints[3] = _ld(B)
    ints[4] = _ld(A)
    ints[5] = _ld(C)
    ch = np.empty(2, np.uint8)
    # C^T = op(B)^T op(A)^T: in Fortran view B^T and A^T are the stored matrices.
    ch[0] = _T if trans_b else _N
    ch[1] = _T if trans_a else _N
    scal = np.empty(2)
    scal[0] = alpha
    scal[1] = beta
    _dgemm(ch[0:].ctypes, ch[1:].ctypes, ints[0:].ctypes, ints[1:].ctypes, ints[2:].ctypes,
           scal[0:].ctypes, B.ctypes, ints[3:].ctypes, A.ctypes, ints[4:].ctypes,
           scal[1:].ctypes, C.ctypes, ints[5:].ctypes)


@njit(cache=True)
def _syrk(trans: int, n: int, k: int, alpha: float, A: np.ndarray, beta: float,
          C: np.ndarray) -> None:
    """Call dsyrk on the Fortran upper triangle of C^T, i.e. the lower triangle of C."""
    ints = np.empty(4, np.int32)
    ints[0] = n
    ints[1] = k
    ints[2] = _ld(A)
    ints[3] = _ld(C)
    ch = np.empty(2, np.uint8)
    ch[0] = _U
    ch[1] = trans
    scal = np.empty(2)
    scal[0] = alpha
    scal[1] = beta
    _dsyrk(ch[0:].ctypes, ch[1:].ctypes, ints[0:].ctypes, ints[1:].ctypes, scal[0:].ctypes,
           A.ctypes, ints[2:].ctypes, scal[1:].ctypes, C.ctypes, ints[3:].ctypes)


@njit(cache=True)
def syrk_lower(alpha: float, A: np.ndarray, beta: float, C: np.ndarray) -> None:
    """Compute the lower triangle of C = alpha A A^T + beta C in place (BLAS dsyrk).

    The strict upper triangle of C is left untouched; ``symmetrise_lower`` completes it.

    Args:
        alpha: Scale of the product.
        A: Factor (n, k), row-contiguous.
        beta: Scale of the old C.
        C: Result (n, n), row-contiguous, not overlapping A.

    """
    n, k = A.shape
    if n == 0:
        return
    if k == 0:
        for i in range(n):
            for j in range(i + 1):
                C[i, j] *= beta
        return
    # Fortran view: A^T (k, n) stored, C = (A^T)^T (A^T): trans 'T'.
    _syrk(_T, n, k, alpha, A, beta, C)


@njit(cache=True)
def syrk_t_lower(alpha: float, AT: np.ndarray, C: np.ndarray) -> None:
    """Add alpha A A^T to the lower triangle of C, given AT = A^T (m, n) (BLAS dsyrk).

    The transposed twin of ``syrk_lower`` (beta = 1), for factors stored as their transpose
    (the n x m factors of the Kalman updates, kept as m rows of n); the strict upper triangle
    of C is left untouched.
    """
    m, n = AT.shape
    if n == 0 or m == 0:
        return
    # Column-major view: A (n, m) stored, C = A A^T: trans 'N'.
    _syrk(_N, n, m, alpha, AT, 1.0, C)


@njit(cache=True)
def symmetrise_lower(C: np.ndarray) -> None:
    """Copy the lower triangle of the square matrix C onto its upper triangle."""
    n = C.shape[0]
    for i in range(n):
        for j in range(i):
            C[j, i] = C[i, j]


@njit(cache=True)
def symmetrise(C: np.ndarray) -> None:
    """Replace the square matrix C with (C + C^T) / 2 in place."""
    n = C.shape[0]
    for i in range(n):
        for j in range(i):
            s = 0.5 * (C[i, j] + C[j, i])
            C[i, j] = s
            C[j, i] = s
