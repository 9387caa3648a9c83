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
   odometry model (ceilnav.model.odometry; alpha1..alpha4 plus a per-step floor). Without odometry the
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
   adopted only when it is better than chance (ceilnav.localize.global_localization, step 5); adopted
   while the belief was lost (not in the frame of a contradiction with a sure, better answer),
   it is reported 'ambiguous' until a later frame confirms it (``confirm_matches`` crosses
   matched at the pose the odometry predicts). A contradicted belief is reported as 'lost',
   never as a confident pose. Sure, or confirming, means explaining most of the frame's
   detections too (``_convincing``): two crosses out of seven are what a wrong pose finds by
   chance when the real crosses' angles or scale are off.
5. Consistency: the best hypothesis's fit (post-fit residuals of its matched crosses, the
   unmatched detections right next to a map cross, its correction to the odometry's prediction)
   goes into running tests over the last frames (ceilnav.localize.consistency): input that is
   off in a way the model does not know (another angle convention, a scale error, a wrong mount
   yaw, a mirrored calibration) fails them.
6. Status: 'lost' without hypotheses or when the best one's position sigma exceeds
   ``lost_sigma_xy``; 'ambiguous' when a rival hypothesis is within ``ambiguity_log_ratio`` of the
   best, the best is an unconfirmed relocalization, or a consistency test fails; else 'ok'. The
   output's ``reason`` says why a frame is not 'ok'.

