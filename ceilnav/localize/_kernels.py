"""Compiled per-detection inner loops of the tracking step (numba, ``cache=True``).

A tracking frame has a handful of detections; written as numpy calls its per-detection 3x3 algebra
costs more in call overhead than in arithmetic. These kernels are the same formulas as loops over
floats, compiled. Each has a numpy form that is its specification (tests/test_localizer_fast.py
and tests/test_model.py check they agree to 1e-12):

=========================  ===========================================================
kernel                      specification
=========================  ===========================================================
``arm_angles``              ``ceilnav.model.camera._arm_angle_arrays`` (the arm-angle Newton steps)
``frame_observations``      ``ceilnav.model.observations.planar_obs`` at each ceiling depth
``associate``               ``ceilnav.model.factors.cross_residual`` and ``r^T (J P J^T + R)^-1 r``
``ekf_update``              the stacked EKF update (``H = P0^-1 + J^T W J``), its likelihood
=========================  ===========================================================

No lens model here: mrcal stays the lens (ceilnav.model.camera). Symmetric 3x3 matrices travel as their
six entries ``(00, 01, 02, 11, 12, 22)``; the planar cross factor of a detection at a pose is its
linearisation ``lin = (e0, e1, e2, hx, hy)``: the residual ``r = [h - p, quarter_diff(theta_m -
theta, phi)]`` with ``h = R(theta)^T (m_xy - x_xy)``, whose pose Jacobian is
``J = [[-c, -s, hy], [s, -c, -hx], [0, 0, -1]]`` (c, s = cos, sin theta).

Compiled code is cached in ``__pycache__`` beside this file (numba writes it there whatever
PYTHONDONTWRITEBYTECODE says; NUMBA_CACHE_DIR moves it). A first use with an empty cache compiles
for a few seconds; later processes load it.

Example:
    >>> import numpy as np
    >>> phi = arm_angles(np.array([0.3]), np.eye(2)[None], 2)   # a conformal map: phi = theta_i
    >>> round(float(phi[0]), 12)
    0.3
"""

from __future__ import annotations

import math

import numba
import numpy as np

from ceilnav.model.angles import QUARTER

_HALF = QUARTER / 2


# ------------------------------------------------------------------------------ arm angles
@numba.njit(cache=True)
def arm_angles(theta_i, dq_da, iterations):
    """Robot-frame arm angles phi (N,) of image angles theta_i (N,) through dq_da (N, 2, 2).

    ``ceilnav.model.camera.arm_angle_from_image``: start from the back-mapped arms, then Newton steps on
    ``phi -> symmetric_arm_angle(A u(phi), A u(phi + pi/2))``. For an arm direction
    (x, y) = |d| (cos alpha, sin alpha): ``(u, v) = (x^2 - y^2, 2 x y)`` is (x + iy)^2 and
    ``exp(4i alpha) = (u^2 - v^2, 2 u v) / (u^2 + v^2)``; the slope is
    ``(d1 x d2) (1/|d1|^2 + 1/|d2|^2) / 2`` with ``d1 x d2 = det A``.
    """
    n = theta_i.shape[0]
    out = np.empty(n)
    for i in range(n):
        th = theta_i[i]
        a00, a01, a10, a11 = dq_da[i, 0, 0], dq_da[i, 0, 1], dq_da[i, 1, 0], dq_da[i, 1, 1]
        c, s = math.cos(th), math.sin(th)
        # B = det(A) A^-1 = [[a11, -a01], [-a10, a00]]: the back-mapped arm directions
        x1, y1, x2, y2 = a11 * c - a01 * s, a00 * s - a10 * c, -a11 * s - a01 * c, a10 * s + a00 * c
        half_cross = 0.5 * (a00 * a11 - a01 * a10)
        phi = 0.0
        for it in range(iterations + 1):
            if it:
                c, s = math.cos(phi), math.sin(phi)
                x1, y1 = a00 * c + a01 * s, a10 * c + a11 * s
                x2, y2 = a01 * c - a00 * s, a11 * c - a10 * s
            xx1, yy1, xx2, yy2 = x1 * x1, y1 * y1, x2 * x2, y2 * y2
            u1, v1, u2, v2 = xx1 - yy1, 2.0 * x1 * y1, xx2 - yy2, 2.0 * x2 * y2
            n1, n2 = u1 * u1 + v1 * v1, u2 * u2 + v2 * v2
            angle = (math.atan2(2.0 * u1 * v1 / n1 + 2.0 * u2 * v2 / n2,
                                (u1 * u1 - v1 * v1) / n1 + (u2 * u2 - v2 * v2) / n2) / 4) % QUARTER
            if it == 0:
                phi = angle
                continue
            r = (angle - th + _HALF) % QUARTER - _HALF
            phi = phi - r / (half_cross * (1.0 / (xx1 + yy1) + 1.0 / (xx2 + yy2)))
        out[i] = phi % QUARTER
    return out


