"""Sparse LDL^T factorisation of the bundle adjustment's normal equations (QDLDL).

H (the Gauss-Newton information, or H plus Levenberg-Marquardt damping) is symmetric positive
definite with a sparsity that does not change between iterations (ceilnav.estimation.normal). QDLDL
(the ``qdldl`` package: AMD ordering, elimination tree, then a numeric LDL^T without pivoting,
which an SPD matrix needs none of) does the ordering and the symbolic analysis once, when the
solver is built, and only the numeric factorisation on every ``update``: at 10,000 frames that
is about 8 ms against SuperLU's 80 ms for a full factorisation (docs/performance.md). CHOLMOD
would be the first choice; it is not installable on these machines.

``DampedLDL`` is the linear-solver part of the Levenberg-Marquardt driver (ceilnav.estimation.lm)
for such an H: it adds Marquardt's ``lambda D`` on the pattern's diagonal
(``D = max(diag(H), 1e-12 max(max diag(H), 1))``) and refactors with the same analysis.

Example:
    >>> import numpy as np, scipy.sparse as sp
    >>> U = sp.csc_matrix(np.array([[4.0, 1.0, 0.0], [0.0, 3.0, 1.0], [0.0, 0.0, 2.0]]))
    >>> ldl = SparseLDL(U)
    >>> x = ldl.solve(np.array([1.0, 2.0, 3.0]))
    >>> bool(np.allclose((U + sp.triu(U, 1).T) @ x, [1.0, 2.0, 3.0]))
    True
"""

from __future__ import annotations

import numpy as np
import qdldl
import scipy.sparse as sp

from ceilnav.estimation.lm import SolveFailed


class NotPositiveDefinite(SolveFailed):
    """The matrix has a non-positive pivot: it is not (numerically) positive definite."""


class SparseLDL:
    """LDL^T of a symmetric matrix given by its upper triangle U (csc), pattern fixed.

    ``update(U_new)`` refactors a matrix with the same pattern (same indices, new data);
    ``solve(b)`` solves with the latest factor. A zero pivot (a singular matrix) raises
    NotPositiveDefinite; QDLDL does not report negative pivots (reading D back costs as much as
    the factorisation), so a caller that may hold an indefinite matrix checks its step (the
    bundle adjustment keeps a step only when the cost falls).
    """

    def __init__(self, U: sp.spmatrix):
        U = sp.csc_matrix(U)
        self.n = U.shape[0]
        try:
            self._s = qdldl.Solver(U, upper=True)
        except (ValueError, RuntimeError) as e:
            raise NotPositiveDefinite(str(e)) from None

    def update(self, U: sp.spmatrix) -> "SparseLDL":
        try:
            self._s.update(sp.csc_matrix(U), upper=True)
        except (ValueError, RuntimeError) as e:
            raise NotPositiveDefinite(str(e)) from None
        return self

    def solve(self, b: np.ndarray) -> np.ndarray:
        """x (n,) or (n, k) with H x = b."""
        b = np.asarray(b, float)
        if b.ndim == 1:
            return np.asarray(self._s.solve(b))
        return np.column_stack([self._s.solve(np.ascontiguousarray(b[:, j]))
                                for j in range(b.shape[1])])


class DampedLDL:
    """The driver's linear-solver part for H as its upper triangle U (csc) on a fixed pattern.

    diag_index (n,): the positions of the diagonal in U.data (NormalPattern.diag_index). The
    first factorisation does the ordering and symbolic analysis; every later one (a new damping,
    a new linearisation) only the numeric LDL^T.
    """

    def __init__(self, diag_index: np.ndarray):
        self.diag_index = np.asarray(diag_index)
        self.ldl: SparseLDL | None = None

    def prepare(self, U: sp.csc_matrix):
        """solve(lam, g) -> dx with (H + lam D) dx = -g (raises NotPositiveDefinite)."""
        di = self.diag_index
        d = U.data[di].copy()
        d = np.maximum(d, 1e-12 * max(d.max(initial=0.0), 1.0))

        def solve(lam: float, g: np.ndarray) -> np.ndarray:
            data = U.data.copy()
            data[di] += lam * d
            A = sp.csc_matrix((data, U.indices, U.indptr), shape=U.shape)
            self.ldl = SparseLDL(A) if self.ldl is None else self.ldl.update(A)
            return -self.ldl.solve(g)

        return solve
