"""Association of identical crosses across frames: an incremental map built along the drive.

The crosses carry no IDs, so which detections are the same cross is decided here, frame by frame:

1. Predict the robot pose with the odometry increment (EKF prediction, covariance from the
   ceilnav.odometry noise model): ``x' = x (+) d``, ``P' = F P F^T + G Q G^T``.
2. Gate: each detection (placed on the ceiling through ``Camera.unproject``) against the crosses
   of the map built so far that were seen *recently* (within ``recent_m`` metres of driving): the
   innovation ``nu = cross_residual(x', m_j, p_a, phi_a)`` (position, angle modulo pi/2) with
   ``S = J P J^T + R_a + R_m`` must pass a chi-square gate; ``R_m`` grows with the driving since
   the cross was last seen (``drift_per_m``). Matches are made greedily, best first, one
   detection per cross.
3. Update the pose (Gauss-Newton on the odometry prior plus the matched crosses).
4. Loop closure: when the robot is within ``loop_window_m`` of crosses seen long ago ("old"),
   every ``loop_every`` frames the frame's detections are matched against those old crosses with
   ``ceilnav.global_localization.GlobalLocalizer`` (pair signatures: length and relative angle,
   then 1.4 and verification), restricted to that window. A hypothesis must be unambiguous, have
   ``loop_min_inliers`` inliers, and give the same correction ``C = x_hyp (-) x'`` (within
   ``loop_agree_m``, ``loop_agree_rad``) on ``loop_consistent`` attempts in a row: consistency
   over frames. Then the pose jumps to the hypothesis and its detections join the old crosses.
5. Detections still unmatched start new crosses (running means of the world positions; angles
   by the four-fold circular mean).

Wrong or duplicated crosses that slip through (a duplicate made just before a loop closed, a
false detection) are dealt with after bundle adjustment (survey.solve.verify).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2

from ceilnav import se2
from ceilnav.angles import QUARTER, quarter_diff, wrap_pi
from ceilnav.camera import Camera, CeilingRays
from ceilnav.factors import cross_residual
from ceilnav.global_localization import (GlobalLocalizationConfig, GlobalLocalizer,
                                         footprint_diameter)
from ceilnav.observations import planar_obs
from ceilnav.odometry import OdometryNoise, predict, relative_motion

_ANGLE_FLOOR2 = np.radians(0.05) ** 2  # rad^2 added to every angle variance

LOOP_CACHE_M = 1e-3  # a cached loop-closure index is reused while its crosses moved less
LOOP_CACHE_RAD = 1e-3


@dataclass(frozen=True)
class FrontendOptions:
    gate_p: float = 1e-5  # chi-square tail probability, 3 dof
    odometry_inflate: float = 4.0  # the front end trusts odometry less than its model says
    recent_m: float = 40.0  # crosses seen within this much driving are matched by gating
    drift_per_m: float = 0.003  # m of map uncertainty per m driven since a cross was last seen
    loop_window_m: float = 2.0  # search radius around the predicted pose for loop closures
    loop_every: int = 3  # frames between loop-closure attempts
    loop_min_inliers: int = 3
    loop_consistent: int = 2
    loop_agree_m: float = 0.05
    loop_agree_rad: float = np.radians(1.0)
    cell_m: float = 1.0  # grid cell of the landmark index
    map_sigma_m: float = 0.002  # uncertainty of a cross of the incremental map (m; and rad)
    forget: float = 0.2  # exponential forgetting of the incremental map's crosses


@dataclass
class FrontendResult:
    assoc: np.ndarray  # (K,) landmark per detection, -1: none
    landmarks: np.ndarray  # (M, 3) initial estimates
    poses: np.ndarray  # (N, 3) initial poses
    n_loop_closures: int


class _Store:
    """The incremental map's crosses: positions, mean of exp(4 i theta), counts, odometer.

    Also the cross's angle (kept in step with the mean) and the cell of the landmark index it was
    filed under when created (``cell_m`` squares of its first position): ``near`` returns the
    crosses whose cell meets a box, as a grid of lists would, in one vectorised comparison.
    """

    def __init__(self, cell: float, cap: int = 256):
        self.cell = cell
        self.xy, self.c = np.zeros((cap, 2)), np.zeros(cap, complex)
        self.th = np.zeros(cap)
        self.cells = np.zeros((cap, 2), np.int64)
        self.n, self.seen = np.zeros(cap, int), np.zeros(cap)
        self.size = 0

    def add_many(self, xy, z4) -> np.ndarray:
        """New crosses at xy (A, 2) with exp(4 i theta) z4 (A,): their ids (A,)."""
        a = len(z4)
        while self.size + a > len(self.n):
            grow = lambda v: np.concatenate([v, np.zeros_like(v)])  # noqa: E731
            self.xy, self.c, self.th, self.cells, self.n, self.seen = map(
                grow, (self.xy, self.c, self.th, self.cells, self.n, self.seen))
        ids = np.arange(self.size, self.size + a)
        self.xy[ids], self.c[ids], self.n[ids] = xy, z4, 0
        self.th[ids] = (np.angle(z4) / 4) % QUARTER
        self.cells[ids] = np.floor(xy / self.cell)
        self.size += a
        return ids

    def observe(self, idx, xy, z4, odometer, forget):
        """Running means, then exponential forgetting (weight max(1/n, forget))."""
        self.n[idx] += 1
        a = np.maximum(1.0 / self.n[idx], forget)
        self.xy[idx] = (1 - a[:, None]) * self.xy[idx] + a[:, None] * xy
        self.c[idx] = (1 - a) * self.c[idx] + a * z4
        self.th[idx] = (np.angle(self.c[idx]) / 4) % QUARTER
        self.seen[idx] = odometer

    def xyt(self, idx) -> np.ndarray:
        """(len(idx), 3) current estimates."""
        out = np.empty((len(idx), 3))
        out[:, :2] = self.xy[idx]
        out[:, 2] = self.th[idx]
        return out

    def near(self, xy_min, xy_max) -> np.ndarray:
        """Ids (ascending) of the crosses filed in the cells that meet the box [xy_min, xy_max]."""
        lo = np.floor(np.asarray(xy_min) / self.cell)
        hi = np.floor(np.asarray(xy_max) / self.cell)
        c = self.cells[:self.size]
        return np.flatnonzero((c[:, 0] >= lo[0]) & (c[:, 0] <= hi[0])
                              & (c[:, 1] >= lo[1]) & (c[:, 1] <= hi[1]))


def associate(camera: Camera, frame_rows, uv, theta, sigma_px, sigma_theta, odo,
              noise: OdometryNoise = OdometryNoise(), start_pose=None,
              options: FrontendOptions = FrontendOptions(), progress=None) -> FrontendResult:
    """Associate detections across frames; initial poses and crosses (see the module doc).

    frame_rows: per frame, the indices of its detections into uv (K, 2), theta (K,), sigma_px
    (K,), sigma_theta (K,). odo (N, 3): odometry poses per frame. start_pose: the first frame's
    pose (default odo[0]). progress(n) after each frame.

    Everything that does not depend on the sequential state is computed once for the whole
    drive (rays, ceiling points and their covariances, the footprint); per frame only the
    gating, the pose update and, when old crosses are near, the loop-closure attempt remain.
    """
    opt = options
    n = len(frame_rows)
    K = len(theta)
    rays = camera.unproject(uv, theta)  # every detection at once
    obs = planar_obs(camera, rays, sigma_px, sigma_theta)
    gate = chi2.ppf(1 - opt.gate_p, 3)
    diameter = footprint_diameter(camera, camera.h_m)
    reach = 0.5 * diameter + 0.2
    store = _Store(opt.cell_m)
    assoc = np.full(K, -1)
    poses = np.zeros((n, 3))
    pose = np.array(odo[0] if start_pose is None else start_pose, float)
    P = np.diag([1e-8, 1e-8, 1e-10])
    odometer = 0.0
    loop_state = {"last": -10 ** 9, "corr": None, "count": 0}
    n_loops = 0
    # the map's pair index needs the footprint; every cross is at h_m here: computed once
    glc = GlobalLocalizationConfig(max_hypotheses=4, max_pair_dist=diameter)

    def lm_var(idx):
        age = odometer - store.seen[np.asarray(idx, int)]
        return (opt.map_sigma_m + opt.drift_per_m * age.reshape(-1)) ** 2

    for f in range(n):
        if f > 0:
            delta = relative_motion(odo[f - 1], odo[f])
            odometer += float(np.hypot(delta[0], delta[1]))
            pose, P = predict(pose, P, delta, opt.odometry_inflate * noise.covariance(delta))
        rows = np.asarray(frame_rows[f], int)
        if len(rows) == 0:
            poses[f] = pose
            if progress:
                progress(1)
            continue
        o = obs.subset(rows)
        cand = store.near(pose[:2] - reach - 0.5, pose[:2] + reach + 0.5)
        matched = np.full(len(rows), -1)
        if len(cand):
            age = odometer - store.seen[cand]
            is_recent = age <= opt.recent_m
            recent, age = cand[is_recent], age[is_recent]
            old = cand[~is_recent]
            if len(recent):
                matched = _gate(pose, P, o, store.xyt(recent), recent, age, opt, gate)
            if len(old) >= 2 and f - loop_state["last"] >= opt.loop_every:
                loop_state["last"] = f
                hit = _try_loop(camera, pose, _ray_subset(rays, rows), sigma_px[rows],
                                sigma_theta[rows], store.xyt(old), old, glc, opt, reach,
                                loop_state)
                if hit is None:
                    loop_state["count"] = 0
                else:
                    hpose, hcov, hassign = hit
                    corr = se2.compose(hpose, se2.inverse(pose))
                    prev = loop_state["corr"]
                    agree = (prev is not None and np.hypot(*(corr[:2] - prev[:2])) < opt.loop_agree_m
                             and abs(wrap_pi(corr[2] - prev[2])) < opt.loop_agree_rad)
                    loop_state["count"] = loop_state["count"] + 1 if agree else 1
                    loop_state["corr"] = corr
                    if loop_state["count"] >= opt.loop_consistent:
                        moved = np.hypot(*corr[:2]) > 1e-3 or abs(corr[2]) > 1e-4
                        n_loops += int(moved)
                        pose, P = hpose, hcov + np.diag([1e-8, 1e-8, 1e-10])
                        taken = hassign >= 0
                        matched[taken] = hassign[taken]
                        _, first = np.unique(matched, return_index=True)
                        dup = np.ones(len(matched), bool)
                        dup[first] = False
                        matched[dup & (matched >= 0)] = -1
                        loop_state["count"] = 0
        pose, P, matched = _robust_update(pose, P, o, matched, store.xyt, lm_var, store.n, gate)
        w = se2.transform_points(pose, o.p)
        z4 = np.exp(4j * (o.phi + pose[2]))
        new = matched < 0
        if np.any(new):
            matched[new] = store.add_many(w[new], z4[new])
        store.observe(matched, w, z4, odometer, opt.forget)
        assoc[rows] = matched
        poses[f] = pose
        if progress:
            progress(1)
    lms = store.xyt(np.arange(store.size))
    return FrontendResult(assoc, lms, poses, n_loops)


def _ray_subset(rays: CeilingRays, rows) -> CeilingRays:
    return CeilingRays(rays.a[rows], rays.phi[rows], rays.da_dq[rows])


def _gate(pose, P, o, lms, ids, age, opt, gate):
    """Greedy one-to-one gated matches: landmark id per detection or -1."""
    na, nm = len(o), len(ids)
    a_of = np.repeat(np.arange(na), nm)  # every (detection, cross) pair at once
    m_of = np.tile(np.arange(nm), na)
    r, J, _ = cross_residual(pose, lms[m_of], o.p[a_of], o.phi[a_of], marker_jacobian=False)
    S = J @ P @ np.swapaxes(J, 1, 2)
    S[:, :2, :2] += o.cov_p[a_of]
    var_m = ((opt.map_sigma_m + opt.drift_per_m * age) ** 2)[m_of]
    S[:, 0, 0] += var_m
    S[:, 1, 1] += var_m
    S[:, 2, 2] += o.sigma_phi[a_of] ** 2 + _ANGLE_FLOOR2 + var_m
    m2 = np.einsum("ni,ni->n", r, np.linalg.solve(S, r[..., None])[..., 0]).reshape(na, nm)
    out = np.full(na, -1)
    order = np.argsort(m2, axis=None)
    used_a, used_m = set(), set()
    for flat in order:
        a, m = divmod(int(flat), nm)
        if m2[a, m] > gate:
            break
        if a in used_a or m in used_m:
            continue
        used_a.add(a)
        used_m.add(m)
        out[a] = ids[m]
    return out


def _robust_update(pose, P, o, matched, lm_est, lm_var, lm_n, gate, min_mature: int = 3):
    """Update the pose on the matched crosses, established ones (min_mature detections) only
    when there are any; then drop the match that fits worst while any fails the gate."""
    matched = matched.copy()
    for _ in range(len(matched)):
        good = np.flatnonzero(matched >= 0)
        if len(good) == 0:
            return pose, P, matched
        mature = good[lm_n[matched[good]] >= min_mature]
        use = mature if len(mature) else good
        vm = lm_var(matched[good])
        new_pose, new_P = _update(pose, P, lm_est(matched[use]), o.subset(use),
                                  lm_var(matched[use]))
        r, _, _ = cross_residual(new_pose, lm_est(matched[good]), o.p[good], o.phi[good],
                                 marker_jacobian=False)
        var = np.zeros((len(good), 3))
        var[:, 0] = o.cov_p[good, 0, 0] + vm
        var[:, 1] = o.cov_p[good, 1, 1] + vm
        var[:, 2] = o.sigma_phi[good] ** 2 + _ANGLE_FLOOR2 + vm
        m2 = np.sum(r * r / var, 1)
        if m2.max() <= gate:
            return new_pose, new_P, matched
        matched[good[np.argmax(m2)]] = -1
    return pose, P, matched


def _update(pose0, P0, lms, o, var_m, iterations: int = 3):
    """Gauss-Newton on the prior (pose0, P0) plus planar cross residuals: pose and covariance.

    H = P0^-1 + sum_a J_a^T W_a J_a, g = P0^-1 (x - x0) + sum_a J_a^T W_a r_a, x <- x - H^-1 g,
    W_a = blockdiag((C_a + v_a I)^-1, 1 / (sigma_phi^2 + (0.05 deg)^2 + v_a)) (2 x 2 inverse in
    closed form).
    """
    info0 = _inv3(P0)
    pose = pose0.copy()
    n = len(o)
    W = np.zeros((n, 3, 3))
    a = o.cov_p[:, 0, 0] + var_m
    b = o.cov_p[:, 0, 1]
    d = o.cov_p[:, 1, 1] + var_m
    det = a * d - b * b
    W[:, 0, 0], W[:, 0, 1], W[:, 1, 0], W[:, 1, 1] = d / det, -b / det, -b / det, a / det
    W[:, 2, 2] = 1.0 / (o.sigma_phi ** 2 + _ANGLE_FLOOR2 + var_m)
    for _ in range(iterations):
        r, J, _ = cross_residual(pose, lms, o.p, o.phi, marker_jacobian=False)
        JtW = np.swapaxes(J, 1, 2) @ W  # (n, 3, 3)
        H = info0 + (JtW @ J).sum(0)
        dp = pose - pose0
        dp[2] = _wrap(dp[2])
        g = info0 @ dp + (JtW @ r[:, :, None]).sum(0)[:, 0]
        H_inv = _inv3(H)
        pose = pose - H_inv @ g
        pose[2] = _wrap(pose[2])
    return pose, H_inv


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _inv3(A) -> np.ndarray:
    """Inverse of a symmetric positive definite 3 x 3 matrix by cofactors (one frame's pose)."""
    (a, b, c), (_, d, e), (_, _, f) = A.tolist()
    c00, c01, c02 = d * f - e * e, c * e - b * f, b * e - c * d
    c11, c12, c22 = a * f - c * c, b * c - a * e, a * d - b * b
    det = a * c00 + b * c01 + c * c02
    return np.array([[c00, c01, c02], [c01, c11, c12], [c02, c12, c22]]) / det


def _try_loop(camera, pose, rays, sigma_px, sigma_theta, old_xyt, old_ids, glc, opt, reach,
              cache=None):
    """A loop-closure hypothesis (pose, cov, assignment as landmark ids) or None.

    A hypothesis counts at most one inlier per detection, so frames with fewer than
    ``loop_min_inliers`` detections are not tried (the answer would be None anyway).
    ``cache`` (a dict kept across frames) holds the last local GlobalLocalizer: consecutive
    attempts mostly see the same old crosses, and its pair index is reused while they are the
    same crosses within LOOP_CACHE_M of where they were.
    """
    if len(rays) < max(2, opt.loop_min_inliers):
        return None
    near = np.hypot(*(old_xyt[:, :2] - pose[:2]).T) <= opt.loop_window_m + reach
    if near.sum() < 2:
        return None
    sub, sub_ids = old_xyt[near], old_ids[near]
    hit = cache.get("gl") if cache is not None else None
    if (hit is not None and np.array_equal(hit[0], sub_ids)
            and np.max(np.abs(hit[1][:, :2] - sub[:, :2])) < LOOP_CACHE_M
            and np.max(np.abs(quarter_diff(hit[1][:, 2], sub[:, 2]))) < LOOP_CACHE_RAD):
        gl = hit[2]
    else:
        gl = GlobalLocalizer(sub, camera, config=glc)
        if cache is not None:
            cache["gl"] = (sub_ids.copy(), sub.copy(), gl)
    res = gl.localize(rays, float(np.median(sigma_px)),
                      float(np.median(sigma_theta)))
    if res.status != "ok" or res.best.n_inliers < opt.loop_min_inliers:
        return None
    h = res.best
    if np.hypot(*(h.pose[:2] - pose[:2])) > opt.loop_window_m:
        return None
    assign = np.where(h.assignment >= 0, sub_ids[np.maximum(h.assignment, 0)], -1)
    return h.pose, h.cov, assign
