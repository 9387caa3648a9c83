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
   odometry model (ceilnav.odometry; alpha1..alpha4 plus a per-step floor). Without odometry a
   random-walk model with ``no_odometry_sigma_*`` per frame is used.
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
   A contradicted belief is reported as 'lost', never as a confident pose.
5. Status: 'lost' without hypotheses or when the best one's position sigma exceeds
   ``lost_sigma_xy``; 'ambiguous' when a rival hypothesis is within ``ambiguity_log_ratio`` of the
   best; else 'ok'.

Detections that carry their own centre sigma (the detector's ``sigma_px``) are floored at
``min_sigma_px``: on rendered drives the detector's per-detection errors are 0.045 px RMS, but a
slow robot sees each cross from almost the same place frame after frame, so the errors are
correlated in time and do not average out as independent noise would. With the floor at 0.08 px
the NEES on the simulated calibration bay averages 3.2 (0.02 px: 31; 0.05 px: 7.1).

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

from ceilnav.angles import quarter_diff, wrap_pi
from ceilnav.camera import Camera
from ceilnav.factors import cross_residual
from ceilnav.global_localization import (GlobalLocalizationConfig, GlobalLocalizer,
                                         footprint_diameter)
from ceilnav.observations import planar_obs
from ceilnav.odometry import OdometryNoise, predict, relative_motion


@dataclass(frozen=True)
class LocalizerConfig:
    """Noise models, gates and hypothesis management. Units: metres, radians, pixels."""

    odometry_noise: OdometryNoise = OdometryNoise()
    no_odometry_sigma_xy: float = 0.05  # m per frame, random walk when there is no odometry
    no_odometry_sigma_theta: float = np.radians(3.0)
    sigma_px: float = 0.3  # detection centre sigma when the detections carry none
    min_sigma_px: float = 0.08  # floor on the detections' own sigmas (see below)
    sigma_theta: float = np.radians(0.5)  # image-angle sigma of a detection
    map_sigma_xy: float = 0.0  # added to every map cross without a covariance of its own
    map_sigma_theta: float = 0.0
    gate_p: float = 1e-4  # association gate, chi-square tail probability with 3 dof
    iterations: int = 2  # iterated EKF
    max_hypotheses: int = 64
    prune_log_ratio: float = np.log(1e6)
    ambiguity_log_ratio: float = np.log(100.0)
    kidnap_frames: int = 3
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

    def reset(self, pose=None, cov=None):
        """Forget everything; optionally start from a prior pose (3,) with covariance (3, 3)."""
        self._last_odom = None
        self.tracks = [] if pose is None else [Track(np.array(pose, float), np.array(cov, float))]

    # ------------------------------------------------------------------------------------------
    def step(self, t: float, odom, uv, theta, sigma_px=None) -> LocalizerOutput:
        """Process one frame: odometry pose (3,) or None, detections uv (K, 2) and theta (K,)."""
        cfg = self.config
        self._predict(odom)
        uv = np.asarray(uv, float).reshape(-1, 2)
        theta = np.asarray(theta, float).reshape(-1)
        k = len(uv)
        sig = cfg.sigma_px if sigma_px is None else np.maximum(sigma_px, cfg.min_sigma_px)
        event = ""
        n_matched = 0
        if k:
            rays = self.camera.unproject(uv, theta)
            obs_levels = [planar_obs(self.camera, rays, sig, cfg.sigma_theta, d)
                          for d in self.level_depth]
            matched_best = self._update_all(obs_levels)
            n_matched = matched_best
            best = self._best()
            if best is None or best.bad_frames > 0:
                # contradicted (or no belief): a kidnapping? Replace the bank when global
                # localization explains more, or when the contradiction has lasted.
                res = self.global_localizer.localize(rays, sig, cfg.sigma_theta)
                persistent = best is None or best.bad_frames >= cfg.kidnap_frames
                better = res.status == "ok" and res.best.n_inliers > matched_best
                if res.hypotheses and (better or persistent):
                    self._adopt(res)
                    event, n_matched = "relocalized", res.best.n_inliers
        self._manage()
        return self._output(t, k, n_matched, event)

    # ------------------------------------------------------------------------------------------
    def _predict(self, odom):
        cfg = self.config
        if odom is not None and self._last_odom is not None:
            delta = relative_motion(self._last_odom, odom)
            Q = cfg.odometry_noise.covariance(delta)
        else:
            delta = np.zeros(3)
            Q = np.diag([cfg.no_odometry_sigma_xy ** 2] * 2 + [cfg.no_odometry_sigma_theta ** 2])
            if self._last_odom is None and odom is not None:
                Q = np.zeros((3, 3)) if not self.tracks else Q
        if odom is not None:
            self._last_odom = np.asarray(odom, float)
        for tr in self.tracks:
            tr.pose, tr.cov = predict(tr.pose, tr.cov, delta, Q)

    def _update_all(self, obs_levels) -> int:
        """Update every track; returns the number of detections the best track matched."""
        best_matched, best_lw = 0, -np.inf
        rivals = len(self.tracks) > 1
        for tr in self.tracks:
            n_match, _, matched = self._update(tr, obs_levels)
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

    def _associate(self, tr: Track, obs_levels):
        """Nearest-cross association at the predicted pose, gated by the innovation.

        Returns, per detection (K,): the map cross or -1; and for every detection the residual
        r (K, 3), pose Jacobian J (K, 3, 3), measurement covariance R (K, 3, 3) and the ceiling
        point p (K, 2) at the depth of its cross.
        """
        best = None
        for lv, obs in enumerate(obs_levels):
            c, s = math.cos(tr.pose[2]), math.sin(tr.pose[2])
            w = obs.p @ np.array([[c, s], [-s, c]]) + tr.pose[:2]  # robot to world
            _, j = self.level_trees[lv].query(w)
            j = self.level_members[lv][j]
            r, J, J_m = cross_residual(tr.pose, self.xyt[j], obs.p, obs.phi,
                                       marker_jacobian=self._has_map_cov)
            R = np.zeros((len(j), 3, 3))
            R[:, :2, :2] = obs.cov_p
            R[:, 2, 2] = obs.sigma_phi ** 2
            if self._has_map_cov:
                R += J_m @ self.map_cov[j] @ np.swapaxes(J_m, 1, 2)
            S = J @ tr.cov @ np.swapaxes(J, 1, 2) + R
            m2 = np.einsum("ni,ni->n", r, np.linalg.solve(S, r[..., None])[..., 0])
            cand = (m2, j, r, J, R, obs.p)
            if best is None:
                best = cand
            else:  # several ceiling heights: keep, per detection, the best-fitting level
                better = m2 < best[0]
                best = tuple(np.where(better.reshape((-1,) + (1,) * (x.ndim - 1)), x, y)
                             for x, y in zip(cand, best))
        m2, j, r, J, R, p = best
        assign = np.where(m2 < self.gate, j, -1)
        matched = assign[assign >= 0]
        if len(np.unique(matched)) < len(matched):  # one detection per cross: the best fitting
            order = np.argsort(m2)
            ranked = assign[order]
            _, first = np.unique(ranked, return_index=True)
            dup = np.ones(len(order), bool)
            dup[first] = False
            assign[order[dup & (ranked >= 0)]] = -1
        return assign, r, J, R, p

    def _update(self, tr: Track, obs_levels):
        """Iterated EKF update of one track; returns (matched, detections)."""
        cfg = self.config
        assign, r, J, R, p = self._associate(tr, obs_levels)
        rows = np.flatnonzero(assign >= 0)
        k = len(assign)
        n_unmatched = k - len(rows)
        tr.log_w -= self._unmatched_penalty * n_unmatched
        tr.bad_frames = tr.bad_frames + 1 if n_unmatched >= 2 else 0
        if len(rows) == 0:
            return 0, k, rows
        j, r, J, R, p = assign[rows], r[rows], J[rows], R[rows], p[rows]
        phi = obs_levels[0].phi[rows]
        W, logdet_R = _inverse_and_logdet(R, self._has_map_cov)
        P0 = tr.cov
        P0_inv = np.linalg.inv(P0)
        JtW = np.einsum("nji,njk->nik", J, W)
        H = P0_inv + np.einsum("nij,njk->ik", JtW, J)
        g = np.einsum("nij,nj->i", JtW, r)
        step = np.linalg.solve(H, g)
        if len(self.tracks) > 1:  # weights only matter between rivals
            # innovation log-likelihood N(r; 0, J P0 J^T + R), by the matrix inversion and
            # determinant lemmas, all in 3x3 blocks
            maha = np.einsum("ni,nij,nj->", r, W, r) - g @ step
            logdet = logdet_R + math.log(np.linalg.det(H)) + math.log(np.linalg.det(P0))
            tr.log_w += -0.5 * (maha + logdet)
        prior = tr.pose
        x = prior - step
        for _ in range(cfg.iterations - 1):
            if abs(step[2]) < 1e-3 and np.hypot(step[0], step[1]) < 1e-3:
                break  # the linearisation error of a step this small is below a micrometre
            r, J, _ = cross_residual(x, self.xyt[j], p, phi, marker_jacobian=False)
            JtW = np.einsum("nji,njk->nik", J, W)
            H = P0_inv + np.einsum("nij,njk->ik", JtW, J)
            dx0 = x - prior
            dx0[2] = wrap_pi(dx0[2])
            step = np.linalg.solve(H, P0_inv @ dx0 + np.einsum("nij,nj->i", JtW, r))
            x = x - step
        x[2] = wrap_pi(x[2])
        tr.pose, tr.cov = x, np.linalg.inv(H)
        if self._has_map_cov:
            tr.map_term = self._map_term(x, j, J, W)
        return len(rows), k, j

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

    def _adopt(self, res):
        """Replace the hypotheses by global localization's, weighted by their probabilities."""
        logp = np.log(np.maximum(res.probabilities, 1e-300))
        self.tracks = [Track(h.pose.copy(), h.cov.copy(), float(lp))
                       for h, lp in zip(res.hypotheses, logp)]

    def _best(self) -> Track | None:
        return max(self.tracks, key=lambda tr: tr.log_w) if self.tracks else None

    def _manage(self):
        cfg = self.config
        if not self.tracks:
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
        lw = np.array([tr.log_w for tr in self.tracks])
        probs = np.exp(lw - lw.max())
        probs /= probs.sum()
        best = self.tracks[0]
        status = "ok"
        if len(lw) > 1 and lw[1] >= lw[0] - cfg.ambiguity_log_ratio:
            status = "ambiguous"
        if np.sqrt(max(best.cov[0, 0], best.cov[1, 1])) > cfg.lost_sigma_xy or best.bad_frames:
            status = "lost"
        hyps = [(tr.pose.copy(), float(pr)) for tr, pr in zip(self.tracks, probs)]
        cov = best.cov if best.map_term is None else best.cov + best.map_term
        if self.mount_cov is not None:
            cov = cov + self._mount_term(best.pose)
        return LocalizerOutput(t, status, best.pose.copy(), cov.copy(), k, n_matched,
                               len(self.tracks), event, hyps, best.cov.copy())


def _inverse_and_logdet(R, general: bool):
    """Inverses (N, 3, 3) of measurement covariances and the sum of their log-determinants.

    Without map covariances R is block diagonal, [[cov_p, 0], [0, sigma_phi^2]]: closed form.
    """
    if general:
        return np.linalg.inv(R), float(np.linalg.slogdet(R)[1].sum())
    a, b, d = R[:, 0, 0], R[:, 0, 1], R[:, 1, 1]
    det2 = a * d - b * b
    W = np.zeros_like(R)
    W[:, 0, 0], W[:, 1, 1] = d / det2, a / det2
    W[:, 0, 1] = W[:, 1, 0] = -b / det2
    W[:, 2, 2] = 1.0 / R[:, 2, 2]
    return W, float(np.log(det2 * R[:, 2, 2]).sum())
