"""Compiled scatter of factor blocks into the normal equations (numba, ``cache=True``).

``scatter_normal`` is ``ceilnav.estimation.normal.NormalPattern.assemble`` written as a loop:
for each factor f and each kept pair (a, b) of its columns,
``data[dest[f, a, b]] += sum_r w_fr J_fra J_frb``, and ``g[col[f, a]] += sum_r w_fr J_fra r_fr``.
The numpy form (``assemble_numpy``) is its specification; tests/test_survey_normal.py checks they
agree to 1e-12.

Example:
    >>> import numpy as np
    >>> data, g = np.zeros(2), np.zeros(2)
    >>> J = np.array([[[1.0, 2.0]]]); w = np.ones((1, 1)); r = np.array([[0.5]])
    >>> dest = np.array([[[0, 1], [-1, 0]]])  # H00 (entry 0), H01 (entry 1); H11 lands on 0 too
    >>> scatter_normal(J, w, r, dest, np.array([[0, 1]]), data, g)
    >>> data.tolist(), g.tolist()
    ([5.0, 2.0], [0.5, 1.0])
"""

from __future__ import annotations

import numba


@numba.njit(cache=True)
def scatter_normal(J, w, r, dest, col, data, g):
    """Add factors' blocks to H's data and g (in place).

    J (F, n_r, c), w (F, n_r), r (F, n_r); dest (F, c, c) position in data of H[col a, col b]
    (-1: not stored: the lower triangle or a held column); col (F, c) parameter of each column
    (-1: held); data (nnz,), g (n,).
    """
    F, nr, c = J.shape
    for f in range(F):
        for a in range(c):
            if col[f, a] < 0:
                continue
            ga = 0.0
            for k in range(nr):
                ga += w[f, k] * J[f, k, a] * r[f, k]
            g[col[f, a]] += ga
            for b in range(c):
                d = dest[f, a, b]
                if d < 0:
                    continue
                s = 0.0
                for k in range(nr):
                    s += w[f, k] * J[f, k, a] * J[f, k, b]
                data[d] += s