# ------------------------------------------------------------------------------ observations
@numba.njit(cache=True)
def frame_observations(a, da_dq, s2, depths, mount_x, mount_y, var_phi):
    """A frame's detections on each ceiling depth: ``planar_obs`` per level, as six entries.

    a (K, 2), da_dq (K, 2, 2), s2 (K,) pixel variances, depths (L,). At depth h the centre is
    ``p = mount_xy + h a`` with ``cov_p = h^2 s2 (da/dq)(da/dq)^T``, and the residual covariance
    is ``R = blockdiag(cov_p, var_phi)``. Returns p (L, K, 2), p_max (L,) (the largest |p|),
    R and W = R^-1 (L, K, 6), det R (L, K).
    """
    k, n_lv = a.shape[0], depths.shape[0]
    p = np.empty((n_lv, k, 2))
    p_max = np.zeros(n_lv)
    R = np.zeros((n_lv, k, 6))
    W = np.zeros((n_lv, k, 6))
    det_R = np.empty((n_lv, k))
    for n in range(k):
        d00, d01, d10, d11 = da_dq[n, 0, 0], da_dq[n, 0, 1], da_dq[n, 1, 0], da_dq[n, 1, 1]
        c00 = s2[n] * (d00 * d00 + d01 * d01)  # per m^2 of depth
        c01 = s2[n] * (d00 * d10 + d01 * d11)
        c11 = s2[n] * (d10 * d10 + d11 * d11)
        for lv in range(n_lv):
            h = depths[lv]
            p0, p1 = mount_x + h * a[n, 0], mount_y + h * a[n, 1]
            p[lv, n, 0], p[lv, n, 1] = p0, p1
            p_max[lv] = max(p_max[lv], p0 * p0 + p1 * p1)
            h2 = h * h
            r00, r01, r11 = h2 * c00, h2 * c01, h2 * c11
            det2 = r00 * r11 - r01 * r01
            R[lv, n, 0], R[lv, n, 1], R[lv, n, 3], R[lv, n, 5] = r00, r01, r11, var_phi
            W[lv, n, 0], W[lv, n, 1] = r11 / det2, -r01 / det2
            W[lv, n, 3], W[lv, n, 5] = r00 / det2, 1.0 / var_phi
            det_R[lv, n] = det2 * var_phi
    for lv in range(n_lv):
        p_max[lv] = math.sqrt(p_max[lv])
    return p, p_max, R, W, det_R


# ------------------------------------------------------------------------------ association
@numba.njit(cache=True)
def _linearise(x, y, th, c, s, m0, m1, m2, p0, p1, phi, out):
    """The planar cross factor of one detection at one pose into out (5,): (e0, e1, e2, hx, hy)."""
    dx, dy = m0 - x, m1 - y
    hx, hy = c * dx + s * dy, -s * dx + c * dy
    out[0], out[1] = hx - p0, hy - p1
    out[2] = (m2 - th - phi + _HALF) % QUARTER - _HALF
    out[3], out[4] = hx, hy


