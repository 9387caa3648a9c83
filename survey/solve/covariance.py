"""Marginal covariances from the Gauss-Newton information: a reduced Schur complement.

At the optimum the estimate's covariance is ``Sigma = H^-1`` with ``H = J^T W J`` over the free
parameters (the gauge's fixed variables have none); the map file needs the diagonal blocks of the
crosses (3x3 of x, y, theta, or 4x4 with a solved height), the poses' on request.

``landmark_marginals``: the parameters are ordered poses first, then the map's (3 per cross, then
any heights). The pose block ``H_pp`` is banded (odometry links consecutive frames only). The
Schur complement onto the crosses, ``S = H_ll - H_lp H_pp^-1 H_pl``, is dense (the odometry chain
couples every pose with every other), and forming it with ``H_pp^-1 H_pl`` over the whole chain
costs ``3N x 3M`` dense work: 76 s at 50,000 frames and 2,000 crosses. Instead the chain is cut
into segments of ``L`` consecutive poses by *separator* poses (one pose, or as many as the band
needs). With the separators moved into the reduced set ``R = {separators, map parameters}``, the
interior block ``H_II`` is block-diagonal, one band per segment, so

    X_s = H_II,s^-1 H_I,s R_s          (only the columns R_s that touch segment s)
    S_R = H_RR - sum_s H_R_s I,s X_s    (sparse, |R| = 3M + 3N/L)

costs per segment ``3L x |R_s|``: linear in the drive. S_R is sparse (crosses couple only through
segments that see them both) and so is its LDL^T factor with a minimum-degree order (2e6
entries at 50,000 frames), so the entries of ``Sigma_RR = S_R^-1`` that are needed come from
Takahashi's selected-inverse recurrence on that pattern (``_selected_inverse``; dense LAPACK
``potrf`` + ``potri`` as the fallback). Its diagonal blocks go into the map. The
pose marginals, when asked for, are the separators' blocks of ``Sigma_RR`` and, inside segment s,
``[H_II,s^-1]_ii + [X_s Sigma_R_s R_s X_s^T]_ii``. This is the same algebra as the dense Schur
complement (``landmark_marginals_dense``, kept as the reference), with another elimination order.

``block_marginals`` is the general fallback: selected columns of the inverse by a sparse LU.
Only the 3x3 diagonal blocks are needed: H is factorised once (sparse LU) and solved for the unit
columns of the wanted variables, a chunk of columns at a time. Cost: one factorisation plus 3
solves per variable; memory ``n_free * chunk`` doubles.

Example:
    >>> import numpy as np, scipy.sparse as sp
    >>> H = sp.csc_matrix(np.diag([4.0, 4.0, 1.0, 1.0, 1.0, 100.0]))
    >>> c = block_marginals(H, np.arange(6), [0, 1])
    >>> np.round(np.diag(c[0]), 4).tolist(), float(c[1][2, 2])
    ([0.25, 0.25, 1.0], 0.01)
    >>> lc, _ = landmark_marginals(H, 3)
    >>> np.round(np.diag(lc[0]), 4).tolist()
    [1.0, 1.0, 0.01]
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
    out[ok] = inverse_blocks(H, fc[ok], chunk_doubles)
    return out


def inverse_blocks(H, cols, chunk_doubles: float = 2e7) -> np.ndarray:
    """(B, w, w) diagonal blocks ``[H^-1][cols_b, cols_b]`` by a sparse LU and chunked solves.

    H: (F, F) symmetric positive definite, sparse; cols (B, w) row indices, -1 for none (that
    row and column of the block are zero).
    """
    cols = np.asarray(cols, int).reshape(len(cols), -1)
    b_n, w = cols.shape
    out = np.zeros((b_n, w, w))
    if b_n == 0:
        return out
    lu = splu(H.tocsc(), permc_spec="MMD_AT_PLUS_A")
    nf = H.shape[0]
    per = max(1, int(chunk_doubles // (w * nf)))
    for s in range(0, b_n, per):
        c = cols[s:s + per]  # (nb, w)
        nb = len(c)
        have = c >= 0
        E = np.zeros((nf, nb * w))
        flat = np.flatnonzero(have.ravel())
        E[c.ravel()[flat], flat] = 1.0
        X = lu.solve(E).reshape(nf, nb, w)  # column (b, a): H^-1 e_{c[b, a]}
        rows = np.where(have, c, 0)
        blk = X[rows, np.arange(nb)[:, None], :]  # (nb, w rows, w cols)
        out[s:s + per] = blk * (have[:, :, None] & have[:, None, :])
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


def landmark_marginals_dense(H, n_pose_params: int, pose_blocks: bool = False,
                             chunk_doubles: float = 2e7):
    """The former method, kept as the reference: the dense Schur complement over the whole chain.

    (M, 3, 3) cross covariances (and (N', 3, 3) free-pose covariances, or None).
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


def _selected_inverse(S):
    """S^-1 (n, n) dense array, exact on the pattern of S's sparse factor, or None to go dense.

    S_R is sparse (crosses couple only through the segments that see them; 2 % at 50,000
    frames) and so is its factor: ``P S P^T = L D L^T`` (SuperLU, minimum degree on S, symmetric
    mode, no pivoting: ``U = D L^T``). Takahashi's recurrence gives the inverse ``Z`` on the
    pattern of L, from the last column back:
    ``Z[r, j] = -Z[r, r] l``, ``Z[j, j] = 1/d_j - l . Z[r, j]`` with ``r`` the rows below j in
    column j of L and ``l = L[r, j]``; the blocks the map needs (a cross's own parameters, a
    segment's reduced parameters) are cliques of S, hence in the pattern. Entries off the
    pattern are left at zero: read only those. Returned in the original order.
    """
    import scipy.sparse as sp

    n = S.shape[0]
    A = sp.csc_matrix(S)
    A.eliminate_zeros()
    lu = splu(A, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
              options=dict(SymmetricMode=True))
    if not np.array_equal(lu.perm_r, lu.perm_c):
        return None
    L = lu.L.tocsc()
    d = lu.U.diagonal()
    if np.any(~(d > 0)):
        raise np.linalg.LinAlgError("the reduced information is not positive definite: "
                                    "a variable is unconstrained")
    Z = np.zeros((n, n))
    ptr, ind, val = L.indptr, L.indices, L.data
    for j in range(n - 1, -1, -1):
        rows, vals = ind[ptr[j]:ptr[j + 1]], val[ptr[j]:ptr[j + 1]]
        below = rows > j
        r, l = rows[below], vals[below]
        if len(r):
            z = -Z[np.ix_(r, r)] @ l
            Z[r, j] = z
            Z[j, r] = z
            Z[j, j] = 1.0 / d[j] - l @ z
        else:
            Z[j, j] = 1.0 / d[j]
    p = lu.perm_c  # original index a sits at p[a]
    return Z[np.ix_(p, p)]


def _segment_length(n_poses: int, n_map: int) -> int:
    """Poses per segment: separators add about a tenth to the reduced set (3 N / L = 0.1 n_map)."""
    return int(np.clip(30 * n_poses // max(n_map, 30), 5, max(n_poses, 5)))


def _upper_take(U, r, c):
    """Entries (r, c) of a symmetric matrix of which only the upper triangle U is valid."""
    return U[np.minimum(r, c), np.maximum(r, c)]


def landmark_marginals(H, n_pose_params: int, pose_blocks: bool = False, map_blocks=None,
                       segment_poses: int | None = None, chunk_doubles: float = 2e7):
    """Map covariance blocks and (N', 3, 3) free-pose covariances (or None), see the module doc.

    H: (F, F) csc information over the free parameters, the n_pose_params pose parameters first
    (3 per pose), then the map's (nl = F - n_pose_params). map_blocks (B, w): indices into the map
    parameters, -1 for none (zero row and column); default the crosses, ``3 j + (0, 1, 2)`` for
    ``j < nl // 3``. Returns ((B, w, w), pose covariances or None). segment_poses: poses per
    segment (default ``_segment_length``). Falls back to ``inverse_blocks`` when H_pp is not banded.
    """
    H = H.tocsc()
    npp = int(n_pose_params)
    nl = H.shape[0] - npp
    if map_blocks is None:
        map_blocks = 3 * np.arange(nl // 3)[:, None] + np.arange(3)
    map_blocks = np.asarray(map_blocks, int).reshape(len(map_blocks), -1)
    have = map_blocks >= 0
    n_pose = npp // 3
    coo = H[:npp, :npp].tocoo()
    bw = int(np.max(np.abs(coo.row - coo.col))) if coo.nnz else 0
    if bw > 8:
        cols = np.where(have, npp + map_blocks, -1)
        lc = inverse_blocks(H, cols, chunk_doubles)
        pc = None
        if pose_blocks:
            pc = inverse_blocks(H, 3 * np.arange(n_pose)[:, None] + np.arange(3), chunk_doubles)
        return lc, pc
    # separators: sw whole poses after every L interior poses (sw covers the band)
    sw = max(1, -(-bw // 3))
    period = (segment_poses or _segment_length(n_pose, nl)) + sw
    pose_sep = (np.arange(n_pose) % period) >= period - sw  # (N',)
    S, cb, segs = _reduced_information(H, npp, pose_sep, period, bw, pose_blocks)
    Sig = _reduced_inverse(S)
    r = int(np.count_nonzero(pose_sep)) * 3 + np.where(have, map_blocks, 0)  # (B, w) in R
    lc = _upper_take(Sig, r[:, :, None], r[:, None, :]) * (have[:, :, None] & have[:, None, :])
    pc = _pose_marginals(Sig, pose_sep, cb, segs) if pose_blocks else None
    return 0.5 * (lc + np.swapaxes(lc, 1, 2)), pc


def _reduced_information(H, npp: int, pose_sep, period: int, bw: int, keep_segments: bool):
    """S_R (csc, over R = separator pose parameters then the map's), the banded Cholesky
    factor ``cb`` of H_II and, with ``keep_segments``, per segment ``(a, b, c, X_s)``: its rows
    a:b of I, the reduced parameters c that touch it and ``X_s = H_II,s^-1 H_I,s c``."""
    from scipy.linalg import cho_solve_banded, cholesky_banded
    import scipy.sparse as sp

    n_pose = len(pose_sep)
    is_sep = np.repeat(pose_sep, 3)
    I = np.flatnonzero(~is_sep)  # interior pose parameters (N_I,)
    R = np.r_[np.flatnonzero(is_sep), npp + np.arange(H.shape[0] - npp)]  # reduced set (N_R,)
    seg_of = np.arange(n_pose)[~pose_sep] // period  # segment of each interior pose
    bounds = 3 * np.searchsorted(seg_of, np.arange(seg_of[-1] + 2 if len(seg_of) else 1))
    H_RR = H[R][:, R].tocoo()
    tr, tc, tv = [H_RR.row], [H_RR.col], [H_RR.data]  # S_R's triplets: H_RR minus the segments'
    segs, cb = [], None
    if len(I):
        H_II = H[I][:, I]
        cb = cholesky_banded(_banded_lower(H_II, bw), lower=True)
        H_IR = H[I][:, R].tocsr()
        for a, b in zip(bounds[:-1], bounds[1:]):
            sub = H_IR[a:b]
            c = np.unique(sub.indices)  # reduced parameters that touch the segment
            B = sub[:, c].toarray()  # (n_s, |c|)
            X = cho_solve_banded((cb[:, a:b], True), B)  # H_II,s^-1 H_I,s R_s
            tr.append(np.repeat(c, len(c)))
            tc.append(np.tile(c, len(c)))
            tv.append(-(B.T @ X).ravel())
            if keep_segments:
                segs.append((a, b, c, X))
    nr = len(R)
    S = sp.csc_matrix((np.concatenate(tv), (np.concatenate(tr), np.concatenate(tc))),
                      shape=(nr, nr))  # duplicates summed
    return 0.5 * (S + S.T), cb, segs


def _reduced_inverse(S) -> np.ndarray:
    """S^-1 (dense; valid on S's factor pattern, or its upper triangle from the LAPACK fallback)."""
    from scipy.linalg.lapack import dpotrf, dpotri

    Sig = _selected_inverse(S)
    if Sig is not None:
        return Sig
    S = S.toarray()  # dense fallback
    U, info = dpotrf(S, lower=0, clean=0, overwrite_a=1)
    if info != 0:
        raise np.linalg.LinAlgError(f"the reduced information is not positive definite "
                                    f"(LAPACK potrf info {info}): a variable is unconstrained")
    Sig, info = dpotri(U, lower=0, overwrite_c=1)  # upper triangle of S^-1
    if info != 0:
        raise np.linalg.LinAlgError(f"inverting the reduced information failed (info {info})")
    return Sig


def _pose_marginals(Sig, pose_sep, cb, segs) -> np.ndarray:
    """(N', 3, 3) pose covariances: the separators' blocks of Sig, and inside segment s
    ``[H_II,s^-1]_ii + [X_s Sigma_cc X_s^T]_ii``."""
    from scipy.linalg import cho_solve_banded

    pc = np.zeros((len(pose_sep), 3, 3))
    sep_poses = np.flatnonzero(pose_sep)
    rs = 3 * np.arange(len(sep_poses))[:, None] + np.arange(3)
    pc[sep_poses] = _upper_take(Sig, rs[:, :, None], rs[:, None, :])
    int_poses = np.flatnonzero(~pose_sep)
    for a, b, c, X in segs:
        Y = cho_solve_banded((cb[:, a:b], True), np.eye(b - a))  # H_II,s^-1
        T = X @ _upper_take(Sig, c[:, None], c[None, :])  # (n_s, |c|)
        k = (b - a) // 3
        ii = 3 * np.arange(k)[:, None] + np.arange(3)
        blk = Y[ii[:, :, None], ii[:, None, :]] + np.einsum(
            "kac,kbc->kab", T.reshape(k, 3, -1), X.reshape(k, 3, -1))
        pc[int_poses[a // 3:b // 3]] = blk
    return 0.5 * (pc + np.swapaxes(pc, 1, 2))