Detections that carry their own centre sigma (the detector's ``sigma_px``) are floored at
``min_sigma_px``: on rendered drives the detector's per-detection errors are 0.045 px RMS, but a
slow robot sees each cross from almost the same place frame after frame, so the errors are
correlated in time and do not average out as independent noise would. With the floor at 0.08 px
the NEES on the simulated calibration bay averages 3.2 (0.02 px: 31; 0.05 px: 7.1).

Cost: a tracking frame has a handful of detections, so the per-detection 3x3 algebra (the
frame's observations, gating, the stacked update, its likelihood) runs as compiled loops
(ceilnav.localize._kernels, numba), what does not depend on the pose is computed once per frame
(``_frame``), and each hypothesis caches the map crosses around it for the nearest-cross search
(``_nearest``, exact: it falls back to the k-d tree when a distance bound cannot prove the
answer). tests/test_localizer_fast.py checks these against the plain numpy forms;
docs/performance.md has the timings.

The reported covariance adds what filtering cannot average away: the pose error that the map's
own errors cause in a single frame (a cross is wrong by the same amount every time it is seen)
and, given ``mount_cov``, the calibration's mount uncertainty.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree
from scipy.stats import chi2

from ceilnav.model.angles import wrap_pi
from ceilnav.model.camera import Camera
from ceilnav.localize.consistency import ConsistencyConfig, ConsistencyMonitor
from ceilnav.localize.global_localization import (GlobalLocalizationConfig, GlobalLocalizer,
                                         footprint_diameter)
from ceilnav.model.odometry import OdometryNoise, predict, relative_motion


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
    confirm_unexplained: float = 0.25  # and at most this share (or one) unexplained (_convincing)
    p_detect: float = 0.9  # probability that a cross well inside the image is detected
    expected_margin_px: float = 40.0  # a cross this far inside the image is expected to be seen
    lost_sigma_xy: float = 0.5
    global_config: GlobalLocalizationConfig = GlobalLocalizationConfig()
    consistency: ConsistencyConfig = ConsistencyConfig()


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
    # this frame's update: (detections, matched, near-miss crosses, fit_stats) or None
    fit: tuple | None = field(default=None, repr=False)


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
    reason: str = ""  # why the status is not 'ok' (empty when it is)


class Localizer:
    """Frame-by-frame localization against a map of identical crosses.

    map_xyt (M, 3); map_z (M,) heights or None; map_cov (M, 3, 3) or None (NaN rows: none).

    Example:
        >>> import numpy as np
        >>> from ceilnav.model.camera import Camera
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
        self.xyt = np.ascontiguousarray(map_xyt, float)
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
        _compiled()  # numba's kernels, compiled or loaded now rather than in the first frame
        # the kernels' arguments, typed once
        self._var_phi = float(config.sigma_theta) ** 2
        self._iterations = int(config.iterations)
        self._relinearise_tol = float(config.relinearise_tol)
        self.monitor = ConsistencyMonitor(config.consistency)
        self._inconsistent = ""  # the monitor's last verdict
        self._global_reason = ""  # why global localization's last answer was not adopted

    def reset(self, pose=None, cov=None):
        """Forget everything; optionally start from a prior pose (3,) with covariance (3, 3)."""
        self._last_odom = self._last_t = self._fix_t = None
        self.monitor = ConsistencyMonitor(self.config.consistency)
        self._inconsistent = self._global_reason = ""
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
        self._global_reason = ""
        for tr in self.tracks:
            tr.fit = None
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
                    sure = self._convincing(res.best.n_inliers, k)
                    self._adopt(res, confirmed=sure and (best is None or (better and not lost)))
                    event, n_matched = "relocalized", res.best.n_inliers
                    self._fix_t = t
                    if odom is None:
                        self._last_odom = None
                else:
                    self._global_reason = res.reason or f"global localization: {res.status}"
        self._manage()
        best = self.tracks[0] if self.tracks else None
        if best is not None and best.fit is not None and best.bad_frames == 0:
            self._inconsistent = self.monitor.add(*best.fit)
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

        The maths of ``ceilnav.model.observations.planar_obs``: at depth h the centre is at
        ``p = mount_xy + h a`` with covariance ``cov_p = h^2 sigma_px^2 (da/dq)(da/dq)^T``; the
        arm angle's variance is ``sigma_theta^2``. Computed once per frame for all hypotheses
        (``ceilnav.localize._kernels.frame_observations``): per level the points p (K, 2) (for the
        nearest-cross search) and per detection the residual covariance R = blockdiag(cov_p,
        sigma_theta^2), its inverse W (used without map covariances: R is then the same for
        every hypothesis), both as the six entries (00, 01, 02, 11, 12, 22) of a symmetric 3x3
        matrix, and det R.
        """
        k = len(rays)
        if np.ndim(sig):
            s2 = np.ascontiguousarray(np.asarray(sig, float) ** 2).reshape(k)
        else:
            s2 = np.full(k, float(sig) ** 2)
        p, p_max, R, W, det_R = _compiled().frame_observations(
            rays.a, rays.da_dq, s2, self.level_depth, self._mount_xy[0], self._mount_xy[1],
            self._var_phi)
        return _Frame(np.ascontiguousarray(rays.phi, float), p, p_max, R, W, det_R)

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

    def _nearest(self, tr: Track, lv: int, p, p_max: float, rot_t, xy) -> np.ndarray:
        """Index (K,) of the nearest map cross on level lv of each detection, at the track's pose.

        p (K, 2): the detections' robot-frame points on that level, p_max their largest norm.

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
        w = p @ rot_t + (ox, oy)  # (K, 2) world points relative to the cache centre
        if len(cache.idx):
            score = w @ cache.m2_t + cache.mm  # |w - m|^2 - |w|^2, (K, C)
            jj = score.argmin(1)
            s_min = score.min(1)
            s_max = float(s_min.max())
            e_max = p_max + math.sqrt(off2)
            bound = radius - 1e-9  # the rounding of the distances
            if e_max < bound and s_max <= (bound - e_max) ** 2 - e_max * e_max:
                return cache.idx[jj]
            ww = np.einsum("ij,ij->i", w, w)
            d2 = s_min + ww
            if all(math.sqrt(max(a, 0.0)) + math.sqrt(b) <= bound
                   for a, b in zip(d2.tolist(), ww.tolist())):
                return cache.idx[jj]
            del tr.near[lv]
        _, j = self.level_trees[lv].query(w + cache.centre_xy)
        return self.level_members[lv][j]

    def _candidates(self, tr: Track, frame) -> np.ndarray:
        """(L, K) the nearest map cross of each detection on each level, at the track's pose."""
        x, y, th = tr.pose.tolist()
        c, s = math.cos(th), math.sin(th)
        rot_t = np.array([[c, s], [-s, c]])  # rows p -> R(theta) p
        p_max = frame.p_max.tolist()
        if not len(frame.phi):
            return np.zeros((len(p_max), 0), np.int64)
        if len(p_max) == 1:
            return self._nearest(tr, 0, frame.p[0], p_max[0], rot_t, (x, y))[None]
        return np.stack([self._nearest(tr, lv, frame.p[lv], p_max[lv], rot_t, (x, y))
                         for lv in range(len(p_max))])

    def _update(self, tr: Track, frame):
        """Associate and update one track; returns (matched, detections, matched crosses).

        Association (``ceilnav.localize._kernels.associate``): each detection goes to the nearest map
        cross on each level (``_candidates``) and keeps the level with the smallest innovation
        ``m2 = r^T S^-1 r``, ``S = J P J^T + R``; it is accepted when m2 passes the gate, one
        detection per cross (the best fitting). Update (``ceilnav.localize._kernels.ekf_update``): all
        matched detections form one stacked measurement (3K rows), accumulated block by block:
        ``H = P0^-1 + sum J^T W J``, ``step = H^-1 (sum J^T W r)``, ``P = H^-1``, iterated while
        the step's linearisation error is above ``relinearise_tol`` of the posterior position
        sigma; with rivals, the innovation log-likelihood ``N(r; 0, J P0 J^T + R)`` by the matrix
        inversion and determinant lemmas.
        """
        cfg = self.config
        rivals = len(self.tracks) > 1  # weights only matter between rivals
        cand = self._candidates(tr, frame)
        assign, used, pose, cov, log_l, lin, th_lin, W, ok, fit = _compiled().track_update(
            tr.pose, tr.cov, frame.p, frame.R, frame.W, frame.det_R, frame.phi, cand, self.xyt,
            self.map_cov, self._has_map_cov, self.gate, self._iterations, self._relinearise_tol,
            rivals)
        k, n = len(assign), len(used)
        n_unmatched = k - n
        near = self._near_misses(pose if ok else tr.pose, frame, cand, assign) \
            if n_unmatched else ()
        tr.fit = (k, n, near, fit)
        tr.log_w -= self._unmatched_penalty * n_unmatched
        confirming = n >= cfg.confirm_matches
        tr.bad_frames = tr.bad_frames + 1 if n_unmatched >= 2 and not confirming else 0
        tr.confirmed = tr.confirmed or (confirming and self._convincing(n, k))
        if not n:
            return 0, k, used
        if not ok:
            raise np.linalg.LinAlgError("singular 3x3 matrix in the EKF update")
        if rivals:
            tr.log_w += log_l
        tr.pose, tr.cov = pose, cov
        if self._has_map_cov:
            c, s = math.cos(th_lin), math.sin(th_lin)
            J = np.zeros((n, 3, 3))  # the pose Jacobians at the last linearisation
            J[:, 0, 0], J[:, 0, 1], J[:, 0, 2] = -c, -s, lin[:, 4]
            J[:, 1, 0], J[:, 1, 1], J[:, 1, 2] = s, -c, -lin[:, 3]
            J[:, 2, 2] = -1.0
            tr.map_term = self._map_term(tr.pose, used, J, W[:, _SYM3])
        return n, k, used

    def _convincing(self, n_matched: int, k: int) -> bool:
        """Does a frame with n_matched of k detections explained confirm a hypothesis? At least
        ``confirm_matches`` crosses, and at most one or ``confirm_unexplained`` of the
        detections unexplained: two crosses among seven detections are what a wrong pose
        finds by chance (the other five being real crosses it cannot explain)."""
        cfg = self.config
        return n_matched >= cfg.confirm_matches and \
            k - n_matched <= max(1.0, cfg.confirm_unexplained * k)

    def _near_misses(self, pose, frame, cand, assign) -> tuple:
        """The map crosses (indices) that unmatched detections lie within
        ``consistency.near_miss_m`` of, at the pose (ceilnav.localize.consistency): real crosses
        whose angle or position disagrees with the map, where false detections would land
        anywhere."""
        c, s = math.cos(pose[2]), math.sin(pose[2])
        rot_t = np.array([[c, s], [-s, c]])
        lim2 = self.config.consistency.near_miss_m ** 2
        out = []
        for n in np.flatnonzero(assign < 0).tolist():
            d2, j = min((float(np.sum((frame.p[lv, n] @ rot_t + pose[:2]
                                       - self.xyt[cand[lv, n], :2]) ** 2)), int(cand[lv, n]))
                        for lv in range(cand.shape[0]))
            if d2 <= lim2:
                out.append(j)
        return tuple(out)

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
            reason = self._global_reason or ("no crosses in view" if not k else "no hypothesis")
            return LocalizerOutput(t, "lost", None, None, k, n_matched, 0, event, reason=reason)
        lw = [tr.log_w for tr in self.tracks]
        if len(lw) == 1 and math.isfinite(lw[0]):
            probs = (1.0,)
        else:
            probs = np.exp(np.array(lw) - max(lw))
            probs /= probs.sum()
        best = self.tracks[0]
        status, reason = "ok", ""
        if self._inconsistent:
            status, reason = "ambiguous", self._inconsistent
        if len(lw) > 1 and lw[1] >= lw[0] - cfg.ambiguity_log_ratio:
            status, reason = "ambiguous", f"{len(lw)} hypotheses fit"
        elif not best.confirmed:
            status, reason = "ambiguous", "relocalized, not yet confirmed by a later frame"
        var_x, var_y = float(best.cov[0, 0]), float(best.cov[1, 1])
        if math.sqrt(max(var_x, var_y)) > cfg.lost_sigma_xy:
            status, reason = "lost", self._global_reason or "position sigma above lost_sigma_xy"
        elif best.bad_frames:
            status, reason = "lost", self._global_reason or (
                f"the detections contradict the pose ({best.bad_frames} frames)")
        hyps = [(tr.pose.copy(), float(pr)) for tr, pr in zip(self.tracks, probs)]
        cov = best.cov if best.map_term is None else best.cov + best.map_term
        if self.mount_cov is not None:
            cov = cov + self._mount_term(best.pose)
        return LocalizerOutput(t, status, best.pose.copy(), cov.copy(), k, n_matched,
                               len(self.tracks), event, hyps, best.cov.copy(), reason)


@functools.cache
def _compiled():
    """ceilnav.localize._kernels: numba is imported with the first Localizer (not by ``import ceilnav``)
    and every kernel compiled or loaded from its cache then."""
    from ceilnav.localize import _kernels

    _kernels.warm_up()
    return _kernels


class _Frame:
    """A frame's detections: arm angles phi (K,) and, per ceiling level (L of them), the
    robot-frame points p (L, K, 2) with their largest norm p_max (L,), the residual covariances
    R and their inverses W (L, K, 6) and det R (L, K) (``ceilnav.localize._kernels.frame_observations``)."""

    __slots__ = ("phi", "p", "p_max", "R", "W", "det_R")

    def __init__(self, phi, p, p_max, R, W, det_R):
        self.phi, self.p, self.p_max, self.R, self.W, self.det_R = phi, p, p_max, R, W, det_R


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


# (n, 6) six symmetric entries -> (n, 3, 3)
_SYM3 = np.array([[0, 1, 2], [1, 3, 4], [2, 4, 5]])
