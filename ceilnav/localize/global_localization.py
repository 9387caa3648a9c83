"""Global localization: where is the robot, with no prior, from crosses that all look alike?

For a kidnapped robot, or the first frame. The crosses carry no IDs, so association and pose are
found together:

1. Every pair of detections (a, b) gives two pose invariants, its length ``|p_b - p_a|`` and its
   relative angle ``phi_b - phi_a (mod pi/2)``. The map's ``PairIndex`` returns the ordered map
   pairs (i, j) within a tolerance set by the detection noise and the map's own uncertainty.
   The ``max_detection_pairs`` longest pairs are tried first (a long baseline fixes the heading
   best); if they leave the robot lost (among many false detections every one of them may hold
   one), the others, up to ``max_detection_pairs_lost`` pairs in all.
2. Each match (a->i, b->j) fixes the pose by the seed's 1.4 (heading from the baseline, unique
   modulo 2 pi), checked against the arms' heading (modulo pi/2).
3. Each candidate pose is verified against all detections: a detection that lands on a map cross
   (gated by Mahalanobis distance in position and angle) is an inlier. The score is a robust
   log-likelihood: ``-0.5 m2_a`` per inlier, ``-outlier_cost`` per detection no cross explains
   (false detections are rare, so an unexplained detection costs more than any inlier).
4. The best distinct candidates are refined by weighted least squares over their inliers
   (``refine_pose``), giving a covariance, and ranked. If another distinct pose scores within
   ``log(ambiguity_ratio)`` of the best, the answer is 'ambiguous' with every such hypothesis.
5. Significance: could the best hypothesis be a chance alignment of false detections? Were all N
   detections false (uniform in position and angle), a query of the pair index with tolerances
   (tol_d, tol_t) would hit ``n_pairs(|d_ij - d| <= tol_d) (2 tol_t / (pi/2))`` map pairs, of
   which a fraction ``2 tol_arm / (pi/2)`` passes the arm check: summed over the queries made,
   ``Lambda``, the expected number of chance candidates. Each of the other N - 2 detections is
   an inlier of a chance candidate with probability ``p_c = rho V_gate / (pi/2)`` (rho: crosses
   per square metre; V_gate: the volume ``(4/3) pi g^(3/2) var_p sqrt(var_t)`` of the inlier
   gate in (x, y, theta)). The expected number of chance candidates with n or more inliers is

       E_chance(n) = Lambda * P[Binomial(N - 2, p_c) >= n - 2].

   Against the real explanation (the n inliers are true detections, the pose is right), the
   chance one needs the n inliers to be false detections: posterior odds

       odds = E_chance(n) * (f / (1 - f))^n,   f = (N - n + a) / (N + a + b),

   f the frame's false-detection rate (its N - n unexplained detections, with a Beta(a, b)
   prior of mean ``prior_false_rate`` and weight ``prior_strength`` detections). When the
   chance probability ``odds / (1 + odds)`` exceeds ``max_chance`` the answer is 'lost' ("no
   better than chance"), with the hypotheses kept for inspection. Examples (10 x 8 map, 1.2 m
   grid): two detections both explained, E ~ 0.02, chance 1e-4; 2 of 28 detections (a burst of
   false crosses), E ~ 0.3, f = 0.7: chance 0.6, rejected; 3 of 28: chance ~ 1e-4, accepted.

Crosses at several ceiling heights are handled by trying each height level for each detection:
the pair invariants in metres depend on the depth the detection is placed at.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import ConvexHull, QhullError, cKDTree
from scipy.stats import binom, chi2

from ceilnav.model import se2
from ceilnav.model import seed
from ceilnav.model.angles import QUARTER, quarter_diff, wrap_pi
from ceilnav.model.camera import Camera, CeilingRays
from ceilnav.model.observations import PlanarObs, planar_obs
from ceilnav.localize.pair_index import PairIndex
from ceilnav.localize.pose_from_crosses import refine_pose


@dataclass(frozen=True)
class GlobalLocalizationConfig:
    """Tolerances and limits. Sigmas are of the map's own errors; detection noise comes per call."""

    max_pair_dist: float | None = None  # m; default: the camera's footprint at the deepest ceiling
    n_sigma: float = 4.0  # pair-query tolerance, in standard deviations
    map_sigma_xy: float = 0.002  # m
    map_sigma_theta: float = np.radians(0.1)  # rad
    max_detection_pairs: int = 20  # the longest detection pairs tried first
    max_detection_pairs_lost: int = 400  # if those leave the robot lost: this many in all
    max_hypotheses: int = 8  # distinct hypotheses refined and returned
    gate_p: float = 1e-3  # inlier gate: chi-square tail probability, 3 dof
    outlier_cost: float = 15.0  # log-likelihood cost of a detection no cross explains
    ambiguity_log_ratio: float = np.log(100.0)
    max_one_cross_candidates: int = 64  # one detection: 4 poses per map cross, if few enough
    merge_xy: float = 0.05  # m: candidates closer than this (and merge_theta) are one
    merge_theta: float = np.radians(3.0)
    max_chance: float = 0.05  # largest accepted probability that the best is chance (step 5)
    prior_false_rate: float = 0.05  # prior fraction of false detections (step 5)
    prior_strength: float = 10.0  # its weight, in detections