@numba.njit(cache=True)
def _inv_sym3(a, out):
    """Inverse of a symmetric 3x3 matrix (six entries) into out (6,); returns the determinant."""
    a00, a01, a02, a11, a12, a22 = a[0], a[1], a[2], a[3], a[4], a[5]
    c00, c01, c02 = a11 * a22 - a12 * a12, a12 * a02 - a01 * a22, a01 * a12 - a11 * a02
    det = a00 * c00 + a01 * c01 + a02 * c02
    out[0], out[1], out[2] = c00 / det, c01 / det, c02 / det
    out[3], out[4], out[5] = (a00 * a22 - a02 * a02) / det, (a02 * a01 - a00 * a12) / det, \
        (a00 * a11 - a01 * a01) / det
    return det


@numba.njit(cache=True)
def associate(pose, cov, p, R, W, det_R, phi, j, xyt, map_cov, use_map_cov, gate):
    """Gated nearest-cross association of a frame's detections at one hypothesis.

    pose (3,), cov (3, 3); p, R, W, det_R from ``frame_observations``; phi (K,); j (L, K) the
    nearest map cross of each detection on each level; xyt (M, 3), map_cov (M, 3, 3) (used when
    use_map_cov: then ``R + J_m M J_m^T`` with ``J_m = blockdiag(R(theta)^T, 1)``, and its
    inverse). Per detection the level whose cross gives the smallest ``m2 = r^T S^-1 r``,
    ``S = J P J^T + R``, is kept; a detection is assigned its cross when ``m2 < gate``, one
    detection per cross (the best fitting; ties in order). Returns assign (K,) (cross or -1),
    m2 (K,), and of the kept level: lin (K, 5), R, W (K, 6), det R (K,), p (K, 2).
    """
    n_lv, k = j.shape
    x, y, th = pose[0], pose[1], pose[2]
    c, s = math.cos(th), math.sin(th)
    p00, p01, p02 = cov[0, 0], cov[0, 1], cov[0, 2]
    p10, p11, p12 = cov[1, 0], cov[1, 1], cov[1, 2]
    p20, p21, p22 = cov[2, 0], cov[2, 1], cov[2, 2]
    best_m2 = np.empty(k)
    best_j = np.empty(k, np.int64)
    lin = np.empty((k, 5))
    Rb = np.empty((k, 6))
    Wb = np.empty((k, 6))
    det_Rb = np.empty(k)
    pb = np.empty((k, 2))
    r = np.empty(6)
    w = np.empty(6)
    li = np.empty(5)
    for lv in range(n_lv):
        for n in range(k):
            jn = j[lv, n]
            p0, p1 = p[lv, n, 0], p[lv, n, 1]
            _linearise(x, y, th, c, s, xyt[jn, 0], xyt[jn, 1], xyt[jn, 2], p0, p1, phi[n], li)
            e0, e1, e2, hx, hy = li[0], li[1], li[2], li[3], li[4]
            for i in range(6):
                r[i] = R[lv, n, i]
                w[i] = W[lv, n, i]
            dR = det_R[lv, n]
            if use_map_cov:
                M = map_cov[jn]
                t00, t01, t02 = c * M[0, 0] + s * M[1, 0], c * M[0, 1] + s * M[1, 1], \
                    c * M[0, 2] + s * M[1, 2]
                t10, t11, t12 = -s * M[0, 0] + c * M[1, 0], -s * M[0, 1] + c * M[1, 1], \
                    -s * M[0, 2] + c * M[1, 2]
                r[0] += c * t00 + s * t01
                r[1] += -s * t00 + c * t01
                r[2] += t02
                r[3] += -s * t10 + c * t11
                r[4] += t12
                r[5] += M[2, 2]
                dR = _inv_sym3(r, w)
            r00, r01, r02, r11, r12, r22 = r[0], r[1], r[2], r[3], r[4], r[5]
            # J P with J = [[-c, -s, hy], [s, -c, -hx], [0, 0, -1]]
            a0 = -c * p00 - s * p10 + hy * p20
            a1 = -c * p01 - s * p11 + hy * p21
            a2 = -c * p02 - s * p12 + hy * p22
            b0 = s * p00 - c * p10 - hx * p20
            b1 = s * p01 - c * p11 - hx * p21
            b2 = s * p02 - c * p12 - hx * p22
            # S = J P J^T + R (six entries), then r^T S^-1 r by the adjugate
            q00 = -c * a0 - s * a1 + hy * a2 + r00
            q01 = s * a0 - c * a1 - hx * a2 + r01
            q02 = r02 - a2
            q11 = s * b0 - c * b1 - hx * b2 + r11
            q12 = r12 - b2
            q22 = p22 + r22
            k00, k01, k02 = q11 * q22 - q12 * q12, q12 * q02 - q01 * q22, q01 * q12 - q11 * q02
            m2 = (k00 * e0 * e0 + (q00 * q22 - q02 * q02) * e1 * e1
                  + (q00 * q11 - q01 * q01) * e2 * e2
                  + 2.0 * (k01 * e0 * e1 + k02 * e0 * e2 + (q02 * q01 - q00 * q12) * e1 * e2)) \
                / (q00 * k00 + q01 * k01 + q02 * k02)
            if lv == 0 or m2 < best_m2[n]:
                best_m2[n], best_j[n], det_Rb[n] = m2, jn, dR
                for i in range(5):
                    lin[n, i] = li[i]
                for i in range(6):
                    Rb[n, i] = r[i]
                    Wb[n, i] = w[i]
                pb[n, 0], pb[n, 1] = p0, p1
    assign = np.empty(k, np.int64)
    duplicate = False
    for n in range(k):
        assign[n] = best_j[n] if best_m2[n] < gate else -1
        for i in range(n):
            if assign[n] >= 0 and assign[i] == assign[n]:
                duplicate = True
    if duplicate:  # one detection per cross: the best fitting keeps it
        order = np.argsort(best_m2, kind="mergesort")
        taken = np.zeros(k, np.int64)
        n_taken = 0
        for o in range(k):
            n = order[o]
            if assign[n] < 0:
                continue
            seen = False
            for i in range(n_taken):
                if taken[i] == assign[n]:
                    seen = True
            if seen:
                assign[n] = -1
            else:
                taken[n_taken] = assign[n]
                n_taken += 1
    return assign, best_m2, lin, Rb, Wb, det_Rb, pb


