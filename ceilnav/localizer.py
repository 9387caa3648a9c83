"""The runtime localizer: frame by frame, detections and odometry in, pose, covariance, status out.

Filter: a bank of extended Kalman filters (a Gaussian mixture), one per pose hypothesis.

Why this filter. A cross fixes the pose to a fraction of a millimetre, far tighter than odometry
or any prior, and the measurement is nearly linear in the pose at that scale: a single Gaussian is
exact enough and cheap (a 3x3 information update), where a particle filter would need very many
particles to represent such a peaked posterior (or suffer particle deprivation). What is not
Gaussian is discrete: which map cross a detection is (the crosses are identical) and the
quarter-turn symmetry when only one cross is in view. Those are handled by keeping several
hypotheses, each an EKF with a log-weight, spawned by global localization, weighted by their
measurement likelihood, pruned when they fall behind.

Per frame:
1. Predict every hypothesis with the odometry increment, noise from the Probabilistic Robotics
   odometry model (ceilnav.odometry; alpha1..alpha4 plus a per-step floor). Without odometry the
   robot moves at an unknown velocity, the same over the gap: after tau seconds since the last
   fix (an odometry reading or an update from crosses) the pose has moved by ``v tau`` with v of
   sigma ``no_odometry_sigma_speed`` (m/s, each axis) and ``no_odometry_sigma_turn`` (rad/s), so
   the variance added from t0 to t1 is ``sigma_v^2 (tau1^2 - tau0^2)``: sigma grows linearly
   with tau (a random walk, sqrt(tau), would claim a moving robot stays close). With crosses in
   every frame tau is one frame and this is ``(sigma_v dt)^2`` per frame.
2. Associate: each detection, placed on the ceiling through the calibrated camera, is matched to
   the nearest map cross and accepted when its innovation passes a chi-square gate (position and
   the angle residual modulo pi/2); one detection per map cross.
3. Update: iterated EKF (Gauss-Newton on prior plus matched crosses); the hypothesis's log-weight
   gains the joint innovation log-likelihood and loses half the gate's chi-square per detection
   that it cannot explain (as much as a detection at the edge of the gate). While there are
   rivals, each also pays ``log(1 - p_detect)`` per cross it expects in clear view that no
   detection matched: negative information, which is what tells the quarter-turn hypotheses of a
   single cross apart in a sparse bay.
4. Manage: hypotheses that fall ``prune_log_ratio`` behind the best are dropped, duplicates merged.
   When the best hypothesis fails to explain two or more detections, or there is none, global
   localization runs (a kidnapped robot?). Its hypotheses replace the bank at once when it is
   sure and explains more detections, or after ``kidnap_frames`` contradicted frames in a row.
   A frame contradicts a hypothesis when it leaves two or more detections unexplained and fewer
   than ``confirm_matches`` of them match (two crosses where the hypothesis expects them are no
   chance: a moved robot would not see them; the rest are false detections). A hypothesis too
   uncertain for nearest-cross association (position sigma above ``lost_sigma_xy``) is not
   updated: global localization places the robot instead. Global localization's answer is
   adopted only when it is better than chance (ceilnav.global_localization, step 5); adopted
   while the belief was lost (not in the frame of a contradiction with a sure, better answer),
   it is reported 'ambiguous' until a later frame confirms it (``confirm_matches`` crosses
   matched at the pose the odometry predicts). A contradicted belief is reported as 'lost',
   never as a confident pose.
5. Status: 'lost' without hypotheses or when the best one's position sigma exceeds
   ``lost_sigma_xy``; 'ambiguous' when a rival hypothesis is within ``ambiguity_log_ratio`` of the
   best or the best is an unconfirmed relocalization; else 'ok'.

Detections that carry their own centre sigma (the detector's ``sigma_px``) are floored at
``min_sigma_px``: on rendered drives the detector's per-detection errors are 0.045 px RMS, but a
slow robot sees each cross from almost the same place frame after frame, so the errors are
correlated in time and do not average out as independent noise would. With the floor at 0.08 px
the NEES on the simulated calibration bay averages 3.2 (0.02 px: 31; 0.05 px: 7.1).

Cost: a tracking frame has a handful of detections, so the per-detection 3x3 algebra (gating,
the stacked update, the inverses) is written out in Python floats, what does not depend on the
pose is computed once per frame (``_frame``), and each hypothesis caches the map crosses around
it for the nearest-cross search (``_nearest``, exact: it falls back to the k-d tree when a
distance bound cannot prove the answer). tests/test_localizer_fast.py checks these against the
plain numpy forms; docs/performance.md has the timings.

The reported covariance adds what filtering cannot average away: the pose error that the map's
own errors cause in a single frame (a cross is wrong by the same amount every time it is seen)
and, given ``mount_cov``, the calibration's mount uncertainty.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree
from scipy.stats import chi2

from ceilnav.angles import QUARTER as _QUARTER, wrap_pi
from ceilnav.camera import Camera
from ceilnav.global_localization import (GlobalLocalizationConfig, GlobalLocalizer,
                                         footprint_diameter)
from ceilnav.odometry import OdometryNoise, predict, relative_motion


@dataclass(frozen=True)
class LocalizerConfig:
    """Noise models, gates and hypothesis management. Units: metres, radians, pixels."""

    odometry_noise: OdometryNoise = OdometryNoise()
    # without odometry: unknown velocity, sigma per axis (m/s) and turn rate (rad/s); the pose
    # sigma grows as sigma * (time since the last odometry reading or cross update)
    no_odometry_sigma_speed: float = 0.5
    no_odometry_sigma_turn: float = np.radians(30.0)
    sigma_px: float = 0.3  # detection centre sigma when the detections carry none
    min_sigma_px: float = 0.08  # floor on the detections' own sigmas (see below)
    sigma_theta: float = np.radians(0.5)  # image-angle sigma of a detection
    map_sigma_xy: float = 0.0  # added to every map cross without a covariance of its own
    map_sigma_theta: float = 0.0
    gate_p: float = 1e-4  # association gate, chi-square tail probability with 3 dof
    iterations: int = 2  # iterated EKF (at most)
    relinearise_tol: float = 0.01  # iterate only if the step's linearisation error is above
    # this fraction of the posterior position sigma (see _update)
    max_hypotheses: int = 64
    prune_log_ratio: float = np.log(1e6)
    ambiguity_log_ratio: float = np.log(100.0)
    kidnap_frames: int = 3
    confirm_matches: int = 2  # matched crosses that confirm a hypothesis in a frame
    p_detect: float = 0.9  # probability that a cross well inside the image is detected
    expected_margin_px: float = 40.0  # a cross this far inside the image is expected to be seen
    lost_sigma_xy: float = 0.5
    global_config: GlobalLocalizationConfig = GlobalLocalizationConfig()


@dataclass
class Track:
    """One hypothesis: an EKF state with its log-weight."""

    pose: np.ndarray
    cov: np.ndarray
    log_w: float = 0.0
    bad_frames: int = 0
    map_term: np.ndarray | None = None  # (3, 3) pose error from the map's errors (see _update)
    confirmed: bool = True  # False: a relocalization from 'lost' no frame has confirmed yet
    near: dict = field(default_factory=dict, repr=False)  # level -> _NearCache (see _nearest)


@dataclass
class LocalizerOutput:
    """What the localizer says about one frame."""

    t: float
    status: str  # 'ok', 'ambiguous' or 'lost'
    pose: np.ndarray | None  # (3,)
    cov: np.ndarray | None  # (3, 3)
    n_detections: int = 0
    n_matched: int = 0
    n_hypotheses: int = 0
    event: str = ""  # 'relocalized' when global localization replaced the hypotheses
    hypotheses: list = field(default_factory=list)  # [(pose, probability)] best first
    filter_cov: np.ndarray | None = None  # (3, 3) the filter's own, without the bias terms


class Localizer:
    """Frame-by-frame localization against a map of identical crosses.

    map_xyt (M, 3); map_z (M,) heights or None; map_cov (M, 3, 3) or None (NaN rows: none).

    Example:
        >>> import numpy as np
        >>> from ceilnav.camera import Camera
        >>> cam = Camera.pinhole(500.0, 320.0, 240.0, (640, 480), h_m=2.5)
        >>> xyt = np.array([[0.0, 0.0, 0.1], [0.8, 0.3, 0.5], [-0.5, 0.6, 1.2]])
        >>> loc = Localizer(xyt, cam)
        >>> q, th = cam.project(np.zeros(3), xyt)
        >>> out = loc.step(0.0, None, q, th)
        >>> out.status, np.round(out.pose, 6).tolist() == [0.0, 0.0, 0.0]
        ('ok', True)
    """

    def __init__(self, map_xyt, camera: Camera, map_z=None, map_cov=None,
                 config: LocalizerConfig = LocalizerConfig(), mount_cov=None):
        self.xyt = np.asarray(map_xyt, float)
        self.camera, self.config = camera, config
        m = len(self.xyt)
        self.global_localizer = GlobalLocalizer(self.xyt, camera, map_z, config.global_config)
        self.depth = self.global_localizer.depth
        self.level_of = self.global_localizer.level_of
        self.level_depth = self.global_localizer.level_depth
        self.level_trees = self.global_localizer.level_trees
        self.level_members = self.global_localizer.level_members
        cov = np.zeros((m, 3, 3))
        if map_cov is not None:
            mc = np.asarray(map_cov, float)
            ok = np.all(np.isfinite(mc), axis=(1, 2))
            cov[ok] = mc[ok]
        cov[:, 0, 0] += config.map_sigma_xy ** 2
        cov[:, 1, 1] += config.map_sigma_xy ** 2
        cov[:, 2, 2] += config.map_sigma_theta ** 2
        self.map_cov = cov
        self._has_map_cov = bool(np.any(cov))
        self.gate = chi2.ppf(1 - config.gate_p, 3)
        self._unmatched_penalty = 0.5 * self.gate
        self._reach = footprint_diameter(camera, float(self.depth.max()))
        # (3, 3) covariance of the calibrated mount (x, y, theta); None: exact
        self.mount_cov = None if mount_cov is None else np.asarray(mount_cov, float)
        self.tracks: list[Track] = []
        self._last_odom = None
        self._last_t = None  # time of the previous frame
        self._fix_t = None  # time of the last odometry reading or update from crosses
        self._var_v = np.array([config.no_odometry_sigma_speed ** 2] * 2
                               + [config.no_odometry_sigma_turn ** 2])
        self._mount_xy = np.array([camera.mount.x, camera.mount.y])
        self._near_radius = 2.0 * self._reach  # candidate crosses cached around a track (_nearest)
        self._xyt_list = self.xyt.tolist()  # the map as Python floats, for the per-detection maths

    def reset(self, pose=None, cov=None):
        """Forget everything; optionally start from a prior pose (3,) with covariance (3, 3)."""
        self._last_odom = self._last_t = self._fix_t = None
        self.tracks = [] if pose is None else [Track(np.array(pose, float), np.array(cov, float))]

    # ------------------------------------------------------------------------------------------
    def step(self, t: float, odom, uv, theta, sigma_px=None) -> LocalizerOutput:
        """Process one frame: odometry pose (3,) or None, detections uv (K, 2) and theta (K,)."""
        cfg = self.config
        t = float(t)
        self._predict(t, odom)
        uv = np.asarray(uv, float).reshape(-1, 2)
        theta = np.asarray(theta, float).reshape(-1)
        k = len(uv)
        sig = cfg.sigma_px if sigma_px is None else np.maximum(sigma_px, cfg.min_sigma_px)
        event = ""
        n_matched = 0
        if k:
            rays = self.camera.unproject(uv, theta)
            best = self._best()
            vague = best is not None and max(best.cov[0, 0], best.cov[1, 1]) \
                > cfg.lost_sigma_xy ** 2
            if not vague:
                n_matched = self._update_all(self._frame(rays, sig))
                if n_matched:
                    self._fix_t = t
                    if odom is None:  # fixed by crosses during an odometry gap (see _predict)
                        self._last_odom = None
                best = self._best()
            if best is None or vague or best.bad_frames > 0:
                # contradicted (or no belief): a kidnapping? Replace the bank when global
                # localization is sure and explains more, or when the belief is lost (no
                # hypothesis, too vague to associate, contradicted for kidnap_frames frames).
                res = self.global_localizer.localize(rays, sig, cfg.sigma_theta)
                lost = vague or (best is not None and best.bad_frames >= cfg.kidnap_frames)
                better = res.status == "ok" and res.best.n_inliers > n_matched
                if res.hypotheses and res.status != "lost" and (better or lost or best is None):
                    # from a lost belief: 'ambiguous' until a frame confirms it
                    self._adopt(res, confirmed=best is None or (better and not lost))
                    event, n_matched = "relocalized", res.best.n_inliers
                    self._fix_t = t
                    if odom is None:
                        self._last_odom = None
        self._manage()
        return self._output(t, k, n_matched, event)

    # ------------------------------------------------------------------------------------------
    def _predict(self, t: float, odom):
        """Move the hypotheses to time t: by the odometry increment, or without odometry by the
        unknown-velocity model (module docstring, step 1).

        An odometry reading is the integrated pose, so the increment across a gap in the stream
        is still the motion over the gap, unless the pose was meanwhile fixed by crosses (then
        the increment would count that motion twice): the next reading restarts the stream.
        """
        cfg = self.config
        t_prev, self._last_t = self._last_t, t
        if odom is not None and self._last_odom is not None:
            delta = relative_motion(self._last_odom, odom)
            Q = cfg.odometry_noise.covariance(delta)
        else:
            delta = np.zeros(3)
            if t_prev is None or self._fix_t is None or not self.tracks:
                Q = None
            else:
                tau0, tau1 = max(t_prev - self._fix_t, 0.0), max(t - self._fix_t, 0.0)
                Q = np.diag(self._var_v * max(tau1 * tau1 - tau0 * tau0, 0.0))
        if odom is not None:
            self._last_odom = np.asarray(odom, float)
            self._fix_t = t
        if Q is None:
            return
        for tr in self.tracks:
            tr.pose, tr.cov = predict(tr.pose, tr.cov, delta, Q)

    def _frame(self, rays, sig) -> "_Frame":
        """This frame's detections on each ceiling level, with what does not depend on the pose.

        The maths of ``ceilnav.observations.planar_obs``: at depth h the centre is at
        ``p = mount_xy + h a`` with covariance ``cov_p = h^2 sigma_px^2 (da/dq)(da/dq)^T``; the
        arm angle's variance is ``sigma_theta^2``. Computed once per frame for all hypotheses:
        per level the points p (K, 2) (for the nearest-cross search) and per detection the
        residual covariance R = blockdiag(cov_p, sigma_theta^2) and, without map covariances (R
        then the same for every hypothesis), its inverse W, both as the six entries
        (00, 01, 02, 11, 12, 22) of a symmetric 3x3 matrix, and det R.
        """
        cfg = self.config
        k = len(rays)
        if np.ndim(sig):
            s2 = (np.asarray(sig, float) ** 2).tolist()
        else:
            s2 = [float(sig) ** 2] * k
        var_phi = cfg.sigma_theta ** 2
        C = [(s * (d00 * d00 + d01 * d01), s * (d00 * d10 + d01 * d11), s * (d10 * d10 + d11 * d11))
             for ((d00, d01), (d10, d11)), s in zip(rays.da_dq.tolist(), s2)]  # per m^2 of depth
        levels = []
        for h in self.level_depth.tolist():
            p = self._mount_xy + h * rays.a
            h2 = h * h
            dets = []
            p_max2 = 0.0
            for (p0, p1), (c00, c01, c11) in zip(p.tolist(), C):
                p_max2 = max(p_max2, p0 * p0 + p1 * p1)
                r00, r01, r11 = h2 * c00, h2 * c01, h2 * c11
                det2 = r00 * r11 - r01 * r01
                R = (r00, r01, 0.0, r11, 0.0, var_phi)
                W = None if self._has_map_cov else \
                    (r11 / det2, -r01 / det2, 0.0, r00 / det2, 0.0, 1.0 / var_phi)
                dets.append((p0, p1, R, W, det2 * var_phi))
            levels.append(_Level(p, math.sqrt(p_max2), dets))
        return _Frame(rays.phi.tolist(), levels)

    def _update_all(self, frame) -> int:
        """Update every track; returns the number of detections the best track matched."""
        best_matched, best_lw = 0, -np.inf
        rivals = len(self.tracks) > 1
        for tr in self.tracks:
            n_match, _, matched = self._update(tr, frame)
            if rivals:  # negative information: crosses this hypothesis expects but nobody saw
                n_missing = len(np.setdiff1d(self._expected(tr.pose), matched))
                tr.log_w += n_missing * np.log(1.0 - self.config.p_detect)
            if tr.log_w > best_lw:
                best_lw, best_matched = tr.log_w, n_match
        return best_matched

    def _expected(self, pose) -> np.ndarray:
        """Map crosses that should be in clear view from pose."""
        near = self.global_localizer.crosses_near(pose[:2], self._reach)
        if len(near) == 0:
            return near
        q, _ = self.camera.project(pose[None], self.xyt[near], self.depth[near])
        return near[self.camera.in_image(q, self.config.expected_margin_px)]

    def _nearest(self, tr: Track, lv: int, level, rot_t, xy) -> list:
        """Index of the nearest map cross on level lv of each detection, at the track's pose.

        The world points are ``R(theta) p + xy`` (rows ``p @ rot_t + xy``). The answer is the
        level's k-d tree's, found among the crosses cached within ``radius`` of a centre near the
        track: a point at distance e from the centre whose nearest cached cross is at distance d
        has no nearer cross outside the cache when ``d + e <= radius``. With ``e <= E = max|p| +
        |xy - centre|`` and ``d^2 = s + e^2`` (s: the cache's score, ``|w - m|^2 - |w|^2``), that
        holds for every point when ``max s <= (radius - E)^2 - E^2``; failing that, each point is
        checked, and points that cannot be proven so go to the tree. The cache is rebuilt where
        the track is when it has moved ``radius / 4`` away or a point needed the tree.
        """
        radius = self._near_radius
        cache = tr.near.get(lv)
        if cache is not None:
            ox, oy = xy[0] - cache.centre[0], xy[1] - cache.centre[1]
            off2 = ox * ox + oy * oy
            if off2 > (0.25 * radius) ** 2:
                cache = None
        if cache is None:
            cache = tr.near[lv] = _NearCache(self, lv, xy, radius)
            ox = oy = off2 = 0.0
        w = level.p @ rot_t + (ox, oy)  # (K, 2) world points relative to the cache centre
        if len(cache.idx):
            score = w @ cache.m2_t + cache.mm  # |w - m|^2 - |w|^2, (K, C)
            jj = score.argmin(1)
            s_min = score.min(1)
            s_max = float(s_min.max())
            e_max = level.p_max + math.sqrt(off2)
            bound = radius - 1e-9  # the rounding of the distances
            if e_max < bound and s_max <= (bound - e_max) ** 2 - e_max * e_max:
                return cache.idx[jj].tolist()
            ww = np.einsum("ij,ij->i", w, w)
            d2 = s_min + ww
            if all(math.sqrt(max(a, 0.0)) + math.sqrt(b) <= bound
                   for a, b in zip(d2.tolist(), ww.tolist())):
                return cache.idx[jj].tolist()
            del tr.near[lv]
        _, j = self.level_trees[lv].query(w + cache.centre_xy)
        return self.level_members[lv][j].tolist()

    def _associate(self, tr: Track, frame):
        """Nearest-cross association at the predicted pose, gated by the innovation.

        Returns assign, per detection (K,) the map cross or -1, and per detection the linearisation
        at the predicted pose (see ``_linearise``) with its R, W, det R, the ceiling point p at the
        depth of its cross and its arm angle.

        The innovation covariance ``S = J P J^T + R`` and ``m2 = r^T S^-1 r`` are written out for
        the 3x3 blocks (Python floats: with a handful of detections, cheaper than numpy calls).
        """
        pose = tr.pose
        x, y, th = pose.tolist()
        c, s = math.cos(th), math.sin(th)
        (p00, p01, p02), (p10, p11, p12), (p20, p21, p22) = tr.cov.tolist()
        rot_t = np.array([[c, s], [-s, c]])  # rows p -> R(theta) p
        k = len(frame.phi)
        xyt = self._xyt_list
        best = [None] * k
        for lv, level in enumerate(frame.levels):
            j = self._nearest(tr, lv, level, rot_t, (x, y))
            map_cov = self.map_cov[j].tolist() if self._has_map_cov else None
            for n in range(k):
                p0, p1, R, W, det_R = level.dets[n]
                phi = frame.phi[n]
                m = xyt[j[n]]
                # the planar cross factor at the pose (as _linearise)
                dx, dy = m[0] - x, m[1] - y
                hx, hy = c * dx + s * dy, -s * dx + c * dy
                e0, e1 = hx - p0, hy - p1
                e2 = (m[2] - th - phi + _QUARTER / 2) % _QUARTER - _QUARTER / 2
                if map_cov is not None:  # R + J_m M J_m^T, J_m = blockdiag(R(theta)^T, 1)
                    R = _add_rotated(R, map_cov[n], c, s)
                    W, det_R = _inv_sym3(R)
                r00, r01, r02, r11, r12, r22 = R
                # J P with J = [[-c, -s, hy], [s, -c, -hx], [0, 0, -1]]
                a0, a1, a2 = -c * p00 - s * p10 + hy * p20, -c * p01 - s * p11 + hy * p21, \
                    -c * p02 - s * p12 + hy * p22
                b0, b1, b2 = s * p00 - c * p10 - hx * p20, s * p01 - c * p11 - hx * p21, \
                    s * p02 - c * p12 - hx * p22
                # S = J P J^T + R (six entries), then r^T S^-1 r by the adjugate
                q00, q01, q02 = -c * a0 - s * a1 + hy * a2 + r00, s * a0 - c * a1 - hx * a2 + r01, \
                    r02 - a2
                q11, q12, q22 = s * b0 - c * b1 - hx * b2 + r11, r12 - b2, p22 + r22
                k00, k01, k02 = q11 * q22 - q12 * q12, q12 * q02 - q01 * q22, q01 * q12 - q11 * q02
                m2 = (k00 * e0 * e0 + (q00 * q22 - q02 * q02) * e1 * e1
                      + (q00 * q11 - q01 * q01) * e2 * e2
                      + 2.0 * (k01 * e0 * e1 + k02 * e0 * e2 + (q02 * q01 - q00 * q12) * e1 * e2)) \
                    / (q00 * k00 + q01 * k01 + q02 * k02)
                lin = (e0, e1, e2, hx, hy)
                if best[n] is None or m2 < best[n][0]:
                    best[n] = (m2, j[n], lin, R, W, det_R, p0, p1, phi)
        assign = [b[1] if b[0] < self.gate else -1 for b in best]
        matched = [a for a in assign if a >= 0]
        if len(set(matched)) < len(matched):  # one detection per cross: the best fitting
            taken = set()
            for n in sorted(range(k), key=lambda i: best[i][0]):
                if assign[n] in taken:
                    assign[n] = -1
                elif assign[n] >= 0:
                    taken.add(assign[n])
        return assign, best

    def _update(self, tr: Track, frame):
        """Iterated EKF update of one track; returns (matched, detections, matched crosses).

        All matched detections form one stacked measurement (3K rows), accumulated block by
        block: ``H = P0^-1 + sum J^T W J``, ``step = H^-1 (sum J^T W r)``, ``P = H^-1``, the 3x3
        algebra written out (``_adjugate3``).
        """
        cfg = self.config
        assign, best = self._associate(tr, frame)
        k = len(assign)
        rows = [n for n in range(k) if assign[n] >= 0]
        n_unmatched = k - len(rows)
        tr.log_w -= self._unmatched_penalty * n_unmatched
        confirming = len(rows) >= cfg.confirm_matches
        tr.bad_frames = tr.bad_frames + 1 if n_unmatched >= 2 and not confirming else 0
        tr.confirmed = tr.confirmed or confirming
        if not rows:
            return 0, k, np.zeros(0, int)
        used = [best[n] for n in rows]
        j = [b[1] for b in used]
        P0 = tr.cov.tolist()
        P0_inv, det_P0 = _adjugate3(P0)
        P0_inv = [[v / det_P0 for v in row] for row in P0_inv]
        x0, y0, th0 = prior = tr.pose.tolist()
        c, s = math.cos(th0), math.sin(th0)
        H, g, rWr = _normal_equations(P0_inv, c, s, [(b[2], b[4]) for b in used])
        H_inv = _inv3_list(H)
        step = _matvec(H_inv, g)
        if len(self.tracks) > 1:  # weights only matter between rivals
            # innovation log-likelihood N(r; 0, J P0 J^T + R), by the matrix inversion and
            # determinant lemmas, all in 3x3 blocks
            maha = rWr - (g[0] * step[0] + g[1] * step[1] + g[2] * step[2])
            logdet = sum(math.log(b[5]) for b in used) + math.log(_adjugate3(H)[1]) \
                + math.log(det_P0)
            tr.log_w += -0.5 * (maha + logdet)
        x = [prior[0] - step[0], prior[1] - step[1], prior[2] - step[2]]
        lins = None
        h_max = None
        for _ in range(cfg.iterations - 1):
            # h = R(th)^T (m - xy) is linear in xy and in the angle residual; its second-order
            # terms in a step (dxy, dth) are at most |dth| (|dxy| + |h| |dth| / 2): when that is
            # below relinearise_tol of the posterior position sigma, another iteration would
            # move the pose by less than that
            if h_max is None:
                h_max = math.sqrt(max(b[2][3] * b[2][3] + b[2][4] * b[2][4] for b in used))
            dth = abs(step[2])
            eps = dth * (math.hypot(step[0], step[1]) + 0.5 * h_max * dth)
            if eps * eps < cfg.relinearise_tol ** 2 * min(H_inv[0][0], H_inv[1][1]):
                break
            c, s = math.cos(x[2]), math.sin(x[2])
            lins = [(_linearise(x[0], x[1], x[2], c, s, self._xyt_list[b[1]], b[6], b[7], b[8]),
                     b[4]) for b in used]
            H, g, _ = _normal_equations(P0_inv, c, s, lins)
            dx0 = [x[0] - x0, x[1] - y0, _wrap(x[2] - th0)]
            H_inv = _inv3_list(H)
            prior_pull = _matvec(P0_inv, dx0)
            step = _matvec(H_inv, [g[0] + prior_pull[0], g[1] + prior_pull[1],
                                   g[2] + prior_pull[2]])
            x = [x[0] - step[0], x[1] - step[1], x[2] - step[2]]
        x[2] = _wrap(x[2])
        tr.pose, tr.cov = np.array(x), np.array(H_inv)
        if self._has_map_cov:
            if lins is None:
                lins = [(b[2], b[4]) for b in used]
            J = np.array([_jacobian(c, s, lin) for lin, _ in lins])  # (K, 3, 3)
            W = np.array([_sym3(w) for _, w in lins])
            tr.map_term = self._map_term(tr.pose, np.array(j), J, W)
        return len(rows), k, np.array(j)

    def _map_term(self, pose, j, J, W) -> np.ndarray:
        """The pose error (3, 3) that this frame's map errors alone would cause.

        The filter treats each frame's map error as new noise, but a cross's surveyed position is
        wrong by the same amount in every frame that sees it, so the filter's averaging over
        frames does not remove it. The reported covariance adds it back, as a consider term:
        ``A^-1 (sum J^T W M W J) A^-1`` with ``A = sum J^T W J`` and M the map's covariance
        in the residual's frame (single-frame solve, map errors as the only error).
        """
        c, s = math.cos(pose[2]), math.sin(pose[2])
        Rt = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
        M = Rt @ self.map_cov[j] @ Rt.T  # (K, 3, 3)
        JtW = np.einsum("nji,njk->nik", J, W)
        A = np.einsum("nij,njk->ik", JtW, J)
        B = np.einsum("nij,njk,nlk->il", JtW, M, JtW)
        try:
            Ai = np.linalg.inv(A)
        except np.linalg.LinAlgError:
            return np.zeros((3, 3))
        return Ai @ B @ Ai

    def _mount_term(self, pose) -> np.ndarray:
        """The pose error (3, 3) from the calibration's mount uncertainty.

        The crosses fix the camera; the robot pose is the camera pose less the mount:
        ``theta_r = theta_c - m_theta``, ``xy_r = xy_c - R(theta_r) m_xy``, so
        ``J = [[-R, R (-m_y, m_x)^T], [0, 0, -1]]`` and the term is ``J mount_cov J^T``.
        """
        c, s = math.cos(pose[2]), math.sin(pose[2])
        mx, my = self.camera.mount.x, self.camera.mount.y
        J = np.array([[-c, s, c * -my - s * mx], [-s, -c, s * -my + c * mx], [0.0, 0.0, -1.0]])
        return J @ self.mount_cov @ J.T

    def _adopt(self, res, confirmed: bool):
        """Replace the hypotheses by global localization's, weighted by their probabilities."""
        logp = np.log(np.maximum(res.probabilities, 1e-300))
        self.tracks = [Track(h.pose.copy(), h.cov.copy(), float(lp), confirmed=confirmed)
                       for h, lp in zip(res.hypotheses, logp)]

    def _best(self) -> Track | None:
        return max(self.tracks, key=lambda tr: tr.log_w) if self.tracks else None

    def _manage(self):
        cfg = self.config
        if not self.tracks:
            return
        if len(self.tracks) == 1 and cfg.max_hypotheses >= 1:  # nothing to prune or merge
            self.tracks[0].log_w -= self.tracks[0].log_w
            return
        self.tracks.sort(key=lambda tr: -tr.log_w)
        top = self.tracks[0].log_w
        kept = []
        for tr in self.tracks:
            if tr.log_w < top - cfg.prune_log_ratio or len(kept) >= cfg.max_hypotheses:
                continue
            if any(np.hypot(*(tr.pose[:2] - o.pose[:2])) < 0.02
                   and abs(wrap_pi(tr.pose[2] - o.pose[2])) < np.radians(1.0) for o in kept):
                continue
            kept.append(tr)
        for tr in kept:  # keep the weights bounded
            tr.log_w -= top
        self.tracks = kept

    def _output(self, t, k, n_matched, event) -> LocalizerOutput:
        cfg = self.config
        if not self.tracks:
            return LocalizerOutput(t, "lost", None, None, k, n_matched, 0, event)
        lw = [tr.log_w for tr in self.tracks]
        if len(lw) == 1 and math.isfinite(lw[0]):
            probs = (1.0,)
        else:
            probs = np.exp(np.array(lw) - max(lw))
            probs /= probs.sum()
        best = self.tracks[0]
        status = "ok"
        if len(lw) > 1 and lw[1] >= lw[0] - cfg.ambiguity_log_ratio or not best.confirmed:
            status = "ambiguous"
        var_x, var_y = float(best.cov[0, 0]), float(best.cov[1, 1])
        if math.sqrt(max(var_x, var_y)) > cfg.lost_sigma_xy or best.bad_frames:
            status = "lost"
        hyps = [(tr.pose.copy(), float(pr)) for tr, pr in zip(self.tracks, probs)]
        cov = best.cov if best.map_term is None else best.cov + best.map_term
        if self.mount_cov is not None:
            cov = cov + self._mount_term(best.pose)
        return LocalizerOutput(t, status, best.pose.copy(), cov.copy(), k, n_matched,
                               len(self.tracks), event, hyps, best.cov.copy())


def _wrap(a: float) -> float:
    """wrap_pi of one float."""
    return (a + math.pi) % (2 * math.pi) - math.pi


class _Level:
    """A frame's detections at one ceiling depth (see Localizer._frame)."""

    __slots__ = ("p", "p_max", "dets")

    def __init__(self, p, p_max, dets):
        self.p = p  # (K, 2) robot-frame points
        self.p_max = p_max  # their largest distance from the robot
        self.dets = dets  # per detection (p_x, p_y, R (6,), W (6,) or None, det R)


class _Frame:
    """A frame's detections: arm angles phi (K floats) and one _Level per ceiling depth."""

    __slots__ = ("phi", "levels")

    def __init__(self, phi, levels):
        self.phi, self.levels = phi, levels


class _NearCache:
    """The crosses of one level within ``radius`` of ``centre``, for nearest-cross queries.

    m2_t (2, C) = -2 (m - centre)^T and mm (C,) = |m - centre|^2, so that
    ``w @ m2_t + mm = |w - m|^2 - |w|^2`` for points w relative to the centre.
    """

    __slots__ = ("centre", "centre_xy", "idx", "m2_t", "mm")

    def __init__(self, loc: "Localizer", lv: int, centre, radius: float):
        self.centre = (float(centre[0]), float(centre[1]))
        self.centre_xy = np.array(self.centre)
        near = loc.level_trees[lv].query_ball_point(self.centre, radius)
        self.idx = loc.level_members[lv][np.asarray(near, int)]
        m = loc.xyt[self.idx, :2] - self.centre_xy  # (C, 2)
        self.m2_t = np.ascontiguousarray(-2.0 * m.T)
        self.mm = np.einsum("ij,ij->i", m, m)


# ---------------------------------------------------------------------------------------------
# The per-detection 3x3 algebra in Python floats. Symmetric matrices travel as their six entries
# (00, 01, 02, 11, 12, 22); general ones as nested lists.

def _linearise(x, y, th, c, s, m, p0, p1, phi):
    """The planar cross factor (ceilnav.factors.cross_residual) of one detection at one pose.

    Pose (x, y, th) with c, s = cos th, sin th; cross m = (x_m, y_m, theta_m); observation
    (p0, p1, phi). Returns the residual ``r = [R^T (m_xy - x_xy) - p, quarter_diff(theta_m - th,
    phi)]`` as (e0, e1, e2) and ``p_hat = R^T (m_xy - x_xy)`` as (hx, hy), which is all the pose
    Jacobian ``J = [[-c, -s, hy], [s, -c, -hx], [0, 0, -1]]`` needs.
    """
    dx, dy = m[0] - x, m[1] - y
    hx, hy = c * dx + s * dy, -s * dx + c * dy
    e2 = (m[2] - th - phi + _QUARTER / 2) % _QUARTER - _QUARTER / 2
    return hx - p0, hy - p1, e2, hx, hy


def _jacobian(c, s, lin):
    """The pose Jacobian (3, 3) nested lists of a linearisation from ``_linearise``."""
    hx, hy = lin[3], lin[4]
    return [[-c, -s, hy], [s, -c, -hx], [0.0, 0.0, -1.0]]


def _normal_equations(P0_inv, c, s, items):
    """``H = P0_inv + sum J^T W J`` (nested), ``g = sum J^T W r`` (3,) and ``sum r^T W r``.

    items: (linearisation, W (6,)) per detection; J's columns are (-c, s, 0), (-s, -c, 0) and
    (hy, -hx, -1).
    """
    (h00, h01, h02), (h10, h11, h12), (h20, h21, h22) = P0_inv
    g0 = g1 = g2 = rWr = 0.0
    for (e0, e1, e2, hx, hy), (w00, w01, w02, w11, w12, w22) in items:
        if w02 == 0.0 and w12 == 0.0:  # W = blockdiag(W_xy, w22): the same sums without zeros
            u00, u10 = -c * w00 + s * w01, -c * w01 + s * w11
            u01, u11 = -s * w00 - c * w01, -s * w01 - c * w11
            u02, u12 = hy * w00 - hx * w01, hy * w01 - hx * w11
            a01 = -c * u01 + s * u11
            a02 = -c * u02 + s * u12
            a12 = -s * u02 - c * u12
            h00 += -c * u00 + s * u10
            h11 += -s * u01 - c * u11
            h22 += hy * u02 - hx * u12 + w22
            h01 += a01
            h10 += a01
            h02 += a02
            h20 += a02
            h12 += a12
            h21 += a12
            v0, v1, v2 = w00 * e0 + w01 * e1, w01 * e0 + w11 * e1, w22 * e2
            g0 += -c * v0 + s * v1
            g1 += -s * v0 - c * v1
            g2 += hy * v0 - hx * v1 - v2
            rWr += e0 * v0 + e1 * v1 + e2 * v2
            continue
        # W times J's columns
        u00, u10, u20 = -c * w00 + s * w01, -c * w01 + s * w11, -c * w02 + s * w12
        u01, u11, u21 = -s * w00 - c * w01, -s * w01 - c * w11, -s * w02 - c * w12
        u02, u12, u22 = hy * w00 - hx * w01 - w02, hy * w01 - hx * w11 - w12, \
            hy * w02 - hx * w12 - w22
        a01 = -c * u01 + s * u11
        a02 = -c * u02 + s * u12
        a12 = -s * u02 - c * u12
        h00 += -c * u00 + s * u10
        h11 += -s * u01 - c * u11
        h22 += hy * u02 - hx * u12 - u22
        h01 += a01
        h10 += a01
        h02 += a02
        h20 += a02
        h12 += a12
        h21 += a12
        v0 = w00 * e0 + w01 * e1 + w02 * e2  # W r
        v1 = w01 * e0 + w11 * e1 + w12 * e2
        v2 = w02 * e0 + w12 * e1 + w22 * e2
        g0 += -c * v0 + s * v1
        g1 += -s * v0 - c * v1
        g2 += hy * v0 - hx * v1 - v2
        rWr += e0 * v0 + e1 * v1 + e2 * v2
    return [[h00, h01, h02], [h10, h11, h12], [h20, h21, h22]], [g0, g1, g2], rWr


def _add_rotated(R, M, c, s):
    """R (6,) plus ``J_m M J_m^T`` for M (3, 3) nested and J_m = blockdiag(R(theta)^T, 1)."""
    t00, t01, t02 = c * M[0][0] + s * M[1][0], c * M[0][1] + s * M[1][1], c * M[0][2] + s * M[1][2]
    t10, t11, t12 = -s * M[0][0] + c * M[1][0], -s * M[0][1] + c * M[1][1], \
        -s * M[0][2] + c * M[1][2]
    return (R[0] + c * t00 + s * t01, R[1] - s * t00 + c * t01, R[2] + t02,
            R[3] - s * t10 + c * t11, R[4] + t12, R[5] + M[2][2])


def _sym3(a):
    """Nested (3, 3) of six symmetric entries."""
    return [[a[0], a[1], a[2]], [a[1], a[3], a[4]], [a[2], a[4], a[5]]]


def _inv_sym3(a):
    """Inverse (6,) and determinant of a symmetric 3x3 matrix given as six entries."""
    a00, a01, a02, a11, a12, a22 = a
    c00, c01, c02 = a11 * a22 - a12 * a12, a12 * a02 - a01 * a22, a01 * a12 - a11 * a02
    det = a00 * c00 + a01 * c01 + a02 * c02
    return (c00 / det, c01 / det, c02 / det, (a00 * a22 - a02 * a02) / det,
            (a02 * a01 - a00 * a12) / det, (a00 * a11 - a01 * a01) / det), det


def _adjugate3(a):
    """The adjugate (nested lists) and determinant of a 3x3 matrix given as nested lists."""
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = a
    c00, c01, c02 = a11 * a22 - a12 * a21, a12 * a20 - a10 * a22, a10 * a21 - a11 * a20
    adj = [[c00, a02 * a21 - a01 * a22, a01 * a12 - a02 * a11],
           [c01, a00 * a22 - a02 * a20, a02 * a10 - a00 * a12],
           [c02, a01 * a20 - a00 * a21, a00 * a11 - a01 * a10]]
    return adj, a00 * c00 + a01 * c01 + a02 * c02


def _inv3_list(a):
    """Inverse (nested lists) of a 3x3 matrix (nested lists), by its adjugate."""
    adj, det = _adjugate3(a)
    if det == 0.0:
        raise np.linalg.LinAlgError("singular 3x3 matrix")
    return [[v / det for v in row] for row in adj]


def _matvec(a, v):
    return [a[0][0] * v[0] + a[0][1] * v[1] + a[0][2] * v[2],
            a[1][0] * v[0] + a[1][1] * v[1] + a[1][2] * v[2],
            a[2][0] * v[0] + a[2][1] * v[1] + a[2][2] * v[2]]
