"""Marginal covariances from the Gauss-Newton information: Schur complement onto the crosses.

``landmark_marginals``: the parameters are ordered poses first. The pose block ``H_pp`` of the
information is block-tridiagonal (odometry links consecutive frames only; detections add to the
diagonal blocks), so it is factorised as a banded Cholesky (LAPACK ``pbtrf``, bandwidth 5), and
the crosses' marginal information is the Schur complement
``S = H_ll - H_lp H_pp^-1 H_pl`` (dense, 3M x 3M), whose inverse is the joint covariance of all
crosses, ``Sigma_ll = S^-1``; its 3x3 diagonal blocks go into the map. The pose marginals, when
asked for, are ``[H_pp^-1]_ii + X_i Sigma_ll X_i^T`` with ``X = H_pp^-1 H_pl``.

``block_marginals`` is the general fallback: selected columns of the inverse by a sparse LU.

At the optimum the estimate's covariance is ``Sigma = H^-1`` with ``H = J^T W J`` over the free
parameters (the gauge's fixed variables have none). Only the 3x3 diagonal blocks are needed: H is
factorised once (sparse LU) and solved for the unit columns of the wanted variables, a chunk of
columns at a time, keeping the diagonal blocks. Cost: one factorisation plus 3 solves per
variable; memory ``n_free * chunk`` doubles.

Example:
    >>> import numpy as np, scipy.sparse as sp
    >>> H = sp.csc_matrix(np.diag([4.0, 4.0, 1.0, 1.0, 1.0, 100.0]))
    >>> c = block_marginals(H, np.arange(6), [0, 1])
    >>> np.round(np.diag(c[0]), 4).tolist(), float(c[1][2, 2])
    ([0.25, 0.25, 1.0], 0.01)
"""

from __future__ import annotations

import numpy as np
from scipy.sparse.linalg import splu


def block_marginals(H, free, blocks, chunk_doubles: float = 2e7) -> np.ndarray:
    """(B, 3, 3) covariance blocks of variables ``blocks`` (indices of 3-parameter groups).

    H: (F, F) csc information over the parameters ``free`` (F,) (indices into the full vector,
    3 per variable). A variable whose parameters are not free gets a zero block.
    """
    blocks = np.asarray(blocks, int)
    out = np.zeros((len(blocks), 3, 3))
    if len(blocks) == 0:
        return out
    pos = np.full(int(free.max()) + 1 if len(free) else 1, -1)
    pos[free] = np.arange(len(free))
    cols = 3 * blocks[:, None] + np.arange(3)  # (B, 3) full parameter index
    inside = cols < len(pos)
    fc = np.where(inside, pos[np.minimum(cols, len(pos) - 1)], -1)
    ok = np.all(fc >= 0, axis=1)
    which = np.flatnonzero(ok)
    if len(which) == 0:
        return out
    lu = splu(H.tocsc(), permc_spec="MMD_AT_PLUS_A")
    nf = H.shape[0]
    per = max(1, int(chunk_doubles // (3 * nf)))
    for s in range(0, len(which), per):
        b = which[s:s + per]
        c = fc[b].ravel()  # (3 nb,)
        E = np.zeros((nf, len(c)))
        E[c, np.arange(len(c))] = 1.0
        X = lu.solve(E)
        blk = X[c].reshape(len(b), 3, len(b), 3)
        idx = np.arange(len(b))
        out[b] = blk[idx, :, idx, :]
    return 0.5 * (out + np.swapaxes(out, 1, 2))


def _banded_lower(Hpp, bw: int) -> np.ndarray:
    """LAPACK lower banded storage (bw + 1, n) of a symmetric sparse matrix."""
    n = Hpp.shape[0]
    ab = np.zeros((bw + 1, n))
    coo = Hpp.tocoo()
    low = coo.row >= coo.col
    r, c, v = coo.row[low], coo.col[low], coo.data[low]
    np.add.at(ab, (r - c, c), v)
    return ab


def landmark_marginals(H, n_pose_params: int, pose_blocks: bool = False,
                       chunk_doubles: float = 2e7):
    """(M, 3, 3) cross covariances (and (N', 3, 3) free-pose covariances, or None).

    H: csc information over the free parameters, the n_pose_params pose parameters first, the
    crosses' after (3 each). Falls back to ``block_marginals`` when H_pp is not banded.
    """
    from scipy.linalg import cho_solve_banded, cholesky_banded

    H = H.tocsc()
    npp = n_pose_params
    nl = H.shape[0] - npp
    Hpp, Hpl, Hll = H[:npp, :npp], H[:npp, npp:], H[npp:, npp:].toarray()
    coo = Hpp.tocoo()
    bw = int(np.max(np.abs(coo.row - coo.col))) if coo.nnz else 0
    if bw > 8:
        free = np.arange(H.shape[0])
        lc = block_marginals(H, free, npp // 3 + np.arange(nl // 3), chunk_doubles)
        pc = block_marginals(H, free, np.arange(npp // 3), chunk_doubles) if pose_blocks else None
        return lc, pc
    cb = cholesky_banded(_banded_lower(Hpp, bw), lower=True)
    per = max(1, int(chunk_doubles // max(npp, 1)))
    S = Hll.copy()
    Hpl = Hpl.tocsc()
    for s in range(0, nl, per):
        B = Hpl[:, s:s + per].toarray()
        X = cho_solve_banded((cb, True), B)
        S[:, s:s + per] -= Hpl.T @ X
    S = 0.5 * (S + S.T)
    Sig = np.linalg.inv(S)
    Sig = 0.5 * (Sig + Sig.T)
    m = nl // 3
    idx = 3 * np.arange(m)[:, None] + np.arange(3)
    lc = Sig[idx[:, :, None], idx[:, None, :]]
    pc = None
    if pose_blocks:
        npose = npp // 3
        pc = np.zeros((npose, 3, 3))
        rows_per = max(3, 3 * int(chunk_doubles // max(npp, 1) // 3))
        HplT = Hpl.T.tocsr()
        for s in range(0, npp, rows_per):
            e = min(npp, s + rows_per)
            E = np.zeros((npp, e - s))
            E[np.arange(s, e), np.arange(e - s)] = 1.0
            Y = cho_solve_banded((cb, True), E)  # columns s..e of H_pp^-1
            Xt = HplT @ Y  # (nl, e - s): rows s..e of X, transposed
            blk = Y[s:e] + Xt.T @ Sig @ Xt
            k = (e - s) // 3
            ii = 3 * np.arange(k)[:, None] + np.arange(3)
            pc[s // 3:s // 3 + k] = blk[ii[:, :, None], ii[:, None, :]]
        pc = 0.5 * (pc + np.swapaxes(pc, 1, 2))
    return lc, pc