# ------------------------------------------------------------------------------ EKF update
@numba.njit(cache=True)
def normal_equations(P0_inv, c, s, lin, W):
    """``H = P0_inv + sum J^T W J`` (3, 3), ``g = sum J^T W r`` (3,) and ``sum r^T W r``.

    lin (n, 5) linearisations at the pose whose heading has cosine c and sine s; W (n, 6). J's
    columns are (-c, s, 0), (-s, -c, 0) and (hy, -hx, -1).
    """
    H = P0_inv.copy()
    g = np.zeros(3)
    rWr = 0.0
    for n in range(lin.shape[0]):
        e0, e1, e2, hx, hy = lin[n, 0], lin[n, 1], lin[n, 2], lin[n, 3], lin[n, 4]
        w00, w01, w02, w11, w12, w22 = W[n, 0], W[n, 1], W[n, 2], W[n, 3], W[n, 4], W[n, 5]
        # W times J's columns
        u00, u10, u20 = -c * w00 + s * w01, -c * w01 + s * w11, -c * w02 + s * w12
        u01, u11, u21 = -s * w00 - c * w01, -s * w01 - c * w11, -s * w02 - c * w12
        u02 = hy * w00 - hx * w01 - w02
        u12 = hy * w01 - hx * w11 - w12
        u22 = hy * w02 - hx * w12 - w22
        a01 = -c * u01 + s * u11
        a02 = -c * u02 + s * u12
        a12 = -s * u02 - c * u12
        H[0, 0] += -c * u00 + s * u10
        H[1, 1] += -s * u01 - c * u11
        H[2, 2] += hy * u02 - hx * u12 - u22
        H[0, 1] += a01
        H[1, 0] += a01
        H[0, 2] += a02
        H[2, 0] += a02
        H[1, 2] += a12
        H[2, 1] += a12
        v0 = w00 * e0 + w01 * e1 + w02 * e2  # W r
        v1 = w01 * e0 + w11 * e1 + w12 * e2
        v2 = w02 * e0 + w12 * e1 + w22 * e2
        g[0] += -c * v0 + s * v1
        g[1] += -s * v0 - c * v1
        g[2] += hy * v0 - hx * v1 - v2
        rWr += e0 * v0 + e1 * v1 + e2 * v2
    return H, g, rWr


