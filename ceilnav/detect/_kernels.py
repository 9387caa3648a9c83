"""Compiled inner loops of the cross detector: candidate blobs and refinement (numba, ``cache=True``).

A frame has a handful of candidates; written as numpy calls on small arrays, a refinement pass
costs about 150 calls (~1.7 ms) whatever their number. These kernels are the same formulas as
loops, compiled. Their specifications are the ``_reference_*`` functions in tests/test_detect.py and
tests/test_detect_search.py (numpy, or OpenCV for the blob labelling, distances and openings),
which check that they agree to 1e-9 px:

=======================  ============================================================================
kernel                    what
=======================  ============================================================================
``sample_bilinear``       bilinear grey levels at points, the border replicated (cv2 BORDER_REPLICATE)
``edge_points``           side-edge profiles of every candidate: 50 % crossing, contrast, median gate
``fit_bars``              each bar as two parallel lines, 3 robust passes (3 sigma_MAD), refine.py step 2
``tip_profiles``          the 50 % crossing along each arm's midline (half-lengths) and runs without a tip
``table_bilinear``        bilinear interpolation in a table (fitspace.py's raw -> fit table, from mrcal)
``bar_centres``           the centre, bar perpendicularity and arm direction from the two bars
``symmetric_angle``       ``camera.symmetric_arm_angle`` of the raw arm directions
``arm_lengths``           the median half-length and which tips agree with it
``pass_scales``           raw px per fit unit, residual, sigma, width and the tip-profile range
``pass_checks``           the checks that a candidate is a cross, and its score
``pass_fit``              a pass's steps 1-2 in one call: edge_points, table, fit_bars, bar_centres
``pass_finish``           a pass's step 3 and checks in one call: angle, scales, tips, arm_lengths, checks
``duplicates``            estimates within half an arm width of a better one (refine.py, first pass)
``pass_update``           between passes: which candidates are final, what the others start from
``suppress``              the detections kept by duplicate suppression (detector.py)
``mask_runs``             a mask's runs and their 8-connected components (union-find; word scan)
``mask_blobs``            every blob of cross extent: box, area, pixels, distances and estimate
``component_estimates``   labelling (8-connected) and the estimate of each component of cross size
``chamfer_dt``            cv2.distanceTransform(DIST_L2, 5) of a zero-padded mask, bit for bit
``half_level_mask``       the mask's pixels above half its 90th-percentile top-hat value (split)
``binary_open``           the opening of a 0/1 mask by a square (cv2.erode, cv2.dilate), bit for bit
``split_estimates``       the estimates of the cross-like parts of a blob that is not one cross
``candidate_search``      the candidate search after the mask: blobs, lone crosses, splits
``blob_estimate``         a candidate blob's centre, arm angle, width and length (candidates.py)
=======================  ============================================================================

No lens model here: raw pixels -> fit space is a table of mrcal unprojections built by
``ceilnav.detect.fitspace`` (passed in), and fit -> raw (``FitSpace.to_raw``, mrcal.project) runs
between ``pass_fit`` and ``pass_finish``. Arrays: K candidates, 4 arms (direction phi + a pi/2),
2 sides (+ then -, normal n = (-sin, cos) of the arm), T profiles per side, S samples per profile.

``error_model="numpy"``: a division by zero gives inf or NaN as in the numpy forms, not an
exception. Compiled code is cached in ``__pycache__`` beside this file (NUMBA_CACHE_DIR moves it); a first
use with an empty cache compiles for several seconds, later processes load it (``warm_up``).

Example:
    >>> import numpy as np
    >>> img = np.arange(12, dtype=np.uint8).reshape(3, 4)
    >>> sample_bilinear(img, np.array([[1.5, 1.0], [-3.0, 0.0]])).tolist()   # (x, y)
    [5.5, 0.0]
"""

from __future__ import annotations

import math

import numba
import numpy as np

_QUARTER = math.pi / 2


@numba.njit(cache=True, error_model="numpy")
def _bilinear(img, x, y):
    h, w = img.shape
    if not (x == x):  # NaN: sample far outside (the border pixel, as cv2.remap does)
        x = -10.0
    if not (y == y):
        y = -10.0
    x = min(max(x, 0.0), w - 1.0)
    y = min(max(y, 0.0), h - 1.0)
    j, i = min(int(x), w - 2), min(int(y), h - 2)
    fx, fy = x - j, y - i
    a = (1.0 - fx) * img[i, j] + fx * img[i, j + 1]
    b = (1.0 - fx) * img[i + 1, j] + fx * img[i + 1, j + 1]
    return (1.0 - fy) * a + fy * b


@numba.njit(cache=True, error_model="numpy", inline="always")
def _bilinear_inside(flat, w, x, y):
    """``_bilinear`` at a point with 0 <= x <= w - 2 and 0 <= y <= h - 2 of the image flat (h w,)
    (C order, w columns): no clamping, unsigned indices (no negative-index checks)."""
    j, i = int(x), int(y)
    fx, fy = x - j, y - i
    p = np.uintp(i * w + j)
    a = (1.0 - fx) * flat[p] + fx * flat[p + np.uintp(1)]
    b = (1.0 - fx) * flat[p + np.uintp(w)] + fx * flat[p + np.uintp(w + 1)]
    return (1.0 - fy) * a + fy * b


@numba.njit(cache=True, error_model="numpy")
def sample_bilinear(img, pts):
    """(N,) bilinear samples of a 2-D uint8 image (h >= 2, w >= 2) at points pts (N, 2) = (x, y).

    Outside the image the border is replicated (the point clamped to the image); NaN counts as
    outside. Exact float arithmetic (cv2.remap rounds the weights to 1/32 and the result to uint8).
    """
    n = pts.shape[0]
    out = np.empty(n)
    for k in range(n):
        out[k] = _bilinear(img, pts[k, 0], pts[k, 1])
    return out


@numba.njit(cache=True, error_model="numpy")
def _inside(x, y, w, h):
    return x >= 0.0 and x <= w - 1.0 and y >= 0.0 and y <= h - 1.0


@numba.njit(cache=True, error_model="numpy")
def _crossing(f, n, thr):
    """(index as float, found) of the first fall of f[:n] below thr, linearly interpolated."""
    i = 0
    while i < n and not (f[i] < thr):
        i += 1
    found = 0 < i < n
    if i >= n:
        i = 0
    i = max(i, 1)
    f1, f2 = f[i - 1], f[i]
    den = f1 - f2
    if abs(den) < 1e-6:
        den = 1e-6
    frac = min(max((f1 - thr) / den, 0.0), 1.0)
    return i - 1 + frac, found


@numba.njit(cache=True, error_model="numpy", inline="always")
def _before(a, b):
    """a < b in np.sort's order (NaN last)."""
    return a < b or (b != b and a == a)


