"""The normal equations H = J^T W J, g = J^T W r of a factor graph, on a sparsity fixed once.

A factor f touches a few parameter columns ``C_f`` (c of them; -1 marks a held parameter) and
has whitened rows ``r_f`` (n_r,), Jacobian ``J_f`` (n_r, c) and row weights ``w_f`` (n_r,) (IRLS
weights of a robust loss). Its contributions are dense blocks,

    H[C_f, C_f] += J_f^T diag(w_f) J_f,        g[C_f] += J_f^T (w_f * r_f),

so H is assembled by scattering every factor's c x c block into the data array of one
compressed-column matrix whose pattern (the upper triangle, diagonal always present) is computed
once per graph: no sparse-matrix product and the same pattern on every iteration, which a
factorisation that keeps its ordering and symbolic analysis (``ceilnav.estimation.sparse_ldl``)
needs. The survey's bundle adjustment (survey.solve.ba) assembles its normal equations here.

Example:
    >>> import numpy as np
    >>> cols = [np.array([[0, 1], [1, 2]])]  # two factors over 3 parameters
    >>> pat = NormalPattern(3, cols)
    >>> J = [np.array([[[1.0, -1.0]], [[2.0, 1.0]]])]  # (F, n_r, c)
    >>> H, g = pat.assemble(J, [np.ones((2, 1))], [np.array([[0.5], [1.0]])])
    >>> H.toarray()
    array([[ 1., -1.,  0.],
           [ 0.,  5.,  2.],
           [ 0.,  0.,  1.]])
    >>> g
    array([0.5, 1.5, 1. ])
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp


class NormalPattern:
    """The upper-triangular pattern of H for factor groups with columns ``cols[g]`` (F_g, c_g).

    n: number of parameters (columns of J). Columns < 0 are held (not parameters).
    """

    def __init__(self, n: int, cols: list[np.ndarray]):
        self.n = int(n)
        self.cols = [np.asarray(c, np.int64) for c in cols]
        keys, self._sel, self._keep = [], [], []
        for c in self.cols:
            a, b = c[:, :, None], c[:, None, :]  # (F, c, 1), (F, 1, c): rows, columns of H
            keep = (a >= 0) & (b >= 0) & (a <= b)  # (F, c, c)
            sel = np.flatnonzero(keep)
            self._sel.append(sel)
            self._keep.append(keep)
            keys.append((np.broadcast_to(b, keep.shape).ravel()[sel] * self.n
                         + np.broadcast_to(a, keep.shape).ravel()[sel]))
        diag = np.arange(self.n, dtype=np.int64) * (self.n + 1)
        uniq, inv = np.unique(np.concatenate(keys + [diag]), return_inverse=True)
        self.nnz = len(uniq)
        self.indices = (uniq % self.n).astype(np.int32)  # row of each entry (CSC order)
        col = uniq // self.n
        self.indptr = np.searchsorted(col, np.arange(self.n + 1)).astype(np.int32)
        self._dest = inv[:-self.n] if self.n else inv  # (sum of kept pairs,) positions in data
        self.diag_index = inv[len(inv) - self.n:]  # (n,) positions of the diagonal
        self._gcol = [c.ravel() for c in self.cols]
        # per group (F, c, c): the position in data of each pair, -1 where none (the kernel's)
        self._dest_blocks, at = [], 0
        for keep in self._keep:
            d = np.full(keep.shape, -1, np.int64)
            d[keep] = self._dest[at:at + int(keep.sum())]
            at += int(keep.sum())
            self._dest_blocks.append(d)
        del self._keep

    def matrix(self, data: np.ndarray) -> sp.csc_matrix:
        """The upper triangle of H with these entries (nnz,), as csc."""
        return sp.csc_matrix((data, self.indices, self.indptr), shape=(self.n, self.n))

    def assemble(self, jacobians, weights, residuals):
        """(H upper csc (n, n), g (n,)) from per-group J (F, n_r, c), w (F, n_r), r (F, n_r).

        A compiled loop (``ceilnav.estimation._kernels.scatter_normal``); ``assemble_numpy`` is
        its specification.
        """
        from ceilnav.estimation._kernels import scatter_normal

        data, g = np.zeros(self.nnz), np.zeros(self.n)
        for J, w, r, dest, col in zip(jacobians, weights, residuals, self._dest_blocks,
                                      self.cols):
            if len(J):
                scatter_normal(np.ascontiguousarray(J, float), np.ascontiguousarray(w, float),
                               np.ascontiguousarray(r, float), dest, col, data, g)
        return self.matrix(data), g

    def assemble_numpy(self, jacobians, weights, residuals):
        """``assemble`` in numpy: the blocks by einsum, scattered by bincount."""
        blocks, grads = [], []
        for J, w, r, sel in zip(jacobians, weights, residuals, self._sel):
            WJ = J * w[:, :, None]  # (F, n_r, c)
            blocks.append(np.einsum("fri,frj->fij", WJ, J).ravel()[sel])
            grads.append(np.einsum("fri,fr->fi", WJ, r).ravel())
        data = np.bincount(self._dest, weights=np.concatenate(blocks), minlength=self.nnz)
        gcol = np.concatenate(self._gcol)
        gval = np.concatenate(grads)
        ok = gcol >= 0
        g = np.bincount(gcol[ok], weights=gval[ok], minlength=self.n)
        return self.matrix(data), g


def symmetric_from_upper(U: sp.spmatrix) -> sp.csc_matrix:
    """The full symmetric matrix U + U^T - diag(U) of an upper triangle U (csc)."""
    U = sp.csc_matrix(U)
    return (U + sp.triu(U, 1, format="csc").T).tocsc()


def normal_equations(J, w) -> sp.csc_matrix:
    """H = J^T W J (csc) of a sparse Jacobian J (R, n) for row weights w (R,)."""
    Jw = sp.diags(w) @ J
    return (J.T @ Jw).tocsc()