@numba.njit(cache=True)
def _inv3(a, out):
    """Inverse of a 3x3 matrix into out (3, 3), by its adjugate; returns the determinant."""
    a00, a01, a02 = a[0, 0], a[0, 1], a[0, 2]
    a10, a11, a12 = a[1, 0], a[1, 1], a[1, 2]
    a20, a21, a22 = a[2, 0], a[2, 1], a[2, 2]
    c00, c01, c02 = a11 * a22 - a12 * a21, a12 * a20 - a10 * a22, a10 * a21 - a11 * a20
    det = a00 * c00 + a01 * c01 + a02 * c02
    if det == 0.0:
        return det
    out[0, 0], out[0, 1], out[0, 2] = c00 / det, (a02 * a21 - a01 * a22) / det, \
        (a01 * a12 - a02 * a11) / det
    out[1, 0], out[1, 1], out[1, 2] = c01 / det, (a00 * a22 - a02 * a20) / det, \
        (a02 * a10 - a00 * a12) / det
    out[2, 0], out[2, 1], out[2, 2] = c02 / det, (a01 * a20 - a00 * a21) / det, \
        (a00 * a11 - a01 * a10) / det
    return det


@numba.njit(cache=True)
def ekf_update(pose, cov, lin, W, det_R, m, p, phi, iterations, relinearise_tol, likelihood):
    """Iterated EKF update of a pose (3,) with covariance (3, 3) by n matched detections.

    lin (n, 5) the linearisations at the prior pose, W (n, 6) and det R (n,) of their residual
    covariances, m (n, 3) their crosses, p (n, 2) and phi (n,) their observations. One stacked
    measurement: ``H = P0^-1 + sum J^T W J``, ``step = H^-1 sum J^T W r``, ``x = x0 - step``;
    up to ``iterations - 1`` relinearisations, each only while the step's second-order error
    ``|dth| (|dxy| + h_max |dth| / 2)`` (h_max = max |h|) exceeds ``relinearise_tol`` of the
    posterior position sigma: ``step = H^-1 (sum J^T W r + P0^-1 (x - x0))``. With likelihood,
    the innovation log-likelihood ``-(r^T S^-1 r + log det S) / 2``, ``S = J P0 J^T + R`` of the
    stacked measurement, by the matrix inversion and determinant lemmas:
    ``r^T S^-1 r = sum r^T W r - g^T step`` and ``det S = prod det R * det H * det P0``.
    Returns pose (3,), cov = H^-1 (3, 3), the log-likelihood (0 without likelihood), the
    linearisations (n, 5) last used and the heading they were taken at, and ok (False: a
    singular matrix; nothing else is meaningful then).
    """
    n = lin.shape[0]
    P0_inv = np.empty((3, 3))
    det_P0 = _inv3(cov, P0_inv)
    H_inv = np.empty((3, 3))
    x = pose.copy()
    log_l = 0.0
    if det_P0 == 0.0:
        return x, H_inv, log_l, lin, pose[2], False
    x0, y0, th0 = pose[0], pose[1], pose[2]
    c, s = math.cos(th0), math.sin(th0)
    H, g, rWr = normal_equations(P0_inv, c, s, lin, W)
    det_H = _inv3(H, H_inv)
    if det_H == 0.0:
        return x, H_inv, log_l, lin, th0, False
    step = np.empty(3)
    for i in range(3):
        step[i] = H_inv[i, 0] * g[0] + H_inv[i, 1] * g[1] + H_inv[i, 2] * g[2]
    if likelihood:
        maha = rWr - (g[0] * step[0] + g[1] * step[1] + g[2] * step[2])
        logdet = 0.0
        for i in range(n):
            logdet += math.log(det_R[i])
        logdet += math.log(det_H) + math.log(det_P0)
        log_l = -0.5 * (maha + logdet)
    x[0], x[1], x[2] = x0 - step[0], y0 - step[1], th0 - step[2]
    lin_now = lin
    th_lin = th0
    h_max = 0.0
    for i in range(n):
        h_max = max(h_max, lin[i, 3] * lin[i, 3] + lin[i, 4] * lin[i, 4])
    h_max = math.sqrt(h_max)
    for _ in range(iterations - 1):
        dth = abs(step[2])
        eps = dth * (math.hypot(step[0], step[1]) + 0.5 * h_max * dth)
        if eps * eps < relinearise_tol * relinearise_tol * min(H_inv[0, 0], H_inv[1, 1]):
            break
        th_lin = x[2]
        c, s = math.cos(th_lin), math.sin(th_lin)
        lin_now = np.empty((n, 5))
        for i in range(n):
            _linearise(x[0], x[1], x[2], c, s, m[i, 0], m[i, 1], m[i, 2], p[i, 0], p[i, 1], phi[i],
                       lin_now[i])
        H, g, _ = normal_equations(P0_inv, c, s, lin_now, W)
        if _inv3(H, H_inv) == 0.0:
            return x, H_inv, log_l, lin_now, th_lin, False
        d0, d1 = x[0] - x0, x[1] - y0
        d2 = (x[2] - th0 + math.pi) % (2 * math.pi) - math.pi
        g0 = g[0] + (P0_inv[0, 0] * d0 + P0_inv[0, 1] * d1 + P0_inv[0, 2] * d2)
        g1 = g[1] + (P0_inv[1, 0] * d0 + P0_inv[1, 1] * d1 + P0_inv[1, 2] * d2)
        g2 = g[2] + (P0_inv[2, 0] * d0 + P0_inv[2, 1] * d1 + P0_inv[2, 2] * d2)
        for i in range(3):
            step[i] = H_inv[i, 0] * g0 + H_inv[i, 1] * g1 + H_inv[i, 2] * g2
        x[0], x[1], x[2] = x[0] - step[0], x[1] - step[1], x[2] - step[2]
    x[2] = (x[2] + math.pi) % (2 * math.pi) - math.pi
    return x, H_inv, log_l, lin_now, th_lin, True