@numba.njit(cache=True, error_model="numpy")
def _lower_median(buf, n):
    """Lower median of buf[:n] (NaN if n == 0): the sorted value at (n - 1) // 2 (np.sort's
    order, NaN last), by quickselect in place (buf[:n] is reordered; no allocation)."""
    if n == 0:
        return np.nan
    k = (n - 1) // 2
    lo, hi = 0, n - 1
    while lo < hi:
        pivot = buf[(lo + hi) // 2]
        i, j = lo, hi
        while i <= j:
            while _before(buf[i], pivot):
                i += 1
            while _before(pivot, buf[j]):
                j -= 1
            if i <= j:
                buf[i], buf[j] = buf[j], buf[i]
                i += 1
                j -= 1
        if k <= j:
            hi = j
        elif k >= i:
            lo = i
        else:
            break
    return buf[k]


@numba.njit(cache=True, error_model="numpy")
def edge_points(img, sign, c, phi, W, L, T, S, min_contrast):
    """Side-edge points of every candidate (refine.py step 1).

    c (K, 2), phi, W, L (K,): centre, arm angle, width, length (raw px); T profiles per side, S
    samples per profile. Per candidate: margin ``m = 1.5 + 0.15 W``, profile positions t from
    ``W/2 + m`` to ``max(L/2 - m, W/2 + m + 1)``, offsets s from ``-W/2 + 0.5`` over
    ``0.9 W + 2.5`` from the expected edge along the outward normal; f = sign * bilinear samples;
    inner/outer levels: means of the first/last 3 samples; edge at the 50 % crossing. An edge is
    valid when crossed (not at the first sample), with contrast >= min_contrast, both profile ends
    inside the image, and within max(1.5, 0.2 W) of the lower median of its side of its arm.
    Only the samples the result depends on are taken: the first and last 3, and the others up to
    the first one below the 50 % level.

    Returns E (K, 4, 2, T, 2) raw edge points, valid (K, 4, 2, T) bool, and the lower medians over
    the valid profiles of the inner and outer levels (K,) (NaN without any).
    """
    K = c.shape[0]
    h, w = img.shape
    flat = img.ravel()
    E = np.empty((K, 4, 2, T, 2))
    valid = np.zeros((K, 4, 2, T), np.bool_)
    lin = np.empty(K)
    lout = np.empty(K)
    f = np.empty(S)
    se = np.empty(T)
    buf = np.empty(T)
    inn = np.empty(8 * T)
    outr = np.empty(8 * T)
    inner_k = np.empty((4, 2, T))
    outer_k = np.empty((4, 2, T))
    sv = np.empty(S)  # sample offsets along a profile
    for k in range(K):
        Wk = W[k]
        m = 1.5 + 0.15 * Wk
        t0 = Wk / 2 + m
        t1 = max(L[k] / 2 - m, Wk / 2 + m + 1.0)
        s_len = 0.9 * Wk + 2.5
        s0 = -0.5 * Wk + 0.5
        step = s_len / (S - 1)
        gate = max(1.5, 0.2 * Wk)
        for i in range(S):
            sv[i] = s0 + s_len * (i / (S - 1))
        for a in range(4):
            ang = phi[k] + _QUARTER * a
            dx, dy = math.cos(ang), math.sin(ang)
            nx, ny = -dy, dx
            for sd in range(2):
                side = 1.0 if sd == 0 else -1.0
                ox, oy = side * nx, side * ny
                for j in range(T):
                    t = t0 + (t1 - t0) * (j / (T - 1))
                    bx = c[k, 0] + t * dx + side * (Wk / 2) * nx
                    by = c[k, 1] + t * dy + side * (Wk / 2) * ny
                    # the levels from the first and last 3 samples, then samples up to the
                    # first one below the 50 % level only (the rest would not be used); a
                    # profile inside the image needs no clamping (the same arithmetic)
                    xa, ya = bx + s0 * ox, by + s0 * oy
                    xb, yb = bx + (s0 + s_len) * ox, by + (s0 + s_len) * oy
                    fast = (min(xa, xb) >= 0.0 and max(xa, xb) <= w - 2.0
                            and min(ya, yb) >= 0.0 and max(ya, yb) <= h - 2.0)
                    for i in (0, 1, 2, S - 3, S - 2, S - 1):
                        s = sv[i]
                        if fast:
                            f[i] = sign * _bilinear_inside(flat, w, bx + s * ox, by + s * oy)
                        else:
                            f[i] = sign * _bilinear(img, bx + s * ox, by + s * oy)
                    inner = (f[0] + f[1] + f[2]) / 3.0
                    outer = (f[S - 3] + f[S - 2] + f[S - 1]) / 3.0
                    thr = 0.5 * (inner + outer)
                    i = 0
                    while i < S:
                        if 3 <= i < S - 3:
                            s = sv[i]
                            if fast:
                                f[i] = sign * _bilinear_inside(flat, w, bx + s * ox, by + s * oy)
                            else:
                                f[i] = sign * _bilinear(img, bx + s * ox, by + s * oy)
                        if f[i] < thr:
                            break
                        i += 1
                    idx, found = _crossing(f, min(i + 1, S), thr)
                    found = found and i < S
                    ok = (found and inner - outer >= min_contrast
                          and _inside(bx + s0 * ox, by + s0 * oy, w, h)
                          and _inside(bx + (s0 + s_len) * ox, by + (s0 + s_len) * oy, w, h))
                    se[j] = s0 + idx * step
                    valid[k, a, sd, j] = ok
                    inner_k[a, sd, j] = inner
                    outer_k[a, sd, j] = outer
                    E[k, a, sd, j, 0] = bx + se[j] * ox
                    E[k, a, sd, j, 1] = by + se[j] * oy
                nb = 0
                for j in range(T):
                    if valid[k, a, sd, j]:
                        buf[nb] = se[j]
                        nb += 1
                med = _lower_median(buf, nb)
                for j in range(T):
                    if valid[k, a, sd, j] and not (abs(se[j] - med) <= gate):
                        valid[k, a, sd, j] = False
        nv = 0
        for a in range(4):
            for sd in range(2):
                for j in range(T):
                    if valid[k, a, sd, j]:
                        inn[nv] = inner_k[a, sd, j]
                        outr[nv] = outer_k[a, sd, j]
                        nv += 1
        lin[k] = _lower_median(inn, nv)
        lout[k] = _lower_median(outr, nv)
    return E, valid, lin, lout


@numba.njit(cache=True, error_model="numpy")
def fit_bars(X, valid):
    """Each bar of each candidate as two parallel lines in fit space (refine.py step 2).

    X (K, 4, 2, T, 2) edge points in fit space, valid (K, 4, 2, T). Bar b holds arms b and b + 2;
    its line + is arm b side + and arm b + 2 side -, its line - the other two. Per bar: common
    normal n = minor axis of the scatter pooled about each line's mean (closed form), offsets
    ``off = n . mean`` with n oriented so that off+ >= off-; two reweighting rounds keep the points
    with |r| < max(3 sigma_MAD, 0.15) (sigma_MAD = 1.4826 x lower median |r| over the candidate's
    points of the round before; a bar that would keep under a quarter of its points uses its own).

    Returns n (K, 2, 2), off (K, 2, 2), cnt (K, 2, 2) inlier counts per line, and per candidate
    sum of r^2 over the inliers (K,).
    """
    K, T = X.shape[0], X.shape[3]
    M = 2 * T
    n_out = np.empty((K, 2, 2))
    off_out = np.empty((K, 2, 2))
    cnt_out = np.empty((K, 2, 2))
    ssr = np.empty(K)
    G = np.zeros((2, 2, M, 2))
    V = np.zeros((2, 2, M), np.bool_)
    w = np.zeros((2, 2, M))
    r = np.zeros((2, 2, M))
    buf = np.empty(4 * M)
    bufb = np.empty(2 * M)
    nb_ = np.empty((2, 2))
    off = np.empty((2, 2))
    mx, my = np.empty(2), np.empty(2)
    for k in range(K):
        for b in range(2):
            for ln in range(2):
                for hh in range(2):
                    a = b + 2 * hh
                    sd = hh if ln == 0 else 1 - hh
                    for j in range(T):
                        i = hh * T + j
                        v = valid[k, a, sd, j]
                        V[b, ln, i] = v
                        w[b, ln, i] = 1.0 if v else 0.0
                        G[b, ln, i, 0] = X[k, a, sd, j, 0] if v else 0.0
                        G[b, ln, i, 1] = X[k, a, sd, j, 1] if v else 0.0
        for it in range(3):
            for b in range(2):
                c00 = c01 = c11 = 0.0
                for ln in range(2):
                    cnt = sx = sy = 0.0
                    for i in range(M):
                        cnt += w[b, ln, i]
                        sx += w[b, ln, i] * G[b, ln, i, 0]
                        sy += w[b, ln, i] * G[b, ln, i, 1]
                    d = max(cnt, 1.0)
                    mx[ln], my[ln] = sx / d, sy / d
                    for i in range(M):
                        ex, ey = G[b, ln, i, 0] - mx[ln], G[b, ln, i, 1] - my[ln]
                        c00 += w[b, ln, i] * ex * ex
                        c01 += w[b, ln, i] * ex * ey
                        c11 += w[b, ln, i] * ey * ey
                am = 0.5 * math.atan2(2 * c01, c00 - c11)
                nx, ny = -math.sin(am), math.cos(am)
                o0, o1 = nx * mx[0] + ny * my[0], nx * mx[1] + ny * my[1]
                if o0 < o1:
                    nx, ny, o0, o1 = -nx, -ny, -o0, -o1
                nb_[b, 0], nb_[b, 1] = nx, ny
                off[b, 0], off[b, 1] = o0, o1
                for ln in range(2):
                    for i in range(M):
                        r[b, ln, i] = nx * G[b, ln, i, 0] + ny * G[b, ln, i, 1] - off[b, ln]
            if it == 2:
                break
            na = 0
            for b in range(2):
                for ln in range(2):
                    for i in range(M):
                        if w[b, ln, i] > 0:
                            buf[na] = abs(r[b, ln, i])
                            na += 1
            mad = 1.4826 * _lower_median(buf, na)
            thr_all = max(3 * (mad if math.isfinite(mad) else 1.0), 0.15)
            for b in range(2):
                nbar = 0
                nv = 0
                kept = 0
                for ln in range(2):
                    for i in range(M):
                        if w[b, ln, i] > 0:
                            bufb[nbar] = abs(r[b, ln, i])
                            nbar += 1
                        if V[b, ln, i]:
                            nv += 1
                            if abs(r[b, ln, i]) < thr_all:
                                kept += 1
                thr = thr_all
                if kept < 0.25 * max(nv, 1):
                    mb = 1.4826 * _lower_median(bufb, nbar)
                    thr = max(3 * (mb if math.isfinite(mb) else 1.0), 0.15)
                for ln in range(2):
                    for i in range(M):
                        w[b, ln, i] = 1.0 if (V[b, ln, i] and abs(r[b, ln, i]) < thr) else 0.0
        s2 = 0.0
        for b in range(2):
            n_out[k, b, 0], n_out[k, b, 1] = nb_[b, 0], nb_[b, 1]
            for ln in range(2):
                off_out[k, b, ln] = off[b, ln]
                cnt = 0.0
                for i in range(M):
                    cnt += w[b, ln, i]
                    s2 += w[b, ln, i] * r[b, ln, i] * r[b, ln, i]
                cnt_out[k, b, ln] = cnt
        ssr[k] = s2
    return n_out, off_out, cnt_out, ssr


@numba.njit(cache=True, error_model="numpy")
def tip_profiles(img, sign, uv, theta, r_min, r_max, R, thr):
    """Half-lengths along each arm's midline (refine.py step 3).

    uv (K, 2) centre, theta (K,) arm angle (arm a along theta + a pi/2), R samples from r_min to
    r_max (K,) along each arm, f = sign * bilinear samples; the half-length is the 50 % crossing
    of thr (K,). Returns half (K, 4), found (K, 4) (crossed, not at the first sample, tip inside
    the image), cont (K, 4): never below thr out to r_max, the last sample inside the image, and
    the tips uv + half (cos, sin)(theta + a pi/2) (K, 4, 2).
    """
    K = uv.shape[0]
    h, w = img.shape
    half = np.empty((K, 4))
    found = np.zeros((K, 4), np.bool_)
    cont = np.zeros((K, 4), np.bool_)
    tip = np.empty((K, 4, 2))
    f = np.empty(R)
    for k in range(K):
        for a in range(4):
            ang = theta[k] + _QUARTER * a
            dx, dy = math.cos(ang), math.sin(ang)
            below = False
            for i in range(R):
                rr = r_min[k] + (r_max[k] - r_min[k]) * (i / (R - 1))
                f[i] = sign * _bilinear(img, uv[k, 0] + rr * dx, uv[k, 1] + rr * dy)
                if f[i] < thr[k]:
                    below = True
            ti, fd = _crossing(f, R, thr[k])
            hk = r_min[k] + ti * ((r_max[k] - r_min[k]) / (R - 1))
            half[k, a] = hk
            tip[k, a, 0], tip[k, a, 1] = uv[k, 0] + hk * dx, uv[k, 1] + hk * dy
            found[k, a] = fd and _inside(uv[k, 0] + hk * dx, uv[k, 1] + hk * dy, w, h)
            cont[k, a] = (not below) and _inside(uv[k, 0] + r_max[k] * dx, uv[k, 1] + r_max[k] * dy,
                                                 w, h)
    return half, found, cont, tip


@numba.njit(cache=True, error_model="numpy")
def blob_estimate(roi, dt):
    """(cx, cy, phi, W, L) of a blob given as a 0/1 uint8 ROI (h, w) with its distances dt (h, w).

    candidates.py: the centre is the mean of the pixels at most 0.5 deeper than the deepest; the
    arm angle ``phi = arg(sum over the blob of (dx + i dy)^4 / r^2) / 4`` modulo pi/2 (weights r^2
    on exp(4i phi)); ``L = 2 max(max(|u|, |v|)) + 1`` in the arm frame; W from the area
    ``A = 2 L W - W^2``, i.e. ``W = L - sqrt(max(L^2 - A, 0))``. ROI coordinates.
    """
    h, w = roi.shape
    dmax = -np.inf
    for i in range(h):
        for j in range(w):
            if dt[i, j] > dmax:
                dmax = dt[i, j]
    return _blob_estimate_deepest(roi, dt, dmax)


@numba.njit(cache=True, error_model="numpy")
def _blob_estimate_deepest(roi, dt, dmax):
    """``blob_estimate`` given the deepest distance dmax = max(dt)."""
    h, w = roi.shape
    lim = dmax - 0.5
    sx = sy = 0.0
    nt = 0
    for i in range(h):
        for j in range(w):
            if dt[i, j] >= lim:
                sx += j
                sy += i
                nt += 1
    cx, cy = sx / nt, sy / nt
    sa = sb = 0.0
    na = 0
    for i in range(h):
        for j in range(w):
            if roi[i, j]:
                dx, dy = j - cx, i - cy
                a, b = dx * dx - dy * dy, 2 * dx * dy  # r^2 cos 2phi, r^2 sin 2phi
                r2 = max(dx * dx + dy * dy, 1e-12)
                sa += (a * a - b * b) / r2
                sb += 2 * a * b / r2
                na += 1
    phi = (math.atan2(sb, sa) / 4) % _QUARTER
    c, s = math.cos(phi), math.sin(phi)
    ext = 0.0
    for i in range(h):
        for j in range(w):
            if roi[i, j]:
                dx, dy = j - cx, i - cy
                ext = max(ext, abs(c * dx + s * dy), abs(-s * dx + c * dy))
    L = ext * 2 + 1
    W = L - math.sqrt(max(L * L - na, 0.0))
    return cx, cy, phi, W, L


# OpenCV's DIST_L2 5x5 chamfer weights (float32, as cv2's float path adds them)
_DT_HV, _DT_DIAG, _DT_LONG = np.float32(1.0), np.float32(1.4), np.float32(2.1969)
_DT_FAR = np.float32(1e30)


@numba.njit(cache=True, error_model="numpy")
def chamfer_dt(m):
    """(h, w) float32 distance of each pixel of a 0/1 uint8 mask to the nearest 0, the mask
    surrounded by a ring of zeros: ``cv2.distanceTransform(pad(m, 0), DIST_L2, 5)`` (the 5x5
    chamfer, steps 1, 1.4 and 2.1969 added in float32, a forward and a backward raster pass),
    bit for bit.

    The mask sits in a zero temp with a 3-pixel border (cv2's 2-pixel "far" border beyond the
    zero ring would only ever offer a 2.1969 step where the ring offers 1 or 1.4, so zeros there
    change nothing); flat unsigned indices (no negative-index checks).
    """
    out = np.empty(m.shape, np.float32)
    _chamfer_into(m, out)
    return out


@numba.njit(cache=True, error_model="numpy")
def _chamfer_into(m, out):
    """``chamfer_dt(m)`` written into out (h, w) float32; returns its maximum."""
    h, w = m.shape
    W6 = w + 6
    t = np.zeros((h + 6) * W6, np.float32)
    for i in range(h):
        for j in range(w):
            if m[i, j] != 0:
                t[np.uintp((i + 3) * W6 + j + 3)] = _DT_FAR
    o1, o2 = np.uintp(W6), np.uintp(2 * W6)
    u1, u2 = np.uintp(1), np.uintp(2)
    for i in range(h):  # forward pass
        base = np.uintp((i + 3) * W6 + 3)
        for j in range(w):
            p = base + np.uintp(j)
            if t[p] == 0:
                continue
            t0 = min(t[p - o2 - u1], t[p - o2 + u1], t[p - o1 - u2], t[p - o1 + u2]) + _DT_LONG
            t0 = min(t0, min(t[p - o1 - u1], t[p - o1 + u1]) + _DT_DIAG)
            t0 = min(t0, min(t[p - o1], t[p - u1]) + _DT_HV)
            t[p] = t0
    dmax = np.float32(-np.inf)
    for i in range(h - 1, -1, -1):  # backward pass
        base = np.uintp((i + 3) * W6 + 3)
        for j in range(w - 1, -1, -1):
            p = base + np.uintp(j)
            t0 = t[p]
            if t0 > _DT_HV:
                t0 = min(t0, min(t[p + o2 + u1], t[p + o2 - u1], t[p + o1 + u2],
                                 t[p + o1 - u2]) + _DT_LONG)
                t0 = min(t0, min(t[p + o1 + u1], t[p + o1 - u1]) + _DT_DIAG)
                t0 = min(t0, min(t[p + o1], t[p + u1]) + _DT_HV)
                t[p] = t0
            out[i, j] = t0
            dmax = max(dmax, t0)
    return dmax


@numba.njit(cache=True, error_model="numpy")
def half_level_mask(top, m):
    """(h, w) 0/1 uint8: the pixels of a 0/1 mask m whose uint8 top (h, w) is above half the
    value at rank ``int(0.9 (n - 1))`` (ascending) of top over the n pixels of the mask
    (candidates.py's split at half the blob's contrast; a 256-bin histogram gives the rank)."""
    h, w = m.shape
    hist = np.zeros(256, np.int64)
    n = 0
    for i in range(h):
        for j in range(w):
            if m[i, j] != 0:
                hist[top[i, j]] += 1
                n += 1
    r = int(0.9 * (n - 1))
    v = 0
    acc = hist[0]
    while acc <= r and v < 255:
        v += 1
        acc += hist[v]
    level = 0.5 * v
    out = np.zeros((h, w), np.uint8)
    for i in range(h):
        for j in range(w):
            if m[i, j] != 0 and top[i, j] > level:
                out[i, j] = 1
    return out


@numba.njit(cache=True, error_model="numpy")
def _padded_labels(m, x0, y0, h, w):
    """m[y0:y0+h, x0:x0+w] as a flat int32 buffer with a zero border of 1 pixel ((h + 2) (w + 2),
    row length w + 2): 1 where nonzero (not yet labelled), 0 elsewhere; and the count of 1s."""
    Wp = w + 2
    buf = np.zeros((h + 2) * Wp, np.int32)
    n = 0
    for i in range(h):
        for j in range(w):
            if m[y0 + i, x0 + j] != 0:
                buf[np.uintp((i + 1) * Wp + j + 1)] = 1
                n += 1
    return buf, n


@numba.njit(cache=True, error_model="numpy")
def _flood(buf, Wp, p0, val, stack):
    """8-connected flood fill of the 1s of a padded flat buffer (``_padded_labels``) from flat
    index p0, setting them to val (>= 2); returns the pixel count and the bounding box (i0, j0,
    i1, j1) in unpadded coordinates."""
    o = np.uintp(Wp)
    u = np.uintp(1)
    top = 0
    stack[0] = p0
    buf[np.uintp(p0)] = val
    n = 0
    i0 = j0 = 1 << 30
    i1 = j1 = -1
    while top >= 0:
        p = np.uintp(stack[top])
        top -= 1
        n += 1
        i, j = int(p) // Wp - 1, int(p) % Wp - 1
        i0, i1, j0, j1 = min(i0, i), max(i1, i), min(j0, j), max(j1, j)
        for q in (p - o - u, p - o, p - o + u, p - u, p + u, p + o - u, p + o, p + o + u):
            if buf[q] == 1:
                buf[q] = val
                top += 1
                stack[top] = q
    return n, i0, j0, i1, j1


@numba.njit(cache=True, error_model="numpy")
def _roi_of(buf, Wp, val, i0, j0, h, w):
    """(h, w) 0/1 uint8: where the padded flat buffer holds val, from unpadded (i0, j0)."""
    roi = np.zeros((h, w), np.uint8)
    for i in range(h):
        base = np.uintp((i0 + i + 1) * Wp + j0 + 1)
        for j in range(w):
            if buf[base + np.uintp(j)] == val:
                roi[i, j] = 1
    return roi


@numba.njit(cache=True, error_model="numpy")
def _find(parent, a):
    while parent[a] != a:
        parent[a] = parent[parent[a]]  # path halving
        a = parent[a]
    return a


@numba.njit(cache=True, error_model="numpy")
def mask_runs(mask):
    """Runs of nonzero pixels of a C-contiguous 0/1 uint8 mask (h, w), raster order: row, start,
    end (exclusive) (R,) int32 each, and each run's 8-connected component (R,) int64, components
    numbered in raster order of their first pixel.

    The scan skips 8 zero bytes at a time (a candidate mask is mostly 0); a run joins the runs of
    the row above with ``start' <= end and end' >= start`` (8-connectivity) by union-find, the
    root of a component being its first run.
    """
    h, w = mask.shape
    N = h * w
    flat = mask.reshape(-1)
    N8 = N // 8 * 8
    words = flat[:N8].view(np.uint64)
    cap = h * ((w + 1) // 2) + 1
    rr = np.empty(cap, np.int32)
    r0 = np.empty(cap, np.int32)
    r1 = np.empty(cap, np.int32)
    n = 0
    start = -1
    row = 0
    nw = N8 // 8
    wi = 0
    while wi <= nw:
        if wi < nw:
            if start < 0:  # outside a run: skip zero words in a tight loop
                while wi + 8 <= nw and (words[wi] | words[wi + 1] | words[wi + 2] | words[wi + 3]
                                        | words[wi + 4] | words[wi + 5] | words[wi + 6]
                                        | words[wi + 7]) == 0:
                    wi += 8
                while wi < nw and words[wi] == 0:
                    wi += 1
                if wi == nw:
                    continue
            p0, p1 = 8 * wi, 8 * wi + 8
        else:
            p0, p1 = N8, N  # the tail bytes
        wi += 1
        i = p0 // w
        j = p0 - i * w
        for p in range(p0, p1):
            if j == w:
                i += 1
                j = 0
            if flat[p] != 0:
                if start < 0:
                    start, row = j, i
                if j == w - 1:
                    rr[n], r0[n], r1[n] = row, start, w
                    n += 1
                    start = -1
            elif start >= 0:
                rr[n], r0[n], r1[n] = row, start, j
                n += 1
                start = -1
            j += 1
    parent = np.arange(n)
    plo = phi = 0  # the runs of the previous row: [plo, phi)
    k = 0
    while k < n:
        i = rr[k]
        hi = k
        while hi < n and rr[hi] == i:
            hi += 1
        if not (phi > plo and rr[plo] == i - 1):
            plo = phi = 0
        q = plo
        for a in range(k, hi):
            while q < phi and r1[q] < r0[a]:  # ends before this run's left neighbour
                q += 1
            b = q
            while b < phi and r0[b] <= r1[a]:
                ra, rb = _find(parent, a), _find(parent, b)
                if ra < rb:
                    parent[rb] = ra
                elif rb < ra:
                    parent[ra] = rb
                b += 1
        plo, phi = k, hi
        k = hi
    lab = np.empty(n, np.int64)
    nc = 0
    for a in range(n):
        r = _find(parent, a)
        if r == a:
            lab[a] = nc
            nc += 1
        else:
            lab[a] = lab[r]
    return rr[:n], r0[:n], r1[:n], lab, nc


@numba.njit(cache=True, error_model="numpy")
def mask_blobs(mask, min_area, min_side, max_area, max_side):
    """The 8-connected blobs of a C-contiguous 0/1 uint8 mask (h, w) with at least min_area
    pixels and a bounding box side of at least min_side, in raster order of their first pixel
    (``mask_runs``): box (N, 5) int64 x, y, w, h, pixel count; est (N, 5), the ``blob_estimate``
    (cx, cy, phi, W, L, ROI coordinates) of a blob with at most max_area pixels and a bounding box
    within max_side and square to a factor 1.67, else NaN; dmax (N,) its deepest distance; each
    blob's ROI (0/1 uint8) and its
    ``chamfer_dt`` (float32), (h_i, w_i) each, flattened one after the other from off[i] (N + 1,).
    One call for all the blobs of the candidate search's mask."""
    rr, r0, r1, lab, nc = mask_runs(mask)
    x0 = np.full(nc, 1 << 30, np.int64)
    y0 = np.full(nc, 1 << 30, np.int64)
    x1 = np.full(nc, -1, np.int64)
    y1 = np.full(nc, -1, np.int64)
    cnt = np.zeros(nc, np.int64)
    for a in range(rr.shape[0]):
        c = lab[a]
        x0[c] = min(x0[c], r0[a])
        x1[c] = max(x1[c], r1[a] - 1)
        y0[c] = min(y0[c], rr[a])
        y1[c] = max(y1[c], rr[a])
        cnt[c] += r1[a] - r0[a]
    slot = np.full(nc, -1, np.int64)
    nk = 0
    for c in range(nc):
        if cnt[c] >= min_area and max(x1[c] - x0[c] + 1, y1[c] - y0[c] + 1) >= min_side:
            slot[c] = nk
            nk += 1
    box = np.empty((nk, 5), np.int64)
    off = np.zeros(nk + 1, np.int64)
    for c in range(nc):
        s = slot[c]
        if s >= 0:
            box[s, 0], box[s, 1] = x0[c], y0[c]
            box[s, 2], box[s, 3] = x1[c] - x0[c] + 1, y1[c] - y0[c] + 1
            box[s, 4] = cnt[c]
            off[s + 1] = box[s, 2] * box[s, 3]
    for s in range(nk):
        off[s + 1] += off[s]
    roi_flat = np.zeros(off[nk], np.uint8)
    for a in range(rr.shape[0]):
        s = slot[lab[a]]
        if s >= 0:
            base = off[s] + (rr[a] - box[s, 1]) * box[s, 2] - box[s, 0]
            for j in range(r0[a], r1[a]):
                roi_flat[base + j] = 1
    dt_flat = np.empty(off[nk], np.float32)
    est = np.full((nk, 5), np.nan)
    dmax = np.empty(nk)
    for s in range(nk):
        bw, bh = box[s, 2], box[s, 3]
        roi = roi_flat[off[s]:off[s + 1]].reshape(bh, bw)
        dt = dt_flat[off[s]:off[s + 1]].reshape(bh, bw)
        dmax[s] = _chamfer_into(roi, dt)
        if box[s, 4] <= max_area and max(bw, bh) <= max_side and 0.6 * bh <= bw <= 1.67 * bh:
            cx, cy, phi, W, L = _blob_estimate_deepest(roi, dt, dmax[s])
            est[s, 0], est[s, 1], est[s, 2], est[s, 3], est[s, 4] = cx, cy, phi, W, L
    return box, est, dmax, roi_flat, dt_flat, off


@numba.njit(cache=True, error_model="numpy")
def component_estimates(m, min_area, max_area, min_side, max_side):
    """``blob_estimate`` (cx, cy, phi, W, L) of each 8-connected component of a 0/1 uint8 mask
    (h, w) with min_area <= pixel count <= max_area and min_side <= max(bbox w, h) <= max_side
    (candidates.py), in mask coordinates, components in raster order of their first pixel: (N, 5)."""
    h, w = m.shape
    Wp = w + 2
    buf, nm = _padded_labels(m, 0, 0, h, w)
    stack = np.empty(nm + 1, np.int64)
    res = []
    val = 1
    for i in range(h):
        for j in range(w):
            p = (i + 1) * Wp + j + 1
            if buf[np.uintp(p)] != 1:
                continue
            val += 1
            n, i0, j0, i1, j1 = _flood(buf, Wp, p, val, stack)
            side = max(i1 - i0 + 1, j1 - j0 + 1)
            if n < min_area or n > max_area or side < min_side or side > max_side:
                continue
            roi = _roi_of(buf, Wp, val, i0, j0, i1 - i0 + 1, j1 - j0 + 1)
            dt = np.empty(roi.shape, np.float32)
            cx, cy, phi, W, L = _blob_estimate_deepest(roi, dt, _chamfer_into(roi, dt))
            res.append((cx + j0, cy + i0, phi, W, L))
    out = np.empty((len(res), 5))
    for k in range(len(res)):
        for d in range(5):
            out[k, d] = res[k][d]
    return out


@numba.njit(cache=True, error_model="numpy")
def _shift_and(out, m, n, dst, src):
    """out[dst + t] &= m[src + t] for t < n (flat uint8 buffers; unsigned indices vectorise)."""
    for t in range(n):
        q = np.uintp(t)
        out[dst + q] &= m[src + q]


@numba.njit(cache=True, error_model="numpy")
def _shift_or(out, m, n, dst, src):
    """out[dst + t] |= m[src + t] for t < n."""
    for t in range(n):
        q = np.uintp(t)
        out[dst + q] |= m[src + q]


@numba.njit(cache=True, error_model="numpy")
def _shifted(buf, k, a, step, lo, hi, any_one):
    """AND (OR, any_one) of a flat uint8 buffer with itself shifted by d * step for d in
    -a .. k - 1 - a, at the positions lo .. hi - 1 whose shifts stay in [lo', hi')
    (rows outside the image do not count); returns the result."""
    out = buf.copy()
    for d in range(-a, k - a):
        if d == 0:
            continue
        t0, t1 = max(lo, lo - d * step), min(hi, hi - d * step)
        if t1 <= t0:
            continue
        dst, src = np.uintp(t0), np.uintp(t0 + d * step)
        if any_one:
            _shift_or(out, buf, t1 - t0, dst, src)
        else:
            _shift_and(out, buf, t1 - t0, dst, src)
    return out


@numba.njit(cache=True, error_model="numpy")
def binary_open(m, k):
    """The opening of a 0/1 uint8 mask (h, w) by a k x k square: the union of the k x k squares
    that fit in the mask, pixels outside it not counted. Erosion over the offsets -a .. k - 1 - a
    (a = k // 2), then dilation over the reflected ones, -(k - 1 - a) .. a; bit for bit
    ``cv2.dilate(cv2.erode(m, K, anchor=(a, a)), K, anchor=(k-1-a, k-1-a))``. For odd k that is
    ``cv2.morphologyEx(MORPH_OPEN)``; for even k OpenCV's opening dilates over the same offsets
    as it erodes and so moves the result by one pixel right and down, which would move every
    candidate by (+1, +1).

    The mask sits in a flat buffer with k pad columns either side: ones for the erosion, zeros
    for the dilation, so that each pass along the rows is one AND (OR) of the whole buffer with
    itself shifted (contiguous bytes, vectorised); the passes along the columns shift by whole
    rows and skip the rows outside the mask.
    """
    h, w = m.shape
    Wp = w + 2 * k
    N = h * Wp
    buf = np.ones(N, np.uint8)
    for i in range(h):
        buf[i * Wp + k:i * Wp + k + w] = m[i]
    a, b = k // 2, k - 1 - k // 2
    buf = _shifted(_shifted(buf, k, a, 1, 0, N, False), k, a, Wp, 0, N, False)  # erosion
    for i in range(h):  # zeros beside the eroded mask for the dilation
        buf[i * Wp:i * Wp + k] = 0
        buf[i * Wp + k + w:(i + 1) * Wp] = 0
    buf = _shifted(_shifted(buf, k, b, 1, 0, N, True), k, b, Wp, 0, N, True)  # dilation
    out = np.empty((h, w), np.uint8)
    for i in range(h):
        out[i] = buf[i * Wp + k:i * Wp + k + w]
    return out


@numba.njit(cache=True, error_model="numpy")
def split_estimates(m0, dt, top, k_min, a_lo, a_hi, side_lo, side_hi):
    """(N, 5) estimates (cx, cy, phi, W, L; mask coordinates) of the cross-like parts of a 0/1
    uint8 mask m0 (h, w) that is not one lone cross (candidates.py): the ``component_estimates``
    (area 0.6 a_lo .. a_hi, extent 0.7 side_lo .. side_hi) after ``binary_open`` with
    ``round(0.6 max(dt) / 0.71)`` (half the width of the widest thing in the blob) and with k_min
    (in increasing order, each size once, sizes below 2 skipped), then of ``half_level_mask``
    (top (h, w) uint8, the top-hat over the mask) opened with max(2, k_min)."""
    k1 = int(np.rint(0.6 * dt.max() / 0.71))
    ks = (min(k1, k_min), max(k1, k_min))
    parts = []
    for t in range(2):
        kc = ks[t]
        if kc >= 2 and not (t == 1 and kc == ks[0]):
            parts.append(component_estimates(binary_open(m0, kc), 0.6 * a_lo, a_hi,
                                             0.7 * side_lo, side_hi))
    hi = half_level_mask(top, m0)
    parts.append(component_estimates(binary_open(hi, max(2, k_min)), 0.6 * a_lo, a_hi,
                                     0.7 * side_lo, side_hi))
    n = 0
    for p in parts:
        n += p.shape[0]
    out = np.empty((n, 5))
    n = 0
    for p in parts:
        out[n:n + p.shape[0]] = p
        n += p.shape[0]
    return out


@numba.njit(cache=True, error_model="numpy")
def _plausible(e, lim):
    """A candidate estimate (cx, cy, phi, W, L) of plausible size: lim = (L_lo, L_hi, W_lo, W_hi,
    ratio_lo, ratio_hi)."""
    W, L = e[3], e[4]
    return (lim[0] <= L <= lim[1] and lim[2] <= W <= lim[3]
            and lim[4] <= W / L <= lim[5])


@numba.njit(cache=True, error_model="numpy")
def candidate_search(mask, top, min_area, min_side, max_area, max_side, min_depth, k_min, lim):
    """(N, 5) candidate estimates (cx, cy, phi, W, L; image coordinates) from the candidate mask
    (h, w) 0/1 uint8 and the top-hat image top (h, w) uint8, at full resolution (candidates.py,
    step 3): the ``mask_blobs`` at least min_depth deep, last blob first; a blob that
    ``mask_blobs`` estimated as a lone cross and that is of plausible size (``_plausible`` with
    lim) is one candidate; any other one is split (``split_estimates`` with k_min, area and extent
    limits) and its plausible parts are candidates."""
    box, est, dmax, roi_flat, dt_flat, off = mask_blobs(mask, min_area, min_side, max_area,
                                                        max_side)
    res = []
    for s in range(box.shape[0] - 1, -1, -1):
        if dmax[s] < min_depth:  # nothing in it is as thick as a cross's centre
            continue
        x, y, bw, bh = box[s, 0], box[s, 1], box[s, 2], box[s, 3]
        if est[s, 0] == est[s, 0]:
            e = est[s].copy()
            e[0] += x
            e[1] += y
            if _plausible(e, lim):
                res.append(e)
                continue
        roi = roi_flat[off[s]:off[s + 1]].reshape(bh, bw)
        dt = dt_flat[off[s]:off[s + 1]].reshape(bh, bw)
        sub = np.ascontiguousarray(top[y:y + bh, x:x + bw])
        parts = split_estimates(roi, dt, sub, k_min, min_area, max_area, min_side, max_side)
        for r in range(parts.shape[0]):
            e = parts[r].copy()
            e[0] += x
            e[1] += y
            if _plausible(e, lim):
                res.append(e)
    out = np.empty((len(res), 5))
    for r in range(len(res)):
        out[r] = res[r]
    return out


@numba.njit(cache=True, error_model="numpy")
def table_bilinear(g, q, step):
    """(N, 2) bilinear interpolation of a table g (gh, gw, 2) sampled every ``step`` pixels, at
    raw pixels q (N, 2) = (x, y); a NaN coordinate counts as 0, beyond the table the last cell
    extrapolates. The table's values are whatever the caller computed (fitspace.py: mrcal's
    unprojection into the fit space); nothing here knows about lenses."""
    gh, gw = g.shape[0], g.shape[1]
    n = q.shape[0]
    out = np.empty((n, 2))
    for k in range(n):
        x, y = q[k, 0] / step, q[k, 1] / step
        if not (x == x):
            x = 0.0
        if not (y == y):
            y = 0.0
        i0 = int(min(max(math.floor(y), 0.0), gh - 2.0))
        j0 = int(min(max(math.floor(x), 0.0), gw - 2.0))
        fy, fx = y - i0, x - j0
        for d in range(2):
            out[k, d] = ((1 - fy) * ((1 - fx) * g[i0, j0, d] + fx * g[i0, j0 + 1, d])
                         + fy * ((1 - fx) * g[i0 + 1, j0, d] + fx * g[i0 + 1, j0 + 1, d]))
    return out


@numba.njit(cache=True, error_model="numpy")
def bar_centres(n, off):
    """Centre and arm directions of each candidate from its two fitted bars (refine.py step 2).

    n (K, 2, 2) unit normals, off (K, 2, 2) line offsets (+, -) per bar. Midline of bar b:
    ``n_b . x = (off_b+ + off_b-) / 2``; the centre xc solves the two (the determinant
    ``det = n_0 x n_1`` kept away from 0 by 1e-9); bar directions ``alpha_b = atan2(n_b0, -n_b1)``;
    ``perp = |quarter_diff(alpha_0, alpha_1)|``; the arm direction ``u1`` at the four-fold circular
    mean of the alphas. Returns xc (K, 2), u1 (K, 2), perp (K,), det (K,).
    """
    K = n.shape[0]
    xc = np.empty((K, 2))
    u1 = np.empty((K, 2))
    perp = np.empty(K)
    det_out = np.empty(K)
    for k in range(K):
        m0 = 0.5 * (off[k, 0, 0] + off[k, 0, 1])
        m1 = 0.5 * (off[k, 1, 0] + off[k, 1, 1])
        det = n[k, 0, 0] * n[k, 1, 1] - n[k, 0, 1] * n[k, 1, 0]
        if abs(det) < 1e-9:
            det = 1e-9
        det_out[k] = det
        xc[k, 0] = (m0 * n[k, 1, 1] - m1 * n[k, 0, 1]) / det
        xc[k, 1] = (n[k, 0, 0] * m1 - n[k, 1, 0] * m0) / det
        a0 = math.atan2(n[k, 0, 0], -n[k, 0, 1])
        a1 = math.atan2(n[k, 1, 0], -n[k, 1, 1])
        d = a0 - a1
        perp[k] = abs((d + _QUARTER / 2) % _QUARTER - _QUARTER / 2)
        am = math.atan2(math.sin(4 * a0) + math.sin(4 * a1), math.cos(4 * a0) + math.cos(4 * a1)) / 4
        u1[k, 0], u1[k, 1] = math.cos(am), math.sin(am)
    return xc, u1, perp, det_out


@numba.njit(cache=True, error_model="numpy")
def arm_lengths(half_px, half, found, cont):
    """Which tips agree on the length (refine.py step 3).

    half_px (K, 4) half-lengths compared in fit space (raw px units), half (K, 4) raw half-lengths,
    found / cont (K, 4) from ``tip_profiles``. hmed: lower median of the found half_px (0 without
    any); a tip agrees when found and ``|half_px - hmed| <= 0.12 hmed + 1.5``; reach: the raw
    half-length, or where no tip was found the lower median of the found raw ones (0 without any).
    Returns hmed (K,), n_agree (K,), n_ends (K,) arms that agree or continue, reach (K, 4).
    """
    K = half_px.shape[0]
    hmed = np.empty(K)
    n_agree = np.zeros(K, np.int64)
    n_ends = np.zeros(K, np.int64)
    reach = np.empty((K, 4))
    b1, b2 = np.empty(4), np.empty(4)
    for k in range(K):
        nf = 0
        for a in range(4):
            if found[k, a]:
                b1[nf], b2[nf] = half_px[k, a], half[k, a]
                nf += 1
        hm = _lower_median(b1, nf)
        hr = _lower_median(b2, nf)
        hm = hm if math.isfinite(hm) else 0.0
        hr = hr if math.isfinite(hr) else 0.0
        hmed[k] = hm
        for a in range(4):
            ag = found[k, a] and abs(half_px[k, a] - hm) <= 0.12 * hm + 1.5
            n_agree[k] += ag
            n_ends[k] += ag or cont[k, a]
            reach[k, a] = half[k, a] if found[k, a] else hr
    return hmed, n_agree, n_ends, reach


@numba.njit(cache=True, error_model="numpy")
def pass_scales(d1, d2, cnt, ssr, det, off, inflation, r_cap, ratio_min):
    """Scale, residual, sigma, width and tip-profile range of each candidate (refine.py).

    d1, d2 (K, 2): raw image directions of the two arms per fit-space unit; cnt (K, 2, 2) inliers
    per line, ssr (K,) their sum of squared residuals, det (K,) from ``bar_centres``, off (K, 2, 2).
    ``scale = sqrt|d1 x d2|`` (raw px per fit unit); ``resid = sqrt(ssr / n) scale``;
    ``var_mid_b = resid_fit^2 / 4 (1/n_b+ + 1/n_b-)``; ``sigma = hypot(inflation sqrt(mean_b
    var_mid_b / max(|det|, 0.5)) scale, 0.005)``; width = mean bar width x scale (non-finite: 0);
    tips from ``r_min = W/2 + 1`` to ``r_max = max(min(r_cap, 0.6 W / ratio_min), r_min + 1)``
    (non-finite: 2). Returns scale, resid, sigma, width, r_min, r_max, n_in (K,) each.
    """
    K = d1.shape[0]
    scale = np.empty(K)
    resid = np.empty(K)
    sigma = np.empty(K)
    width = np.empty(K)
    r_min = np.empty(K)
    r_max = np.empty(K)
    n_in = np.empty(K)
    for k in range(K):
        sc = math.sqrt(abs(d1[k, 0] * d2[k, 1] - d1[k, 1] * d2[k, 0]))
        n = cnt[k, 0, 0] + cnt[k, 0, 1] + cnt[k, 1, 0] + cnt[k, 1, 1]
        rs = math.sqrt(ssr[k] / max(n, 1.0)) * sc
        rf2 = (rs / sc) ** 2
        vm = 0.0
        for b in range(2):
            vm += 0.25 * rf2 * (1 / max(cnt[k, b, 0], 1.0) + 1 / max(cnt[k, b, 1], 1.0))
        sg = math.sqrt(vm / 2 / max(abs(det[k]), 0.5)) * sc
        sigma[k] = math.hypot(inflation * sg, 0.005)
        wd = 0.5 * ((off[k, 0, 0] - off[k, 0, 1]) + (off[k, 1, 0] - off[k, 1, 1])) * sc
        rmax = min(r_cap, 0.6 * wd / ratio_min)
        wd = wd if math.isfinite(wd) else 0.0
        rmin = 0.5 * wd + 1.0
        rmax = max(rmax, rmin + 1.0)
        r_max[k] = rmax if math.isfinite(rmax) else 2.0
        scale[k], resid[k], width[k], r_min[k], n_in[k] = sc, rs, wd, rmin, n
    return scale, resid, sigma, width, r_min, r_max, n_in


@numba.njit(cache=True, error_model="numpy")
def pass_checks(uv, theta, reach, n_in, cnt, resid, perp, off, width, hmed, n_agree, n_ends, T,
                shape, max_resid, perp_max, min_frac, w_range, l_range, r_range, margin):
    """The checks that a refined candidate is a cross (refine.py), and its score.

    ok when: inlier fraction ``n_in / 8T >= min_frac`` and every line has >= 3 inliers; resid <=
    max_resid; perp <= perp_max; bar width ratio in (0.8, 1.25); >= 3 tips agree, or 2 with the
    other two running on (n_ends == 4); width in [0.8, 1.2] x w_range; length ``2 hmed`` in
    l_range; width / length in r_range; every tip ``uv + (reach + margin) u_a`` inside the image
    (h, w) = shape; uv finite. score = fraction x n_ends / 4. Returns ok (K,), score (K,).
    """
    K = uv.shape[0]
    h, w = shape
    ok = np.zeros(K, np.bool_)
    score = np.empty(K)
    for k in range(K):
        frac = n_in[k] / (8 * T)
        score[k] = frac * n_ends[k] / 4
        good = frac >= min_frac and min(cnt[k, 0, 0], cnt[k, 0, 1], cnt[k, 1, 0], cnt[k, 1, 1]) >= 3
        good = good and resid[k] <= max_resid and perp[k] <= perp_max
        w0, w1 = off[k, 0, 0] - off[k, 0, 1], off[k, 1, 0] - off[k, 1, 1]
        wr = w0 / (1e-9 if w1 == 0 else w1)
        good = good and 0.8 < wr < 1.25
        good = good and (n_agree[k] >= 3 or (n_agree[k] == 2 and n_ends[k] == 4))
        L = 2 * hmed[k]
        good = good and 0.8 * w_range[0] <= width[k] <= 1.2 * w_range[1]
        good = good and l_range[0] <= L <= l_range[1]
        ratio = width[k] / max(L, 1e-9)
        good = good and r_range[0] <= ratio <= r_range[1]
        for a in range(4):
            ang = theta[k] + _QUARTER * a
            r = reach[k, a] + margin
            good = good and _inside(uv[k, 0] + r * math.cos(ang), uv[k, 1] + r * math.sin(ang), w, h)
        ok[k] = good and math.isfinite(uv[k, 0]) and math.isfinite(uv[k, 1])
    return ok, score


@numba.njit(cache=True, error_model="numpy")
def symmetric_angle(d1, d2):
    """(K,) ``ceilnav.model.camera.symmetric_arm_angle`` of the raw arm directions d1, d2 (K, 2):
    ``arg(z1^2 / |z1|^2 + z2^2 / |z2|^2) / 4`` modulo pi/2, with ``z = (dx + i dy)^2``."""
    K = d1.shape[0]
    out = np.empty(K)
    for k in range(K):
        wr = wi = 0.0
        for d in (d1, d2):
            zr, zi = d[k, 0] * d[k, 0] - d[k, 1] * d[k, 1], 2 * d[k, 0] * d[k, 1]
            q = zr * zr + zi * zi  # z conj(z); 0 gives NaN, as numpy's complex division
            wr += (zr * zr - zi * zi) / q
            wi += 2 * zr * zi / q
        out[k] = (math.atan2(wi, wr) / 4) % _QUARTER
    return out


@numba.njit(cache=True, error_model="numpy")
def pass_fit(img, sign, c, phi, W, L, T, S, min_contrast, lut, lut_step, eps):
    """Steps 1 and 2 of a refinement pass in one call (refine.py): ``edge_points``, the raw -> fit
    table (``table_bilinear`` with fitspace.py's table) on the edge points, ``fit_bars``,
    ``bar_centres``; and the fit-space points whose raw images give the centre and the arm
    directions: P (5K, 2) = xc, xc + eps u1, xc - eps u1, xc + eps u2, xc - eps u2, with
    u2 = (-u1y, u1x). Returns P, xc (K, 2), perp, det (K,), off, cnt (K, 2, 2), ssr, lin, lout (K,).
    """
    K = c.shape[0]
    E, valid, lin, lout = edge_points(img, sign, c, phi, W, L, T, S, min_contrast)
    X = table_bilinear(lut, E.reshape((K * 8 * T, 2)), lut_step).reshape((K, 4, 2, T, 2))
    n, off, cnt, ssr = fit_bars(X, valid)
    xc, u1, perp, det = bar_centres(n, off)
    P = np.empty((5 * K, 2))
    for k in range(K):
        u2x, u2y = -u1[k, 1], u1[k, 0]
        for d in range(2):
            P[k, d] = xc[k, d]
        P[K + k, 0], P[K + k, 1] = xc[k, 0] + eps * u1[k, 0], xc[k, 1] + eps * u1[k, 1]
        P[2 * K + k, 0], P[2 * K + k, 1] = xc[k, 0] - eps * u1[k, 0], xc[k, 1] - eps * u1[k, 1]
        P[3 * K + k, 0], P[3 * K + k, 1] = xc[k, 0] + eps * u2x, xc[k, 1] + eps * u2y
        P[4 * K + k, 0], P[4 * K + k, 1] = xc[k, 0] - eps * u2x, xc[k, 1] - eps * u2y
    return P, xc, perp, det, off, cnt, ssr, lin, lout


@numba.njit(cache=True, error_model="numpy")
def pass_finish(img, sign, raw, xc, perp, det, off, cnt, ssr, lin, lout, lut, lut_step, eps, T,
                inflation, r_cap, ratio_min, max_resid, perp_max, min_frac, w_range, l_range,
                r_range, margin):
    """Step 3 and the checks of a refinement pass in one call (refine.py), from the raw images
    raw (5K, 2) of ``pass_fit``'s P: centre uv, arm directions ``d = (raw+ - raw-) / 2 eps``,
    ``symmetric_angle``, ``pass_scales``, ``tip_profiles`` (thresholds 0.5 (lin + lout), 1e9
    where not finite; samples to about half a pixel, at most 64), the tips' half-lengths in fit
    space (``table_bilinear``) times the scale, ``arm_lengths``, ``pass_checks``.
    Returns uv (K, 2), theta, sigma, score, width, length (K,), ok (K,) bool."""
    K = xc.shape[0]
    uv = raw[:K].copy()
    d1 = (raw[K:2 * K] - raw[2 * K:3 * K]) / (2 * eps)
    d2 = (raw[3 * K:4 * K] - raw[4 * K:5 * K]) / (2 * eps)
    theta = symmetric_angle(d1, d2)
    scale, resid, sigma, width, r_min, r_max, n_in = pass_scales(
        d1, d2, cnt, ssr, det, off, inflation, r_cap, ratio_min)
    span = -np.inf
    for k in range(K):
        span = max(span, r_max[k] - r_min[k])
    R = min(int(math.ceil(span / 0.5)) + 2, 64)
    thr = np.empty(K)
    for k in range(K):
        v = 0.5 * (lin[k] + lout[k])
        thr[k] = v if math.isfinite(v) else 1e9
    half, found, cont, tip = tip_profiles(img, sign, uv, theta, r_min, r_max, R, thr)
    tf = table_bilinear(lut, tip.reshape((K * 4, 2)), lut_step)
    half_px = np.empty((K, 4))
    for k in range(K):
        for a in range(4):
            ex, ey = tf[4 * k + a, 0] - xc[k, 0], tf[4 * k + a, 1] - xc[k, 1]
            half_px[k, a] = math.sqrt(ex * ex + ey * ey) * scale[k]
    hmed, n_agree, n_ends, reach = arm_lengths(half_px, half, found, cont)
    ok, score = pass_checks(uv, theta, reach, n_in, cnt, resid, perp, off, width, hmed, n_agree,
                            n_ends, T, img.shape, max_resid, perp_max, min_frac, w_range, l_range,
                            r_range, margin)
    return uv, theta, sigma, score, width, 2 * hmed, ok


@numba.njit(cache=True, error_model="numpy")
def duplicates(uv, score, width, live):
    """(K,) True for live estimates within half an arm width (the larger of the two) of a live
    one ranked before them: by higher score, ties by lower index (refine.py)."""
    K = uv.shape[0]
    out = np.zeros(K, np.bool_)
    for i in range(K):
        if not live[i]:
            continue
        for j in range(K):
            if j == i or not live[j]:
                continue
            if score[j] > score[i] or (score[j] == score[i] and j < i):
                d = math.hypot(uv[i, 0] - uv[j, 0], uv[i, 1] - uv[j, 1])
                if d <= 0.5 * max(width[i], width[j]):
                    out[i] = True
                    break
    return out


@numba.njit(cache=True, error_model="numpy")
def pass_update(it, n_it, c, phi, W, L, uv, theta, sigma, score, width, length, ok, out, out_ok,
                n_out, min_score, converged_px, more_below_px, w_lo, w_hi):
    """After pass ``it`` of ``n_it`` (refine.py): which of the K live candidates are final and
    what the others start the next pass from.

    c (K, 2), phi, W, L (K,): the pass's start; uv (K, 2), theta, sigma, score, width, length
    (K,), ok (K,) bool: its result (``pass_finish``). The final candidates' results are appended,
    in candidate order, to out (K0, 7: u, v, theta, sigma, score, width, length) and out_ok (K0,)
    from row n_out[0], which counts them. Final: every one after the last pass; otherwise, after a
    pass other than the first, one that moved by less than converged_px, failed the checks or is
    at least more_below_px long. Hopeless ones (score below min_score or no finite centre) are
    dropped; after the first pass so are ``duplicates`` of a better live one. Returns the next
    pass's c, phi, W (the measured width where finite, else the start's, clipped to w_lo .. w_hi)
    and L (the measured length where finite and positive, else the start's, at least 1.5 W)."""
    K = c.shape[0]
    go = np.zeros(K, np.bool_)
    for k in range(K):
        hopeless = score[k] < min_score or not (math.isfinite(uv[k, 0])
                                                and math.isfinite(uv[k, 1]))
        if it == n_it - 1:
            done = True
        elif it == 0:
            done = False
        else:
            moved = math.hypot(uv[k, 0] - c[k, 0], uv[k, 1] - c[k, 1])
            done = moved < converged_px or not ok[k] or length[k] >= more_below_px
        if done and (it == n_it - 1 or not hopeless):
            r = n_out[0]
            out[r, 0], out[r, 1], out[r, 2], out[r, 3] = uv[k, 0], uv[k, 1], theta[k], sigma[k]
            out[r, 4], out[r, 5], out[r, 6] = score[k], width[k], length[k]
            out_ok[r] = ok[k]
            n_out[0] = r + 1
        go[k] = not done and not hopeless
    if it == 0:  # several candidates of one cross (a split blob) go on as one
        dup = duplicates(uv, score, width, go)
        for k in range(K):
            go[k] = go[k] and not dup[k]
    n = 0
    for k in range(K):
        n += go[k]
    c2, phi2, W2, L2 = np.empty((n, 2)), np.empty(n), np.empty(n), np.empty(n)
    n = 0
    for k in range(K):
        if go[k]:
            c2[n, 0], c2[n, 1] = uv[k, 0], uv[k, 1]
            phi2[n] = theta[k]
            w = width[k] if math.isfinite(width[k]) else W[k]
            w = min(max(w, w_lo), w_hi)
            ln = length[k] if math.isfinite(length[k]) and length[k] > 0 else L[k]
            W2[n], L2[n] = w, max(ln, 1.5 * w)
            n += 1
    return c2, phi2, W2, L2


@numba.njit(cache=True, error_model="numpy")
def suppress(uv, score, width):
    """Indices (ascending) of the detections kept when each, best score first (ties by index),
    is dropped within max(its width, the other's) of one already kept (detector.py)."""
    K = uv.shape[0]
    order = np.argsort(-score, kind="mergesort")
    keep = np.zeros(K, np.bool_)
    kept = np.empty(K, np.int64)
    nk = 0
    for t in range(K):
        i = order[t]
        near = False
        for q in range(nk):
            j = kept[q]
            if not (math.hypot(uv[i, 0] - uv[j, 0], uv[i, 1] - uv[j, 1])
                    > max(width[i], width[j])):
                near = True
                break
        if not near:
            kept[nk] = i
            nk += 1
            keep[i] = True
    return np.flatnonzero(keep)


def warm_up():
    """Compile (or load from the cache) every kernel with the argument types the detector uses."""
    img = np.zeros((8, 8), np.uint8)
    c, one = np.full((1, 2), 4.0), np.ones(1)
    sample_bilinear(img, c)
    E, valid, _, _ = edge_points(img, 1.0, c, one * 0.1, one * 2.0, one * 6.0, 4, 8, 1.0)
    fit_bars(E, valid)
    tip_profiles(img, 1.0, c, one * 0.1, one, one * 3.0, 4, one)
    roi = np.ones((3, 3), np.uint8)
    blob_estimate(roi, np.ones((3, 3), np.float32))
    table_bilinear(np.zeros((3, 3, 2)), c, 4.0)
    bar_centres(np.ones((1, 2, 2)), np.ones((1, 2, 2)))
    h4, f4 = np.ones((1, 4)), np.ones((1, 4), np.bool_)
    arm_lengths(h4, h4, f4, f4)
    two, c22 = np.ones((1, 2)), np.ones((1, 2, 2))
    pass_scales(two, two, c22, one, one, c22, 2.5, 10.0, 0.1)
    rg = (1.0, 2.0)
    pass_checks(two, one, h4, one, c22, one, one, c22, one, one, np.ones(1, np.int64),
                np.ones(1, np.int64), 4, (8, 8), 1.0, 1.0, 0.5, rg, rg, rg, 2.0)
    # the calls the detector makes (candidates.py, refine.py)
    lut = np.zeros((2, 2, 2))
    P, xc, perp, det, off, cnt, ssr, lin, lout = pass_fit(
        img, 1.0, c, one * 0.1, one * 2.0, one * 6.0, 4, 8, 1.0, lut, 4.0, 0.5)
    pass_finish(img, 1.0, P, xc, perp, det, off, cnt, ssr, lin, lout, lut, 4.0, 0.5, 4, 2.5,
                10.0, 0.1, 1.0, 1.0, 0.5, rg, rg, rg, 2.0)
    duplicates(c, one, one, np.ones(1, np.bool_))
    pass_update(0, 2, c, one, one, one, c, one, one, one, one, one, np.ones(1, np.bool_),
                np.zeros((1, 7)), np.zeros(1, np.bool_), np.zeros(1, np.int64), 0.1, 0.05,
                30.0, 1.0, 2.0)
    suppress(c, one, one)
    mask_blobs(img, 1.0, 1.0, 10.0, 10.0)
    component_estimates(img, 1.0, 10.0, 1.0, 10.0)
    half_level_mask(img, img)
    binary_open(img, 3)
    lim = (1.0, 2.0, 1.0, 2.0, 0.1, 1.0)
    split_estimates(img, np.ones((8, 8), np.float32), img, 3, 1.0, 10.0, 1.0, 10.0)
    candidate_search(img, img, 1.0, 1.0, 10.0, 10.0, 0.5, 3, lim)