@dataclass
class Hypothesis:
    """A ranked pose hypothesis: pose (3,), cov (3, 3), log score, inliers, map index per detection."""

    pose: np.ndarray
    cov: np.ndarray
    log_score: float
    n_inliers: int
    assignment: np.ndarray  # (N,) map index per detection, -1 for outliers


@dataclass
class GlobalResult:
    """status 'ok', 'ambiguous' or 'lost'; hypotheses best first with their probabilities."""

    status: str
    hypotheses: list[Hypothesis] = field(default_factory=list)
    probabilities: np.ndarray = field(default_factory=lambda: np.zeros(0))
    reason: str = ""
    chance: float = float("nan")  # probability that the best is a chance alignment (step 5)

    @property
    def best(self) -> Hypothesis | None:
        return self.hypotheses[0] if self.hypotheses else None


class GlobalLocalizer:
    """Pose hypotheses from detections against a map of identical crosses.

    map_xyt (M, 3); map_z (M,) ceiling heights or None (NaN: the calibration's h_m); camera: the
    calibrated Camera (for depths and the footprint).
    """

    def __init__(self, map_xyt, camera: Camera, map_z=None,
                 config: GlobalLocalizationConfig = GlobalLocalizationConfig()):
        self.xyt = np.asarray(map_xyt, float)
        self.camera, self.config = camera, config
        z = np.full(len(self.xyt), np.nan) if map_z is None else np.asarray(map_z, float)
        self.depth = camera.depth_of(z)  # (M,)
        codes = np.round(self.depth / 0.01).astype(int)
        self.levels, self.level_of = np.unique(codes, return_inverse=True)
        self.level_depth = np.array([self.depth[self.level_of == k].mean()
                                     for k in range(len(self.levels))])
        self.level_members = [np.flatnonzero(self.level_of == k) for k in range(len(self.levels))]
        self.level_trees = [cKDTree(self.xyt[m, :2]) for m in self.level_members]
        max_dist = config.max_pair_dist or footprint_diameter(camera, self.depth.max())
        self.index = PairIndex(self.xyt, max_dist, scale_d=config.n_sigma * 0.003,
                               scale_theta=config.n_sigma * np.radians(0.3))
        self._pair_levels = self.level_of[self.index.pairs] if len(self.index) else None
        self._pair_d_sorted = np.sort(self.index.d)  # (P,) for the chance count (step 5)
        self.gate = chi2.ppf(1 - config.gate_p, 3)
        self.level_density = np.array([len(m) for m in self.level_members]) / _map_area(self.xyt)

    def crosses_near(self, xy, radius: float) -> np.ndarray:
        """Indices of map crosses within ``radius`` of the point xy (2,), all heights."""
        out = [self.level_members[k][self.level_trees[k].query_ball_point(xy, radius)]
               for k in range(len(self.levels))]
        return np.concatenate(out).astype(int) if out else np.zeros(0, int)

    # ------------------------------------------------------------------------------------------
    def localize(self, rays: CeilingRays, sigma_px=0.3, sigma_theta=np.radians(0.5)) -> GlobalResult:
        """Ranked pose hypotheses for detections ``rays`` (from Camera.unproject)."""
        n = len(rays)
        if n == 0:
            return GlobalResult("lost", reason="no crosses in view")
        obs_by_level = [planar_obs(self.camera, rays, sigma_px, sigma_theta, d)
                        for d in self.level_depth]
        if n == 1:
            return self._one_cross(obs_by_level)
        pairs = _pairs_longest_first(obs_by_level[0].p)
        tried = pairs[:self.config.max_detection_pairs]
        cands, n_chance = self._pair_candidates(obs_by_level, tried)
        res = self._judge(cands, n_chance, obs_by_level)
        more = pairs[len(tried):self.config.max_detection_pairs_lost]
        if res.status == "lost" and len(more):
            # among many false detections the longest pairs may all hold one: try the others,
            # and count the chance candidates of every query made (step 5 stays honest)
            extra, extra_chance = self._pair_candidates(obs_by_level, more)
            res = self._judge(np.concatenate([cands, extra]), n_chance + extra_chance,
                              obs_by_level)
        return res

    def _judge(self, cands, n_chance: float, obs_by_level) -> GlobalResult:
        """Verify and rank candidate poses (K, 3), then test the best against chance (step 5)."""
        n = len(obs_by_level[0])
        if len(cands) == 0:
            return GlobalResult("lost", reason="no pair of detections matches a pair of map crosses")
        scores, _, _ = self._verify(cands, obs_by_level)
        res = self._rank(cands, scores, obs_by_level)
        if res.hypotheses:
            res.chance = self._chance(n_chance, res.best.n_inliers, obs_by_level)
            if res.chance > self.config.max_chance:
                res.status = "lost"
                res.reason = (f"no better than chance: {res.best.n_inliers} of {n} detections "
                              f"explained, chance probability {res.chance:.2g}")
        return res

    def _chance(self, n_chance: float, n_inliers: int, obs_by_level) -> float:
        """The probability that the best hypothesis, with ``n_inliers``, is chance (step 5)."""
        cfg, n = self.config, len(obs_by_level[0])
        p_c = 0.0
        for rho, obs in zip(self.level_density, obs_by_level):
            var_p = 0.5 * np.trace(obs.cov_p, axis1=1, axis2=2) + cfg.map_sigma_xy ** 2  # (N,)
            var_t = obs.sigma_phi ** 2 + cfg.map_sigma_theta ** 2
            v_gate = 4.0 / 3.0 * np.pi * self.gate ** 1.5 * float(np.mean(var_p * np.sqrt(var_t)))
            p_c += rho * v_gate / QUARTER
        extra = n_inliers - 2  # beyond the pair that made the candidate
        tail = 1.0 if extra <= 0 else float(binom.sf(extra - 1, n - 2, min(p_c, 1.0)))
        a = cfg.prior_false_rate * cfg.prior_strength
        f = (n - n_inliers + a) / (n + cfg.prior_strength)
        odds = n_chance * tail * (f / (1.0 - f)) ** n_inliers
        return odds / (1.0 + odds)

    # ------------------------------------------------------------------------------------------
    def _one_cross(self, obs_by_level) -> GlobalResult:
        m = len(self.xyt)
        if 4 * m > self.config.max_one_cross_candidates:
            return GlobalResult("lost", reason=f"one cross cannot place the robot among {m} crosses")
        hyps = []
        for j in range(m):
            obs = obs_by_level[self.level_of[j]]
            for pose in seed.poses_from_one_cross(self.xyt[j], obs.xyt[0], k=1.0):
                est = refine_pose(pose, self.xyt[j:j + 1], obs, iterations=0)
                hyps.append(Hypothesis(pose, est.cov, 0.0, 1, np.array([j])))
        probs = np.full(len(hyps), 1.0 / len(hyps))
        status = "ambiguous" if len(hyps) > 1 else "ok"
        return GlobalResult(status, hyps, probs, reason="one cross: a quarter-turn symmetry")

    def _pair_candidates(self, obs_by_level, det_pairs=None):
        """Candidate poses (K, 3) from matching detection pairs ``det_pairs`` (P, 2) (default:
        every pair) to map pairs, and Lambda, the number of candidates that false detections
        would give on average in those queries (docstring, step 5)."""
        cfg = self.config
        if det_pairs is None:
            det_pairs = _pairs_longest_first(obs_by_level[0].p)
        a, b = det_pairs[:, 0], det_pairs[:, 1]
        n_chance, out = 0.0, []
        for la, oa in enumerate(obs_by_level):
            for lb, ob in enumerate(obs_by_level):
                dp = ob.p[b] - oa.p[a]  # (P, 2)
                d = np.hypot(dp[:, 0], dp[:, 1])
                u = dp / np.maximum(d, 1e-12)[:, None]
                var_d = np.einsum("pi,pij,pj->p", u, oa.cov_p[a] + ob.cov_p[b], u) \
                    + 2 * cfg.map_sigma_xy ** 2
                var_t = oa.sigma_phi[a] ** 2 + ob.sigma_phi[b] ** 2 + 2 * cfg.map_sigma_theta ** 2
                tol_d, tol_t = cfg.n_sigma * np.sqrt(var_d), cfg.n_sigma * np.sqrt(var_t)
                tol_arm = cfg.n_sigma * np.sqrt(oa.sigma_phi[a] ** 2 + cfg.map_sigma_theta ** 2)
                n_len = np.searchsorted(self._pair_d_sorted, d + tol_d, "right") \
                    - np.searchsorted(self._pair_d_sorted, d - tol_d, "left")
                n_chance += float(np.sum(n_len * np.minimum(1.0, 2 * tol_t / QUARTER)
                                         * np.minimum(1.0, 2 * tol_arm / QUARTER)))
                hits, q = self.index.query_many(d, ob.phi[b] - oa.phi[a], tol_d, tol_t)
                if len(self.levels) > 1 and len(hits):
                    lv = self.level_of[hits]
                    keep = (lv[:, 0] == la) & (lv[:, 1] == lb)
                    hits, q = hits[keep], q[keep]
                if len(hits):
                    out.append(self._poses_from_pairs(hits, oa.xyt[a[q]], ob.xyt[b[q]], tol_arm[q]))
        return (np.concatenate(out) if out else np.zeros((0, 3))), n_chance

    def _poses_from_pairs(self, hits, obs_a, obs_b, tol_arm) -> np.ndarray:
        """Vectorised 1.4: poses (K', 3) for map pairs hits (K, 2) seen as obs_a, obs_b (K, 3),
        those whose arms agree with the baseline's heading within tol_arm (K,)."""
        mi, mj = self.xyt[hits[:, 0]], self.xyt[hits[:, 1]]
        dpx, dpy = obs_a[:, 0] - obs_b[:, 0], obs_a[:, 1] - obs_b[:, 1]
        dmx, dmy = mi[:, 0] - mj[:, 0], mi[:, 1] - mj[:, 1]
        theta = np.arctan2(-dpy * dmx + dpx * dmy, dpx * dmx + dpy * dmy)
        # the arms must agree with the baseline's heading (mod pi/2)
        keep = np.abs(quarter_diff(mi[:, 2] - theta, obs_a[:, 2])) <= tol_arm
        theta, mi, mj, obs_a, obs_b = theta[keep], mi[keep], mj[keep], obs_a[keep], obs_b[keep]
        c, s = np.cos(theta), np.sin(theta)
        sx, sy = obs_a[:, 0] + obs_b[:, 0], obs_a[:, 1] + obs_b[:, 1]
        x = 0.5 * (mi[:, 0] + mj[:, 0] - c * sx + s * sy)
        y = 0.5 * (mi[:, 1] + mj[:, 1] - s * sx - c * sy)
        return np.c_[x, y, theta]

    def _verify(self, poses, obs_by_level):
        """Robust scores (K,), the matched map cross (K, N) (-1: none) and its level (K, N)."""
        cfg = self.config
        K, n = len(poses), len(obs_by_level[0])
        best_m2 = np.full((K, n), np.inf)
        best_idx = np.full((K, n), -1)
        for lv, obs in enumerate(obs_by_level):
            w = se2.transform_points(poses[:, None, :], obs.p[None, :, :])  # (K, N, 2)
            var_p = 0.5 * np.trace(obs.cov_p, axis1=1, axis2=2) + cfg.map_sigma_xy ** 2
            var_t = obs.sigma_phi ** 2 + cfg.map_sigma_theta ** 2
            radius = np.sqrt(self.gate * var_p.max())
            dist, j = self.level_trees[lv].query(w.reshape(-1, 2), distance_upper_bound=radius)
            found = np.isfinite(dist)
            j_map = np.full(K * n, -1)
            j_map[found] = self.level_members[lv][j[found]]
            dist, j_map = dist.reshape(K, n), j_map.reshape(K, n)
            dth = quarter_diff(self.xyt[np.maximum(j_map, 0), 2] - poses[:, 2:3], obs.phi[None])
            m2 = np.where(j_map >= 0, dist ** 2 / var_p + dth ** 2 / var_t, np.inf)
            better = m2 < best_m2
            best_m2[better], best_idx[better] = m2[better], j_map[better]
        inlier = best_m2 < self.gate
        scores = np.where(inlier, -0.5 * best_m2, -cfg.outlier_cost).sum(1)
        return scores, np.where(inlier, best_idx, -1), inlier

    def _rank(self, cands, scores, obs_by_level) -> GlobalResult:
        cfg = self.config
        distinct = []
        for k in np.argsort(-scores):
            if all(np.hypot(*(cands[k, :2] - cands[j, :2])) > cfg.merge_xy
                   or abs(wrap_pi(cands[k, 2] - cands[j, 2])) > cfg.merge_theta for j in distinct):
                distinct.append(k)
            if len(distinct) >= cfg.max_hypotheses:
                break
        hyps = [h for h in (self._refine(cands[k], obs_by_level) for k in distinct) if h is not None]
        hyps = _dedupe(sorted(hyps, key=lambda h: -h.log_score), cfg)
        if not hyps:
            return GlobalResult("lost", reason="no candidate pose explains two or more detections")
        ls = np.array([h.log_score for h in hyps])
        probs = np.exp(ls - ls.max())
        probs /= probs.sum()
        rivals = ls[1:] >= ls[0] - cfg.ambiguity_log_ratio
        status = "ambiguous" if np.any(rivals) else "ok"
        return GlobalResult(status, hyps, probs)

    def _refine(self, pose, obs_by_level, rounds: int = 2) -> Hypothesis | None:
        for _ in range(rounds):
            scores, assign, _ = self._verify(pose[None], obs_by_level)
            assign = _unique_assignment(assign[0], pose, self.xyt, obs_by_level[0])
            used = np.flatnonzero(assign >= 0)
            if len(used) < 2:
                return None
            obs = _obs_at_depths(obs_by_level, self.level_of[assign[used]], used)
            est = refine_pose(pose, self.xyt[assign[used]], obs)
            pose = est.pose
        scores, assign, inl = self._verify(pose[None], obs_by_level)
        return Hypothesis(pose, est.cov, float(scores[0]), int(inl[0].sum()), assign[0])