@numba.njit(cache=True)
def track_update(pose, cov, p, R, W, det_R, phi, j, xyt, map_cov, use_map_cov, gate,
                 iterations, relinearise_tol, likelihood):
    """``associate`` then ``ekf_update`` on the matched detections: one hypothesis's frame.

    Returns assign (K,), the matched crosses (n,), pose (3,), cov (3, 3), the log-likelihood,
    the linearisations (n, 5) last used with their heading, W (n, 6) of the matched, ok and the
    fit's consistency statistics (``fit_stats``; zeros and NaN without a match).
    With no match the pose and covariance are the prior's (copies).
    """
    assign, _, lin, Rb, Wb, det_Rb, pb = associate(pose, cov, p, R, W, det_R, phi, j, xyt,
                                                  map_cov, use_map_cov, gate)
    n = 0
    for i in range(assign.shape[0]):
        if assign[i] >= 0:
            n += 1
    rows = np.empty(n, np.int64)
    n = 0
    for i in range(assign.shape[0]):
        if assign[i] >= 0:
            rows[n] = i
            n += 1
    used = assign[rows]
    if n == 0:
        return (assign, used, pose.copy(), cov.copy(), 0.0, lin[rows], pose[2], Wb[rows], True,
                (0.0, 0.0, 0.0, 0.0, 0.0, np.nan))
    x, P, log_l, lin_last, th_lin, ok = ekf_update(
        pose, cov, lin[rows], Wb[rows], det_Rb[rows], xyt[used], pb[rows], phi[rows],
        iterations, relinearise_tol, likelihood)
    stats = fit_stats(x, pose, cov, P, xyt[used], pb[rows], phi[rows], Rb[rows]) if ok \
        else (0.0, 0.0, 0.0, 0.0, 0.0, np.nan)
    return assign, used, x, P, log_l, lin_last, th_lin, Wb[rows], ok, stats


