"""Compiled per-frame loop of the survey's association front end (numba, ``cache=True``).

survey.solve.frontend describes the method; this module runs its sequential part -- prediction,
gating, the robust pose update and the incremental map's bookkeeping -- as loops over floats,
frame after frame, and returns to Python only on the frames where a loop-closure attempt needs
``ceilnav.localize.global_localization.GlobalLocalizer``. A frame of the survey has a handful of
detections, so written as numpy calls its 3x3 algebra costs far more in call overhead than in
arithmetic.

The formulas are compiled copies of the planar algebra of the model, each with the numpy form
that is its specification (tests/test_frontend_fast.py checks them against it to 1e-12):

=========================  ===========================================================
kernel                      specification
=========================  ===========================================================
``predict``                 ``ceilnav.model.odometry.predict`` (EKF prediction)
``cross_factor``            ``ceilnav.model.factors.cross_residual`` (planar residual, pose Jacobian)
``innovation_m2``           the gate's ``nu^T S^-1 nu`` with ``S = J P J^T + R_a + R_m``
``pose_update``             Gauss-Newton on the prior plus the matched crosses
``pair_match_possible``     ``GlobalLocalizer._pair_candidates`` finds no candidate -> False
``inlier_triple_possible``  no pose has 3 inliers of ``GlobalLocalizer._verify`` -> False
=========================  ===========================================================

The planar cross factor of a detection (robot-frame point p, arm angle phi) of a cross
``m = (m_x, m_y, theta_m)`` from a pose ``x = (x, y, theta)``:
``h = R(theta)^T (m_xy - x_xy)``, ``r = [h - p, quarter_diff(theta_m - theta, phi)]``, pose
Jacobian ``J = [[-c, -s, h_y], [s, -c, -h_x], [0, 0, -1]]`` (c, s = cos, sin theta). No camera or
lens here: the detections come in already placed on the ceiling by ``ceilnav.model.camera``
(``planar_obs``), and the model stays written once there.

The incremental map (the "store") is a set of arrays of capacity K (one cross per detection at
most): ``xy`` (K, 2), ``z4`` (K, 2) the running mean of ``exp(4 i theta)`` as (re, im), ``th``
(K,), ``cells`` (K, 2) the landmark index cell it was filed under when created, ``n_obs`` (K,),
``seen`` (K,) the odometer when last seen; ``state`` (4,) int64: number of crosses, frame of the
last loop-closure attempt, its consistency count, and the number of crosses the attempt's window
holds (returned to Python).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from ceilnav.localize import _kernels as _loc_kernels
from ceilnav.model.angles import QUARTER

_HALF = QUARTER / 2
_TWO_PI = 2.0 * math.pi

# indices into the int64 state array
SIZE, LAST, COUNT, N_NEAR = 0, 1, 2, 3


@numba.njit(cache=True)
def _wrap(a):
    return (a + math.pi) % _TWO_PI - math.pi


@numba.njit(cache=True)
def predict(pose, P, delta, Q):
    """``ceilnav.model.odometry.predict`` in place on pose (3,) and P (3, 3): x' = x (+) delta,
    ``P' = F P F^T + G Q G^T`` with ``F = [[1, 0, a], [0, 1, b], [0, 0, 1]]``,
    ``G = blockdiag(R(theta), 1)`` (a, b: the new position's derivatives by the heading)."""
    x, y, th = pose[0], pose[1], pose[2]
    dx, dy = delta[0], delta[1]
    c, s = math.cos(th), math.sin(th)
    pose[0], pose[1], pose[2] = x + c * dx - s * dy, y + s * dx + c * dy, _wrap(th + delta[2])
    a, b = -s * dx - c * dy, c * dx - s * dy
    p00, p01, p02 = P[0, 0], P[0, 1], P[0, 2]
    p10, p11, p12 = P[1, 0], P[1, 1], P[1, 2]
    p20, p21, p22 = P[2, 0], P[2, 1], P[2, 2]
    q00, q01, q02 = Q[0, 0], Q[0, 1], Q[0, 2]
    q10, q11, q12 = Q[1, 0], Q[1, 1], Q[1, 2]
    q20, q21, q22 = Q[2, 0], Q[2, 1], Q[2, 2]
    f00, f01, f02 = p00 + a * p20, p01 + a * p21, p02 + a * p22  # F P
    f10, f11, f12 = p10 + b * p20, p11 + b * p21, p12 + b * p22
    g00, g01, g02 = c * q00 - s * q10, c * q01 - s * q11, c * q02 - s * q12  # G Q
    g10, g11, g12 = s * q00 + c * q10, s * q01 + c * q11, s * q02 + c * q12
    P[0, 0] = f00 + a * f02 + (c * g00 - s * g01)
    P[0, 1] = f01 + b * f02 + (s * g00 + c * g01)
    P[0, 2] = f02 + g02
    P[1, 0] = f10 + a * f12 + (c * g10 - s * g11)
    P[1, 1] = f11 + b * f12 + (s * g10 + c * g11)
    P[1, 2] = f12 + g12
    P[2, 0] = p20 + a * p22 + (c * q20 - s * q21)
    P[2, 1] = p21 + b * p22 + (s * q20 + c * q21)
    P[2, 2] = p22 + q22


# ``cross_residual`` of one detection into out (5,): residual (e0, e1, e2) and h (hx, hy), from
# (x, y, th, c, s, m0, m1, m2, p0, p1, phi, out) (c, s: cos, sin th; the pose Jacobian is J
# above): the runtime localizer's own compiled form
cross_factor = _loc_kernels._linearise


@numba.njit(cache=True)
def _jpjt(c, s, hx, hy, P, out):
    """The six entries (00, 01, 02, 11, 12, 22) of ``J P J^T`` into out (6,)."""
    a0 = -c * P[0, 0] - s * P[1, 0] + hy * P[2, 0]  # rows of J P
    a1 = -c * P[0, 1] - s * P[1, 1] + hy * P[2, 1]
    a2 = -c * P[0, 2] - s * P[1, 2] + hy * P[2, 2]
    b0 = s * P[0, 0] - c * P[1, 0] - hx * P[2, 0]
    b1 = s * P[0, 1] - c * P[1, 1] - hx * P[2, 1]
    b2 = s * P[0, 2] - c * P[1, 2] - hx * P[2, 2]
    out[0] = -c * a0 - s * a1 + hy * a2
    out[1] = s * a0 - c * a1 - hx * a2
    out[2] = -a2
    out[3] = s * b0 - c * b1 - hx * b2
    out[4] = -b2
    out[5] = P[2, 2]


@numba.njit(cache=True)
def _mahalanobis3(q, e0, e1, e2):
    """``r^T S^-1 r`` for S given by its six entries q, by the adjugate."""
    q00, q01, q02, q11, q12, q22 = q[0], q[1], q[2], q[3], q[4], q[5]
    k00, k01, k02 = q11 * q22 - q12 * q12, q12 * q02 - q01 * q22, q01 * q12 - q11 * q02
    return (k00 * e0 * e0 + (q00 * q22 - q02 * q02) * e1 * e1 + (q00 * q11 - q01 * q01) * e2 * e2
            + 2.0 * (k01 * e0 * e1 + k02 * e0 * e2 + (q02 * q01 - q00 * q12) * e1 * e2)) \
        / (q00 * k00 + q01 * k01 + q02 * k02)


@numba.njit(cache=True)
def innovation_m2(pose, P, p, cov, phi, var_phi, ids, var_m, xy, th):
    """``m2 = nu^T S^-1 nu`` (A, B) of every detection against every cross of ``ids``.

    p (A, 2), cov (A, 2, 2), phi (A,), var_phi (A,) the detections (var_phi includes the angle
    floor); ids (B,) crosses, var_m (B,) their map variances;
    ``S = J P J^T + blockdiag(cov + v I, var_phi + v)``.
    """
    na, nm = p.shape[0], ids.shape[0]
    c, s = math.cos(pose[2]), math.sin(pose[2])
    m2 = np.empty((na, nm))
    li = np.empty(5)
    q = np.empty(6)
    for a in range(na):
        for m in range(nm):
            j = ids[m]
            cross_factor(pose[0], pose[1], pose[2], c, s, xy[j, 0], xy[j, 1], th[j],
                         p[a, 0], p[a, 1], phi[a], li)
            _jpjt(c, s, li[3], li[4], P, q)
            v = var_m[m]
            q[0] += cov[a, 0, 0] + v
            q[1] += cov[a, 0, 1]
            q[3] += cov[a, 1, 1] + v
            q[5] += var_phi[a] + v
            m2[a, m] = _mahalanobis3(q, li[0], li[1], li[2])
    return m2


@numba.njit(cache=True)
def greedy_matches(m2, ids, gate_m2, out):
    """One-to-one matches from m2 (A, B): pairs with ``m2 <= gate_m2`` taken best first, one
    detection per cross. out (A,) gets the cross id ``ids[m]`` per detection or -1."""
    na, nm = m2.shape
    out[:] = -1
    flat = m2.ravel()
    cand = np.flatnonzero(flat <= gate_m2)
    order = np.argsort(flat[cand], kind="mergesort")
    used_m = np.zeros(nm, np.bool_)
    for o in range(cand.shape[0]):
        k = cand[order[o]]
        a, m = k // nm, k % nm
        if out[a] >= 0 or used_m[m]:
            continue
        used_m[m] = True
        out[a] = ids[m]


@numba.njit(cache=True)
def _inv_sym3(a00, a01, a02, a11, a12, a22, out):
    """Inverse of a symmetric 3x3 matrix (upper triangle given) by cofactors into out (3, 3)."""
    c00, c01, c02 = a11 * a22 - a12 * a12, a02 * a12 - a01 * a22, a01 * a12 - a02 * a11
    c11, c12, c22 = a00 * a22 - a02 * a02, a01 * a02 - a00 * a12, a00 * a11 - a01 * a01
    det = a00 * c00 + a01 * c01 + a02 * c02
    out[0, 0], out[0, 1], out[0, 2] = c00 / det, c01 / det, c02 / det
    out[1, 0], out[1, 1], out[1, 2] = c01 / det, c11 / det, c12 / det
    out[2, 0], out[2, 1], out[2, 2] = c02 / det, c12 / det, c22 / det


@numba.njit(cache=True)
def pose_update(pose0, P0, m_xyt, p, cov, phi, var_phi, var_m, iterations, pose_out, P_out):
    """Gauss-Newton on the prior (pose0, P0) plus n planar cross residuals.

    m_xyt (n, 3) crosses, p (n, 2), cov (n, 2, 2), phi (n,), var_phi (n,) (angle floor included),
    var_m (n,). ``H = P0^-1 + sum J^T W J``, ``g = P0^-1 (x - x0) + sum J^T W r``,
    ``x <- x - H^-1 g`` (heading wrapped), ``W = blockdiag((cov + v I)^-1, 1 / (var_phi + v))``.
    pose_out (3,), P_out = H^-1 (3, 3) of the last iteration.
    """
    n = m_xyt.shape[0]
    info0 = np.empty((3, 3))
    _inv_sym3(P0[0, 0], P0[0, 1], P0[0, 2], P0[1, 1], P0[1, 2], P0[2, 2], info0)
    w00, w01, w11, w22 = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    for i in range(n):
        a, b, d = cov[i, 0, 0] + var_m[i], cov[i, 0, 1], cov[i, 1, 1] + var_m[i]
        det = a * d - b * b
        w00[i], w01[i], w11[i] = d / det, -b / det, a / det
        w22[i] = 1.0 / (var_phi[i] + var_m[i])
    x, y, th = pose0[0], pose0[1], pose0[2]
    li = np.empty(5)
    for _ in range(iterations):
        c, s = math.cos(th), math.sin(th)
        h00 = h01 = h02 = h11 = h12 = h22 = 0.0
        g0 = g1 = g2 = 0.0
        for i in range(n):
            cross_factor(x, y, th, c, s, m_xyt[i, 0], m_xyt[i, 1], m_xyt[i, 2], p[i, 0], p[i, 1],
                         phi[i], li)
            e0, e1, e2, hx, hy = li[0], li[1], li[2], li[3], li[4]
            # W J's columns (J's columns: (-c, s, 0), (-s, -c, 0), (hy, -hx, -1))
            u00, u10 = -c * w00[i] + s * w01[i], -c * w01[i] + s * w11[i]
            u01, u11 = -s * w00[i] - c * w01[i], -s * w01[i] - c * w11[i]
            u02, u12, u22 = hy * w00[i] - hx * w01[i], hy * w01[i] - hx * w11[i], -w22[i]
            h00 += -c * u00 + s * u10
            h01 += -c * u01 + s * u11
            h02 += -c * u02 + s * u12
            h11 += -s * u01 - c * u11
            h12 += -s * u02 - c * u12
            h22 += hy * u02 - hx * u12 - u22
            v0, v1, v2 = w00[i] * e0 + w01[i] * e1, w01[i] * e0 + w11[i] * e1, w22[i] * e2
            g0 += -c * v0 + s * v1
            g1 += -s * v0 - c * v1
            g2 += hy * v0 - hx * v1 - v2
        d0, d1, d2 = x - pose0[0], y - pose0[1], _wrap(th - pose0[2])
        g0 += info0[0, 0] * d0 + info0[0, 1] * d1 + info0[0, 2] * d2
        g1 += info0[1, 0] * d0 + info0[1, 1] * d1 + info0[1, 2] * d2
        g2 += info0[2, 0] * d0 + info0[2, 1] * d1 + info0[2, 2] * d2
        _inv_sym3(info0[0, 0] + h00, info0[0, 1] + h01, info0[0, 2] + h02, info0[1, 1] + h11,
                  info0[1, 2] + h12, info0[2, 2] + h22, P_out)
        x = x - (P_out[0, 0] * g0 + P_out[0, 1] * g1 + P_out[0, 2] * g2)
        y = y - (P_out[1, 0] * g0 + P_out[1, 1] * g1 + P_out[1, 2] * g2)
        th = _wrap(th - (P_out[2, 0] * g0 + P_out[2, 1] * g1 + P_out[2, 2] * g2))
    pose_out[0], pose_out[1], pose_out[2] = x, y, th


@numba.njit(cache=True)
def robust_update(pose, P, p, cov, phi, var_phi, matched, xy, th, n_obs, seen, odometer,
                  map_sigma, drift_per_m, gate_m2, min_mature):
    """The front end's robust update, in place on pose (3,), P (3, 3) and matched (A,).

    The pose is updated on the matched crosses with at least ``min_mature`` detections when there
    are any (else on all matched); then every match's diagonal whitened residual
    ``sum r_i^2 / var_i`` at the new pose must pass ``gate_m2``, else the worst is dropped and the
    update redone from the prior. With no match left the prior stays.
    """
    na = matched.shape[0]
    new_pose = np.empty(3)
    new_P = np.empty((3, 3))
    li = np.empty(5)
    for _ in range(na):
        good = np.flatnonzero(matched >= 0)
        ng = good.shape[0]
        if ng == 0:
            return
        n_mature = 0
        for i in range(ng):
            if n_obs[matched[good[i]]] >= min_mature:
                n_mature += 1
        use = np.empty(n_mature if n_mature else ng, np.int64)
        k = 0
        for i in range(ng):
            if n_mature == 0 or n_obs[matched[good[i]]] >= min_mature:
                use[k] = good[i]
                k += 1
        nu = use.shape[0]
        m_xyt = np.empty((nu, 3))
        vm = np.empty(nu)
        for i in range(nu):
            j = matched[use[i]]
            m_xyt[i, 0], m_xyt[i, 1], m_xyt[i, 2] = xy[j, 0], xy[j, 1], th[j]
            vm[i] = (map_sigma + drift_per_m * (odometer - seen[j])) ** 2
        pose_update(pose, P, m_xyt, p[use], cov[use], phi[use], var_phi[use], vm, 3,
                    new_pose, new_P)
        c, s = math.cos(new_pose[2]), math.sin(new_pose[2])
        worst, worst_m2 = -1, -1.0
        for i in range(ng):
            a = good[i]
            j = matched[a]
            v = (map_sigma + drift_per_m * (odometer - seen[j])) ** 2
            cross_factor(new_pose[0], new_pose[1], new_pose[2], c, s, xy[j, 0], xy[j, 1], th[j],
                         p[a, 0], p[a, 1], phi[a], li)
            m2 = (li[0] * li[0] / (cov[a, 0, 0] + v) + li[1] * li[1] / (cov[a, 1, 1] + v)
                  + li[2] * li[2] / (var_phi[a] + v))
            if m2 > worst_m2:
                worst, worst_m2 = a, m2
        if worst_m2 <= gate_m2:
            pose[:] = new_pose
            P[:, :] = new_P
            return
        matched[worst] = -1


@numba.njit(cache=True)
def add_and_observe(pose, p, phi, matched, xy, z4, th, cells, n_obs, seen, state, odometer,
                    forget, cell):
    """Unmatched detections start crosses; then every detection updates its cross.

    World point ``w = x_xy + R(theta) p``, ``z = exp(4 i (phi + theta))``; a new cross is filed
    under the cell ``floor(w / cell)``; the running means use the weight
    ``a = max(1 / n, forget)``: ``xy <- (1 - a) xy + a w``, ``z4 <- (1 - a) z4 + a z``,
    ``th = arg(z4) / 4 (mod pi/2)``. matched (A,) gets the new ids.
    """
    c, s = math.cos(pose[2]), math.sin(pose[2])
    for a in range(matched.shape[0]):
        w0 = pose[0] + c * p[a, 0] - s * p[a, 1]
        w1 = pose[1] + s * p[a, 0] + c * p[a, 1]
        ang = 4.0 * (phi[a] + pose[2])
        zr, zi = math.cos(ang), math.sin(ang)
        j = matched[a]
        if j < 0:
            j = state[SIZE]
            state[SIZE] += 1
            matched[a] = j
            xy[j, 0], xy[j, 1] = w0, w1
            z4[j, 0], z4[j, 1] = zr, zi
            th[j] = (math.atan2(zi, zr) / 4) % QUARTER
            cells[j, 0], cells[j, 1] = math.floor(w0 / cell), math.floor(w1 / cell)
            n_obs[j] = 0
        n_obs[j] += 1
        wt = max(1.0 / n_obs[j], forget)
        xy[j, 0] = (1 - wt) * xy[j, 0] + wt * w0
        xy[j, 1] = (1 - wt) * xy[j, 1] + wt * w1
        z4[j, 0] = (1 - wt) * z4[j, 0] + wt * zr
        z4[j, 1] = (1 - wt) * z4[j, 1] + wt * zi
        th[j] = (math.atan2(z4[j, 1], z4[j, 0]) / 4) % QUARTER
        seen[j] = odometer


@numba.njit(cache=True)
def finish_frame(f, pose, P, starts, rows, p, cov, phi, var_phi, matched, xy, z4, th, cells,
                 n_obs, seen, state, odometer, map_sigma, drift_per_m, gate_m2, forget, cell,
                 assoc, poses):
    """The end of frame f: robust update on ``matched``, new crosses, running means, outputs."""
    r0, r1 = starts[f], starts[f + 1]
    robust_update(pose, P, p[r0:r1], cov[r0:r1], phi[r0:r1], var_phi[r0:r1], matched, xy, th,
                  n_obs, seen, odometer[f], map_sigma, drift_per_m, gate_m2, 3)
    add_and_observe(pose, p[r0:r1], phi[r0:r1], matched, xy, z4, th, cells, n_obs, seen, state,
                    odometer[f], forget, cell)
    for a in range(r1 - r0):
        assoc[rows[r0 + a]] = matched[a]
    poses[f, 0], poses[f, 1], poses[f, 2] = pose[0], pose[1], pose[2]


@numba.njit(cache=True)
def run(f0, pose, P, deltas, Q, odometer, starts, rows, p, cov, phi, var_phi, xy, z4, th, cells,
        n_obs, seen, state, assoc, poses, matched_buf, near_buf, reach, recent_m, map_sigma,
        drift_per_m, gate_m2, forget, cell, loop_every, loop_window_m, loop_min_detections):
    """Frames f0, f0 + 1, ... until the end (returns the number of frames) or until a frame
    whose loop-closure attempt needs the GlobalLocalizer (returns that frame).

    Per frame: prediction (deltas (N, 3), Q (N, 3, 3), from the second frame on), the crosses
    filed in the cells that meet the frame's box, the recent ones (seen within recent_m of
    driving, odometer (N,)) gated. When at least two are old and ``loop_every`` frames have
    passed since the last attempt, an attempt is made: with fewer than ``loop_min_detections``
    detections or fewer than two old crosses within ``loop_window_m + reach`` of the pose it
    fails here (consistency count reset); else the frame is returned with its gated matches in
    matched_buf[:A] and those old crosses (ascending ids) in near_buf[:state[N_NEAR]], and
    Python finishes it (``finish_frame``). Otherwise the frame is finished here.
    """
    n = poses.shape[0]
    for f in range(f0, n):
        if f > 0:
            predict(pose, P, deltas[f], Q[f])
        r0, r1 = starts[f], starts[f + 1]
        na = r1 - r0
        if na == 0:
            poses[f, 0], poses[f, 1], poses[f, 2] = pose[0], pose[1], pose[2]
            continue
        odo_f = odometer[f]
        size = state[SIZE]
        lo0 = math.floor((pose[0] - reach - 0.5) / cell)
        lo1 = math.floor((pose[1] - reach - 0.5) / cell)
        hi0 = math.floor((pose[0] + reach + 0.5) / cell)
        hi1 = math.floor((pose[1] + reach + 0.5) / cell)
        n_recent, n_old = 0, 0
        recent = np.empty(size, np.int64)
        old = np.empty(size, np.int64)
        for j in range(size):
            if cells[j, 0] >= lo0 and cells[j, 0] <= hi0 and cells[j, 1] >= lo1 \
                    and cells[j, 1] <= hi1:
                if odo_f - seen[j] <= recent_m:
                    recent[n_recent] = j
                    n_recent += 1
                else:
                    old[n_old] = j
                    n_old += 1
        matched = matched_buf[:na]
        matched[:] = -1
        if n_recent:
            ids = recent[:n_recent]
            var_m = np.empty(n_recent)
            for m in range(n_recent):
                var_m[m] = (map_sigma + drift_per_m * (odo_f - seen[ids[m]])) ** 2
            m2 = innovation_m2(pose, P, p[r0:r1], cov[r0:r1], phi[r0:r1], var_phi[r0:r1], ids,
                               var_m, xy, th)
            greedy_matches(m2, ids, gate_m2, matched)
        if n_old >= 2 and f - state[LAST] >= loop_every:
            state[LAST] = f
            n_near = 0
            if na >= loop_min_detections:
                lim = loop_window_m + reach
                for k in range(n_old):
                    j = old[k]
                    if math.hypot(xy[j, 0] - pose[0], xy[j, 1] - pose[1]) <= lim:
                        near_buf[n_near] = j
                        n_near += 1
            if n_near >= 2:
                state[N_NEAR] = n_near
                return f
            state[COUNT] = 0
        finish_frame(f, pose, P, starts, rows, p, cov, phi, var_phi, matched, xy, z4, th, cells,
                     n_obs, seen, state, odometer, map_sigma, drift_per_m, gate_m2, forget, cell,
                     assoc, poses)
    return n


@numba.njit(cache=True)
def _distances(xyt):
    """(M, M) distances between the crosses xyt (M, 3) (by sqrt: the callers' tolerances are
    widened far beyond its rounding)."""
    m = xyt.shape[0]
    out = np.zeros((m, m))
    for i in range(m):
        for j in range(i + 1, m):
            dx, dy = xyt[j, 0] - xyt[i, 0], xyt[j, 1] - xyt[i, 1]
            out[i, j] = out[j, i] = math.sqrt(dx * dx + dy * dy)
    return out


@numba.njit(cache=True)
def pair_match_possible(p, cov, var_phi, phi, map_xyt, max_dist, n_sigma, map_var_xy,
                        map_var_theta, slack):
    """False only if ``GlobalLocalizer._pair_candidates`` (one ceiling level) finds no candidate.

    p (A, 2), cov (A, 2, 2), var_phi (A,), phi (A,): the detections as the localizer places them;
    map_xyt (M, 3) its map. For every detection pair (a < b: a superset of the pairs the localizer
    queries) and every ordered map pair (i, j) closer than max_dist: the length
    ``|d_ij - d_ab| <= tol_d``, the relative angle ``|quarter_diff(dtheta_ij, phi_b - phi_a)|
    <= tol_t`` and the arm check of the pose from the pair (the seed's 1.4 heading,
    ``|quarter_diff(theta_i - theta, phi_a)| <= tol_arm``), each tolerance ``n_sigma`` sigmas
    as the localizer computes them, widened by the relative ``slack`` (so that rounding cannot
    make this say False where the localizer finds a candidate).
    """
    na, nm = p.shape[0], map_xyt.shape[0]
    grow = 1.0 + slack
    dist = _distances(map_xyt)
    for a in range(na):
        for b in range(a + 1, na):
            dpx, dpy = p[b, 0] - p[a, 0], p[b, 1] - p[a, 1]
            d = math.hypot(dpx, dpy)
            ux, uy = dpx / max(d, 1e-12), dpy / max(d, 1e-12)
            c00 = cov[a, 0, 0] + cov[b, 0, 0]
            c01 = cov[a, 0, 1] + cov[b, 0, 1]
            c10 = cov[a, 1, 0] + cov[b, 1, 0]
            c11 = cov[a, 1, 1] + cov[b, 1, 1]
            var_d = ux * (c00 * ux + c01 * uy) + uy * (c10 * ux + c11 * uy) + 2 * map_var_xy
            var_t = var_phi[a] + var_phi[b] + 2 * map_var_theta
            tol_d = n_sigma * math.sqrt(var_d) * grow
            tol_t = n_sigma * math.sqrt(var_t) * grow
            tol_arm = n_sigma * math.sqrt(var_phi[a] + map_var_theta) * grow
            if d > max_dist * grow + tol_d:
                continue
            dth = phi[b] - phi[a]
            # the pose from the pair: obs_a - obs_b against m_i - m_j
            ox, oy = p[a, 0] - p[b, 0], p[a, 1] - p[b, 1]
            for i in range(nm):
                for j in range(nm):
                    dij = dist[i, j]
                    if i == j or dij > max_dist * grow or abs(dij - d) > tol_d:
                        continue
                    dmx, dmy = map_xyt[i, 0] - map_xyt[j, 0], map_xyt[i, 1] - map_xyt[j, 1]
                    dthij = (map_xyt[j, 2] - map_xyt[i, 2]) % QUARTER
                    if abs((dthij - dth + _HALF) % QUARTER - _HALF) > tol_t:
                        continue
                    theta = math.atan2(-oy * dmx + ox * dmy, ox * dmx + oy * dmy)
                    if abs((map_xyt[i, 2] - theta - phi[a] + _HALF) % QUARTER - _HALF) <= tol_arm:
                        return True
    return False


@numba.njit(cache=True)
def inlier_triple_possible(p, cov, var_phi, phi, map_xyt, gate_m2, map_var_xy, map_var_theta,
                           slack):
    """False only if no pose makes three detections inliers of ``GlobalLocalizer._verify``.

    p (A, 2), cov (A, 2, 2), var_phi (A,), phi (A,) as for ``pair_match_possible``; map_xyt
    (M, 3). A detection a is an inlier of cross i at pose x when
    ``|x (+) p_a - m_i|^2 / var_a + quarter_diff(theta_i - theta_x, phi_a)^2 / vt_a < gate``
    (``var_a = tr(cov_a) / 2 + map_var_xy``, ``vt_a = var_phi_a + map_var_theta``), so within
    ``r_a = sqrt(gate var_a)`` and ``t_a = sqrt(gate vt_a)``. Two inliers a -> i, b -> j of one
    pose (a rigid motion) then satisfy ``| |p_a - p_b| - |m_i - m_j| | < r_a + r_b`` and
    ``|quarter_diff(theta_j - theta_i, phi_b - phi_a)| < t_a + t_b``; three inliers need a
    triple (a, b, c) -> (i, j, k) with all three pairs so (crosses not necessarily distinct: two
    detections may be inliers of one cross). Tolerances widened by the relative ``slack``.
    """
    na, nm = p.shape[0], map_xyt.shape[0]
    grow = 1.0 + slack
    r = np.empty(na)
    t = np.empty(na)
    for a in range(na):
        r[a] = math.sqrt(gate_m2 * (0.5 * (cov[a, 0, 0] + cov[a, 1, 1]) + map_var_xy)) * grow
        t[a] = math.sqrt(gate_m2 * (var_phi[a] + map_var_theta)) * grow
    dist = _distances(map_xyt)
    ok = np.zeros((na, na, nm, nm), np.bool_)  # ok[a, b, i, j], a < b: the pair test
    for a in range(na):
        for b in range(a + 1, na):
            d = math.hypot(p[b, 0] - p[a, 0], p[b, 1] - p[a, 1])
            dphi = phi[b] - phi[a]
            tol_d, tol_t = (r[a] + r[b]) * grow, (t[a] + t[b]) * grow
            for i in range(nm):
                for j in range(nm):
                    if abs(dist[i, j] - d) <= tol_d:
                        rel = (map_xyt[j, 2] - map_xyt[i, 2]) % QUARTER
                        ok[a, b, i, j] = abs((rel - dphi + _HALF) % QUARTER - _HALF) <= tol_t
    for a in range(na):
        for b in range(a + 1, na):
            for c in range(b + 1, na):
                for i in range(nm):
                    for j in range(nm):
                        if not ok[a, b, i, j]:
                            continue
                        for k in range(nm):
                            if ok[a, c, i, k] and ok[b, c, j, k]:
                                return True
    return False