def _pairs_longest_first(p) -> np.ndarray:
    """Every pair (a, b), a < b, of the detections at planar points p (N, 2): (P, 2), longest
    baseline first (a long baseline fixes the heading best)."""
    a, b = np.triu_indices(len(p), 1)
    order = np.argsort(-np.hypot(*(p[b] - p[a]).T), kind="stable")
    return np.c_[a, b][order]


def _obs_at_depths(obs_by_level, levels, rows) -> PlanarObs:
    """PlanarObs for detections ``rows``, each placed at the depth of its matched cross's level."""
    p = np.array([obs_by_level[lv].p[r] for lv, r in zip(levels, rows)])
    cov = np.array([obs_by_level[lv].cov_p[r] for lv, r in zip(levels, rows)])
    base = obs_by_level[0]
    return PlanarObs(p, base.phi[rows], cov, base.sigma_phi[rows])


def _unique_assignment(assign, pose, xyt, obs) -> np.ndarray:
    """Keep one detection per map cross: the closest."""
    out = assign.copy()
    for j in np.unique(assign[assign >= 0]):
        rows = np.flatnonzero(assign == j)
        if len(rows) > 1:
            w = se2.transform_points(pose, obs.p[rows])
            keep = rows[np.argmin(np.linalg.norm(w - xyt[j, :2], axis=1))]
            out[rows[rows != keep]] = -1
    return out