@numba.njit(cache=True)
def fit_stats(x, pose0, P0, P, m, p, phi, R):
    """How well an update's matched detections and its prior agree with the posterior pose x.

    m (n, 3) the matched crosses, p (n, 2), phi (n,) their observations, R (n, 6) their residual
    covariances; pose0, P0 the prior, P the posterior covariance. With the post-fit residuals
    ``e = (R(theta)^T (m_xy - xy) - p, (m_theta - theta - phi) mod pi/2)`` returns six floats:
    the angle part ``sum e_t^2 / R_tt``, the position part ``sum e_xy^T R_xy^-1 e_xy``, the
    weighted sums ``sum e_t / R_tt`` and ``sum 1 / R_tt`` (the angle residuals' weighted mean),
    ``sum e_t^2`` and the motion test ``d^T (P0 - P)^-1 d``, ``d = x - pose0``: the correction
    the crosses made to the prediction, whose covariance is ``P0 - P`` for a consistent filter
    (NaN when that is not positive definite).
    """
    a_sum = p_sum = ew = w = e2s = 0.0
    c, s = math.cos(x[2]), math.sin(x[2])
    for i in range(m.shape[0]):
        dx, dy = m[i, 0] - x[0], m[i, 1] - x[1]
        e0 = c * dx + s * dy - p[i, 0]
        e1 = -s * dx + c * dy - p[i, 1]
        e2 = (m[i, 2] - x[2] - phi[i] + _HALF) % QUARTER - _HALF
        r00, r01, r11, r22 = R[i, 0], R[i, 1], R[i, 3], R[i, 5]
        a_sum += e2 * e2 / r22
        p_sum += (r11 * e0 * e0 - 2.0 * r01 * e0 * e1 + r00 * e1 * e1) / (r00 * r11 - r01 * r01)
        ew += e2 / r22
        w += 1.0 / r22
        e2s += e2 * e2
    # D = P0 - P, symmetric; d^T D^-1 d by the adjugate
    d00, d01, d02 = P0[0, 0] - P[0, 0], P0[0, 1] - P[0, 1], P0[0, 2] - P[0, 2]
    d11, d12, d22 = P0[1, 1] - P[1, 1], P0[1, 2] - P[1, 2], P0[2, 2] - P[2, 2]
    k00, k01, k02 = d11 * d22 - d12 * d12, d12 * d02 - d01 * d22, d01 * d12 - d11 * d02
    det = d00 * k00 + d01 * k01 + d02 * k02
    motion = np.nan
    if d00 > 0.0 and d00 * d11 - d01 * d01 > 0.0 and det > 0.0:
        v0, v1 = x[0] - pose0[0], x[1] - pose0[1]
        v2 = (x[2] - pose0[2] + math.pi) % (2 * math.pi) - math.pi
        motion = (k00 * v0 * v0 + (d00 * d22 - d02 * d02) * v1 * v1 + (d00 * d11 - d01 * d01)
                  * v2 * v2 + 2.0 * (k01 * v0 * v1 + k02 * v0 * v2
                                     + (d02 * d01 - d00 * d12) * v1 * v2)) / det
    return a_sum, p_sum, ew, w, e2s, motion


def warm_up():
    """Compile (or load from the cache) every kernel with the argument types the localizer uses,
    so that the first frame does not pay for it."""
    rays_a, da_dq = np.zeros((1, 2)), np.eye(2)[None] * 1e-3
    arm_angles(np.array([0.3]), np.eye(2)[None], 2)
    p, _, R, W, det_R = frame_observations(rays_a, da_dq, np.ones(1), np.ones(1), 0.0, 0.0, 1e-4)
    track_update(np.zeros(3), np.eye(3), p, R, W, det_R, np.zeros(1), np.zeros((1, 1), np.int64),
                 np.zeros((1, 3)), np.zeros((1, 3, 3)), False, 10.0, 2, 0.01, True)
