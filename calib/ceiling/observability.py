"""What the data determine: marginal covariances of the calibration parameters from the Jacobian.

At the solution, with the whitened (robust-weighted) Jacobian ``J`` split into pose columns
(3N) and calibration columns (P), the information is ``H = J^T J``; the poses are nuisance
parameters, so the calibration's marginal information is the Schur complement

    S = H_cc - H_cp H_pp^-1 H_pc            (P, P), covariance S^-1

computed with a banded Cholesky factor of the block-tridiagonal ``H_pp`` (``schur_information``,
ceilnav.estimation.banded_schur). The rest -- marginal sigmas, the greedy fixing of what is not
determined, the explanations -- is shared with `survey solve --refine-calib` and lives in
ceilnav.estimation.observability (re-exported here).

Example:
    S = schur_information(sol.J, n_frames)
    cov, sig = marginal_covariance(S, names, values)
    fixed = undetermined(S, names, values)   # names to fix, in order
"""

from __future__ import annotations

from ceilnav.estimation.banded_schur import BlockSolver
from ceilnav.estimation.observability import (EXPLAIN, _normalized_cov, marginal_covariance,
                                              undetermined)

__all__ = ["schur_information", "marginal_covariance", "undetermined", "EXPLAIN",
           "_normalized_cov"]


def schur_information(J, n_frames: int):
    """(P, P) marginal information of the calibration columns of J (poses marginalised)."""
    return BlockSolver(J.T @ J, 3 * n_frames).S