def _dedupe(hyps, cfg) -> list[Hypothesis]:
    out = []
    for h in hyps:
        if all(np.hypot(*(h.pose[:2] - o.pose[:2])) > cfg.merge_xy
               or abs(wrap_pi(h.pose[2] - o.pose[2])) > cfg.merge_theta for o in out):
            out.append(h)
    return out


def _map_area(xyt) -> float:
    """Floor area (m^2) the map covers: its convex hull grown by half a metre all round (so that
    a map of a row of crosses, or of one, has an area), for the crosses' density."""
    xy = np.asarray(xyt, float)[:, :2]
    margin = 0.5
    try:
        hull = ConvexHull(xy)
        return float(hull.volume + hull.area * margin + np.pi * margin ** 2)
    except (QhullError, ValueError):  # fewer than 3 crosses, or all on a line
        span = float(np.ptp(xy, axis=0).max()) if len(xy) else 0.0
        return 2 * margin * span + np.pi * margin ** 2


def footprint_diameter(camera: Camera, depth: float) -> float:
    """Largest distance between two ceiling points seen in one image at ``depth`` (m)."""
    w, h = camera.image_size
    u, v = np.meshgrid(np.linspace(0, w - 1, 9), np.linspace(0, h - 1, 9))
    edge = (u == 0) | (u == w - 1) | (v == 0) | (v == h - 1)
    rays = camera.unproject(np.c_[u[edge], v[edge]], np.zeros(edge.sum()))
    p = rays.a * depth
    return float(np.max(np.linalg.norm(p[:, None] - p[None], axis=-1)))
