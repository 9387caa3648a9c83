"""Normal equations of many sparse variables plus a few dense parameters: sparse LU and Schur.

The state splits into ``x`` (F sparse columns: poses, crosses, depths) and ``c`` (P dense
columns: calibration parameters), with

    H = [[H_xx, H_xc], [H_cx, H_cc]],   H_xx (F, F) sparse,  H_xc (F, P),  H_cc (P, P)

The damped step ``(H + lambda D) [dx; dc] = -[g_x; g_c]`` (``D = diag(H)``, floored at
``1e-12 max(diag, 1)`` per block) is solved by one sparse factorisation of ``A_xx = H_xx +
lambda D_xx`` for the P + 1 right-hand sides ``[g_x, H_xc]``, then

    S_lambda = A_cc - H_xc^T A_xx^-1 H_xc,   dc = -S_lambda^-1 (g_c - H_xc^T A_xx^-1 g_x),
    dx = -A_xx^-1 (g_x + H_xc dc).

At lambda = 0, ``S = H_cc - H_xc^T H_xx^-1 H_xc`` is the marginal information of ``c``
(``SchurSystem.marginal_information``). ``DampedSchur`` is the Levenberg-Marquardt driver's
linear-solver part (ceilnav.estimation.lm) on a ``SchurSystem``; `survey solve --refine-calib`
uses it (survey.solve.refine_calib).

Example:
    >>> import numpy as np, scipy.sparse as sp
    >>> H = SchurSystem(sp.csc_matrix(np.diag([4.0, 3.0])), np.array([[1.0], [0.5]]),
    ...                 np.array([[2.0]]))
    >>> full = np.array([[4.0, 0.0, 1.0], [0.0, 3.0, 0.5], [1.0, 0.5, 2.0]])
    >>> dx = DampedSchur().prepare(H)(0.0, np.array([1.0, 2.0, 3.0]))
    >>> bool(np.allclose(full @ dx, [-1.0, -2.0, -3.0]))
    True
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu

from ceilnav.estimation.lm import SolveFailed


def factorize(A):
    """Sparse LU of a symmetric positive definite matrix: minimum degree on A^T + A, symmetric
    mode, no pivoting (SPD needs none; 3x less fill than partial pivoting)."""
    return splu(A.tocsc(), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                options=dict(SymmetricMode=True))


@dataclass
class SchurSystem:
    """H in blocks: Hxx (F, F) sparse csc, Hxc (F, P) dense, Hcc (P, P) dense."""

    Hxx: sp.csc_matrix
    Hxc: np.ndarray
    Hcc: np.ndarray

    def marginal_information(self) -> np.ndarray:
        """(P, P) S = H_cc - H_cx H_xx^-1 H_xc (the sparse variables marginalised)."""
        if self.Hxc.shape[1] == 0:
            return self.Hcc
        Y = factorize(self.Hxx).solve(self.Hxc)
        S = self.Hcc - self.Hxc.T @ Y
        return 0.5 * (S + S.T)


class DampedSchur:
    """The driver's linear-solver part for a SchurSystem; g = [g_x (F,), g_c (P,)]."""

    def prepare(self, H: SchurSystem):
        """solve(lam, g) -> [dx; dc] with (H + lam D) [dx; dc] = -g (raises SolveFailed)."""
        Hxx, Hxc, Hcc = H.Hxx, H.Hxc, H.Hcc
        F = Hxx.shape[0]
        dxd = Hxx.diagonal().copy()
        dxd = np.maximum(dxd, 1e-12 * max(dxd.max(), 1.0))
        dcd = np.maximum(np.diag(Hcc), 1e-12 * max(np.diag(Hcc).max(initial=0), 1.0))

        def solve(lam: float, g: np.ndarray) -> np.ndarray:
            gx, gc = g[:F], g[F:]
            try:
                lu = factorize((Hxx + sp.diags(lam * dxd)).tocsc())
            except RuntimeError as e:  # exactly singular
                raise SolveFailed(str(e)) from None
            Y = lu.solve(np.column_stack([gx, Hxc]))  # (F, P + 1)
            S = Hcc + np.diag(lam * dcd) - Hxc.T @ Y[:, 1:]
            try:
                dc = -np.linalg.solve(S, gc - Hxc.T @ Y[:, 0])
            except np.linalg.LinAlgError as e:
                raise SolveFailed(str(e)) from None
            dx = -(Y[:, 0] + Y[:, 1:] @ dc)
            return np.concatenate([dx, dc])

        return solve
