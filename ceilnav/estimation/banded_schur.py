"""Normal equations of poses in a chain plus a few dense parameters: banded Cholesky and Schur.

H = [[A, B], [B^T, C]]: A (3N, 3N) the poses, banded (a detection touches one pose, an
odometry factor two consecutive ones: bandwidth 5); C (P, P) the calibration, dense. With the
banded Cholesky factor of A and the Schur complement ``S = C - B^T A^-1 B``:

    x_c = S^-1 (y_c - B^T A^-1 y_p),     x_p = A^-1 (y_p - B x_c)

``S`` is also the calibration's marginal information (poses marginalised; calib.ceiling
.observability). ``DampedBlock`` is the Levenberg-Marquardt driver's linear-solver part
(ceilnav.estimation.lm) on it: ``H + lambda D`` with ``D = diag(H)``, zeros replaced by 1.

Example:
    >>> import numpy as np, scipy.sparse as sp
    >>> H = sp.csr_matrix(np.array([[4.0, 1.0, 0.5], [1.0, 3.0, 0.2], [0.5, 0.2, 2.0]]))
    >>> x = BlockSolver(H, 2, band=1).solve(np.array([1.0, 2.0, 3.0]))
    >>> bool(np.allclose(H @ x, [1.0, 2.0, 3.0]))
    True
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

from ceilnav.estimation.lm import SolveFailed


class BlockSolver:
    """Solves ``H x = y`` by its structure (module doc): H (n_pose + P, n_pose + P) sparse,
    its pose block A banded with half-bandwidth ``band``; ``S`` (P, P) the Schur complement."""

    def __init__(self, H, n_pose: int, band: int = 5):
        H = sp.csr_matrix(H)
        A = H[:n_pose, :n_pose].todia()
        ab = np.zeros((band + 1, n_pose))
        for k in range(band + 1):  # upper form: ab[band - k, j] = A[j - k, j]
            d = A.diagonal(k)
            ab[band - k, k:] = d
        self.cho = sla.cholesky_banded(ab, lower=False)
        self.n = n_pose
        self.B = H[:n_pose, n_pose:].toarray()
        C = H[n_pose:, n_pose:].toarray()
        self.AiB = sla.cho_solve_banded((self.cho, False), self.B) if self.B.size else self.B
        S = C - self.B.T @ self.AiB
        self.S = 0.5 * (S + S.T)

    def solve(self, y):
        y = np.asarray(y, float)
        yp, yc = y[:self.n], y[self.n:]
        z = sla.cho_solve_banded((self.cho, False), yp)
        if self.B.shape[1] == 0:
            return z
        xc = np.linalg.solve(self.S, yc - self.B.T @ z)
        return np.concatenate([z - self.AiB @ xc, xc])


class DampedBlock:
    """The driver's linear-solver part for a full sparse H whose first n_pose columns are the
    banded pose block (``BlockSolver``)."""

    def __init__(self, n_pose: int, band: int = 5):
        self.n_pose, self.band = int(n_pose), int(band)

    def prepare(self, H):
        """solve(lam, g) -> dx with (H + lam D) dx = -g (raises SolveFailed)."""
        diag = H.diagonal()
        diag = np.where(diag > 0, diag, 1.0)

        def solve(lam: float, g: np.ndarray) -> np.ndarray:
            A = H + sp.diags(lam * diag)
            try:
                return -BlockSolver(A, self.n_pose, self.band).solve(g)
            except (np.linalg.LinAlgError, ValueError) as e:
                raise SolveFailed(str(e)) from None

        return solve
