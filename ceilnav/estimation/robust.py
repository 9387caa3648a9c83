"""The Huber loss on whitened residual norms, and its IRLS weight (one convention for all solves).

For a whitened residual of norm ``x`` and threshold ``k`` (in sigmas):

    rho(x) = x^2 / 2              for |x| <= k
    rho(x) = k |x| - k^2 / 2      for |x| >  k         (GTSAM's form; rho'(x) = x inside)
    w(x)   = rho'(x) / x = 1 inside, k / |x| outside

so a cost ``F = sum rho(|r_k|) + 1/2 sum |e|^2`` has the gradient ``J^T W r`` and the
Gauss-Newton information ``J^T W J`` of iteratively reweighted least squares. Every solve in
ceilnav, calib and survey states its cost in this convention; `calib ceiling` reports twice it
(``sum |r|^2``, ``calib.ceiling.solve.Solution.cost``), an exact scaling that changes no step,
acceptance or tolerance.

Example:
    >>> import numpy as np
    >>> x = np.array([1.0, 4.0])
    >>> huber_rho(x, 3.0).tolist(), huber_weight(x, 3.0).tolist()
    ([0.5, 7.5], [1.0, 0.75])
"""

from __future__ import annotations

import numpy as np


def huber_rho(x, k):
    """Huber loss (same shape as x) of residual norms x: x^2/2 inside k, k|x| - k^2/2 outside."""
    x = np.abs(x)
    return np.where(x <= k, 0.5 * x * x, k * x - 0.5 * k * k)


def huber_weight(x, k):
    """IRLS weight rho'(x)/x (same shape as x) of the Huber loss: 1 inside k, k/|x| outside."""
    x = np.abs(x)
    return np.where(x <= k, 1.0, k / np.maximum(x, 1e-300))
