"""``solve_survey``: the plain API of ``survey solve``. Detections and odometry in, a map out.

Steps (docs/survey.md has the maths):

1. Association and initial values (survey.solve.frontend): poses from odometry corrected by the
   crosses seen so far, crosses from the ceiling points of their detections, loop closures by
   pair signatures (GlobalLocalizer) with consistency over frames.
2. Bundle adjustment (survey.solve.ba) over every pose and cross: pixel and image-angle
   residuals through ``Camera.project``, odometry factors with the noise model's information,
   Huber loss; gauge: the first pose (fixed at its odometry reading). With ``solve_heights``
   every cross's ceiling depth is a variable too, held to the calibration's h_m by a tight
   Huber prior (the reference ceiling keeps the calibration's scale; a cross elsewhere moves).
3. Verification (survey.solve.verify): outliers, split, merge, drop; re-solve until nothing
   changes.
4. With anchors or an existing map: place the survey on them (survey.solve.align); anchors
   become strong priors, existing crosses fixed variables (or priors with ``refine_existing``);
   the first pose is released and the graph re-solved and re-verified.
5. Marginal covariances of every cross (and optionally pose) from the information matrix
   (survey.solve.covariance); existing crosses expected in view but never found are flagged.
   A cross's height ``z`` (above the floor) goes into the map when its depth left the reference
   ceiling (the prior's Huber threshold) and its marginal sigma is at most ``height_sigma_max``.

Example:
    res = solve_survey(odo, camera, det_frame, det_uv, det_theta, options=SurveyOptions())
    write_map("map.yaml", res.map); print(res.summary())
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.stats import chi2

from ceilnav.model import se2
from ceilnav.model.angles import wrap_pi, wrap_quarter
from ceilnav.model.camera import Camera
from ceilnav.errors import CeilnavError
from ceilnav.formats import Map, Poses
from ceilnav.model.observations import planar_obs
from ceilnav.model.odometry import OdometryNoise
from survey.solve.align import _transform_xyt, align_to_known
from survey.solve.ba import information_matrix, solve_graph
from survey.solve.covariance import landmark_marginals
from survey.solve.frontend import FrontendOptions, associate
from survey.solve.graph import Graph, odometry_factors
from survey.solve.heights import find_off_reference_crosses, reassociate
from survey.solve.verify import check_associations, compact


VERIFY_REL_TOL = 1e-6  # LM stop of the solves whose only use is the next verification


@dataclass(frozen=True)
class SurveyOptions:
    """Noise models, robust loss, verification and the gauge. Units: m, rad, px."""

    sigma_px: float = 0.3  # detection centre sigma when the detections carry none
    sigma_theta: float = np.radians(0.5)  # image-angle sigma
    odometry_noise: OdometryNoise = OdometryNoise()
    odometry_inflate: float = 1.0  # scales the odometry covariance in the bundle adjustment
    huber_k: float = 3.0  # Huber threshold on the whitened detection residual norm
    outlier_p: float = 1e-4  # verification gate (chi-square, 3 dof)
    min_observations: int = 3  # a cross needs this many detections
    merge_m: float = 0.05
    merge_rad: float = np.radians(2.0)
    max_rounds: int = 5  # solve / verify rounds
    max_iterations: int = 50  # LM iterations per solve
    anchor_sigma_xy: float = 1e-4  # anchors without a covariance of their own
    anchor_sigma_theta: float = np.radians(0.01)
    align_tol_m: float = 0.25  # matching the survey to anchors / an existing map
    align_tol_rad: float = np.radians(3.0)
    refine_existing: bool = False  # existing crosses move (as priors with their covariance)
    pose_covariances: bool = False
    unseen_margin_px: float = 40.0  # an existing cross this far inside an image is expected
    solve_heights: bool | None = None  # per-cross depth as a variable; None: when the calib
    # has h_m and mount.z (so heights can be written); True: whenever it has h_m
    height_prior_sigma: float = 0.002  # m: the prior toward h_m (about the calibration's own)
    height_prior_k: float = 2.0  # its Huber threshold (whitened): linear beyond 4 mm
    height_sigma_max: float = 0.005  # m: a height is written only with a marginal sigma below
    refine_calib: bool = False  # refine the calibration too (survey.solve.refine_calib)
    frontend: FrontendOptions = field(default_factory=FrontendOptions)


@dataclass
class SurveyResult:
    """The surveyed map (with covariances and flags), the poses and the residual statistics."""

    map: Map
    poses: Poses
    landmark_cov: np.ndarray  # (M, 3, 3)
    assoc: np.ndarray  # (K,) index into map per detection, -1: not used
    rms_px: float  # RMS pixel residual of the used detections
    landmark_rms_px: np.ndarray  # (M,) NaN for crosses without detections
    landmark_n_obs: np.ndarray  # (M,)
    flags: dict  # id -> list of flags ('unseen', 'anchor', 'existing', 'new')
    iterations: int
    cost: float
    rounds: int
    n_loop_closures: int
    verification: list = field(default_factory=list)  # stats per round
    timings: dict = field(default_factory=dict)
    graph: Graph | None = None  # the final factor graph (variables: poses, then map[:M])
    initial: tuple | None = None  # (poses (N, 3), crosses (M, 3)): front-end start for `graph`
    depth: np.ndarray | None = None  # (M,) solved ceiling depths above the optical centre
    depth_sigma: np.ndarray | None = None  # (M,) their marginal sigmas (NaN: not a variable)
    height_resolved: np.ndarray | None = None  # (M,) bool: off the reference ceiling, resolved
    calibration: object | None = None  # refine_calib: survey.solve.refine_calib.RefinedCalibration

    def summary(self, worst: int = 5) -> str:
        n_used = int((self.assoc >= 0).sum())
        lines = [f"landmarks: {len(self.map)} ({sum('new' in f for f in self.flags.values())} new)",
                 f"detections used: {n_used} of {len(self.assoc)}; loop closures: "
                 f"{self.n_loop_closures}; solve rounds: {self.rounds}, LM iterations: "
                 f"{self.iterations}",
                 f"RMS residual: {self.rms_px:.3f} px"]
        if self.height_resolved is not None and self.height_resolved.any():
            z = self.map.z[:len(self.height_resolved)][self.height_resolved]
            lines.append(f"crosses off the reference ceiling: {int(self.height_resolved.sum())}"
                         + (f" (z {np.nanmin(z):.3f} to {np.nanmax(z):.3f} m)"
                            if np.any(np.isfinite(z)) else " (no mount.z: heights not written)"))
        ok = np.isfinite(self.landmark_rms_px)
        order = np.flatnonzero(ok)[np.argsort(-self.landmark_rms_px[ok])][:worst]
        if len(order):
            lines.append("worst landmarks: " + ", ".join(
                f"{self.map.ids[j]} {self.landmark_rms_px[j]:.2f} px ({self.landmark_n_obs[j]} obs)"
                for j in order))
        if self.calibration is not None:
            lines.append(self.calibration.summary())
        unseen = [i for i, f in self.flags.items() if "unseen" in f]
        if unseen:
            lines.append(f"existing crosses not seen where the map says ({len(unseen)}): "
                         + ", ".join(unseen[:20]) + (" ..." if len(unseen) > 20 else ""))
        return "\n".join(lines)


def solve_survey(odometry, camera: Camera, det_frame, det_uv, det_theta, det_sigma_px=None,
                 frame_times=None, anchors: Map | None = None, existing: Map | None = None,
                 options: SurveyOptions = SurveyOptions(), progress=None,
                 _refine_names=None) -> SurveyResult:
    """Survey the crosses of a drive (see the module docstring).

    odometry (N, 3): odometry poses at the N frames; det_frame (K,) frame of each detection;
    det_uv (K, 2) px; det_theta (K,) image angles; det_sigma_px (K,) or None (options.sigma_px);
    frame_times (N,) for the output poses (default 0, 1, ...). anchors: known crosses in the
    building's frame; existing: an earlier map to extend. ``progress(step, n)`` for long steps.
    With ``options.refine_calib`` the survey runs twice: with the given calibration, then with
    the calibration refined on that solution, refined again at the end (``res.calibration``).
    """
    opt = options
    if opt.refine_calib:
        from survey.solve.refine_calib import refine_in_survey

        args = (odometry, camera, det_frame, det_uv, det_theta, det_sigma_px, frame_times,
                anchors, existing, replace(opt, refine_calib=False), progress)
        first = solve_survey(*args[:9], replace(opt, refine_calib=False, max_rounds=2), progress)
        final = {}

        def final_pass(camera1, names):
            final["res"] = solve_survey(*(args[:1] + (camera1,) + args[2:]), _refine_names=names)
            return final["res"].calibration

        cal = refine_in_survey(first, final_pass, camera)
        out = final["res"]
        out.calibration = cal
        out.timings = {**out.timings, "first_pass": sum(first.timings.values())}
        return out
    odo = np.asarray(odometry, float).reshape(-1, 3)
    n = len(odo)
    det_frame = np.asarray(det_frame, int).reshape(-1)
    k = len(det_frame)
    uv = np.asarray(det_uv, float).reshape(k, 2)
    theta = np.asarray(det_theta, float).reshape(k)
    if n < 2:
        raise CeilnavError("survey solve needs a drive of at least 2 frames with odometry")
    if k and (det_frame.min() < 0 or det_frame.max() >= n):
        raise CeilnavError(f"detections refer to frames outside 0..{n - 1}")
    sig = np.full(k, opt.sigma_px) if det_sigma_px is None else np.asarray(det_sigma_px, float)
    sig = np.where(np.isfinite(sig) & (sig > 0), sig, opt.sigma_px)
    sig_t = np.full(k, opt.sigma_theta)
    t_frames = np.arange(n, dtype=float) if frame_times is None else np.asarray(frame_times, float)
    if anchors is not None and existing is not None:
        raise CeilnavError("give anchors or an existing map, not both (the existing map anchors)")
    timings = {}

    t0 = time.perf_counter()
    order = np.argsort(det_frame, kind="stable")
    bounds = np.searchsorted(det_frame[order], np.arange(n + 1))
    frame_rows = [order[bounds[i]:bounds[i + 1]] for i in range(n)]
    fe = associate(camera, frame_rows, uv, theta, sig, sig_t, odo, opt.odometry_noise,
                   options=opt.frontend,
                   progress=(lambda m: progress("associate", m)) if progress else None)
    timings["associate"] = time.perf_counter() - t0
    rays = camera.unproject(uv, theta)
    obs = planar_obs(camera, rays, sig, sig_t)

    oi, oj, od, osq = odometry_factors(odo, opt.odometry_noise, opt.odometry_inflate)
    base = Graph.empty(n, 0)
    base = replace(base, odo_i=oi, odo_j=oj, odo_delta=od, odo_sqrt_info=osq,
                   huber_k=opt.huber_k)

    det_lm, lms = fe.assoc.copy(), fe.landmarks.copy()
    counts = np.bincount(det_lm[det_lm >= 0], minlength=len(lms))
    det_lm[(det_lm >= 0) & (counts[np.maximum(det_lm, 0)] < opt.min_observations)] = -1
    protected = np.zeros(len(lms), bool)
    known_of = np.full(len(lms), -1)  # index into anchors / existing
    poses = fe.poses.copy()
    t0 = time.perf_counter()
    state = dict(rounds=0, iterations=0, verification=[])
    heights = camera.h_m is not None and (
        opt.solve_heights if opt.solve_heights is not None else camera.mount.z is not None)
    h_m = camera.h_m
    dep = np.full(len(lms), np.nan if h_m is None else float(h_m))  # (M,) depth per cross

    def with_depths(g, dep):
        if h_m is None:
            return g
        var = ~g.fixed_lm if heights else np.zeros(g.n_landmarks, bool)
        return replace(g, depth=dep.copy(), depth_var=var if var.any() else None,
                       depth_prior=np.full(g.n_landmarks, float(h_m)),
                       depth_prior_sigma=opt.height_prior_sigma,
                       depth_prior_k=opt.height_prior_k)

    def solve_once(det_lm, lms, protected, known_of, dep, poses, prior_fn, fix_first,
                   rel_tol=1e-10):
        det_lm, lms, protected, old = compact(det_lm, lms, protected, protected.copy())
        known_of = known_of[old] if len(old) else known_of[:0]
        dep = dep[old]
        g = _graph(base, det_lm, det_frame, uv, theta, sig, sig_t, len(lms), fix_first)
        g = with_depths(prior_fn(g, known_of), dep)
        res = solve_graph(camera, g, poses, lms.copy(), opt.max_iterations, rel_tol=rel_tol,
                          progress=(lambda it, c: progress("solve", 1)) if progress else None)
        state["rounds"] += 1
        state["iterations"] += res.iterations
        if res.depth is not None:
            dep = res.depth.copy()
        return det_lm, lms, protected, known_of, dep, res, g

    def rounds(det_lm, lms, protected, known_of, dep, poses, prior_fn, fix_first):
        # the rounds before the last are only there to judge the associations: a looser stop
        # (VERIFY_REL_TOL) is enough for that; the final solve goes on to 1e-10 from there
        res, changed = None, False
        for _ in range(opt.max_rounds):
            det_lm, lms, protected, known_of, dep, res, g = solve_once(
                det_lm, lms, protected, known_of, dep, poses, prior_fn, fix_first,
                VERIFY_REL_TOL)
            poses, lms = res.poses, res.landmarks
            r2 = np.full(k, np.nan)
            used = np.flatnonzero(det_lm >= 0)
            r2[used] = np.sum(res.det_residuals ** 2, 1)
            det_lm, lms2, protected2, changed, stats = check_associations(
                det_lm, det_frame, r2, poses, lms, obs.p, obs.phi, outlier_p=opt.outlier_p,
                min_observations=opt.min_observations, merge_m=opt.merge_m,
                merge_rad=opt.merge_rad, protected=protected)
            stats["iterations"] = res.iterations
            state["verification"].append(stats)
            known_of = np.r_[known_of, np.full(len(lms2) - len(lms), -1)]
            dep = np.r_[dep, np.full(len(lms2) - len(lms), np.nan if h_m is None else h_m)]
            lms, protected = lms2, protected2
            if not changed:
                break
        # the final solve: the last verification's associations, to full precision (when that
        # verification changed nothing this continues the last round's LM for a few iterations)
        det_lm, lms, protected, known_of, dep, res, g = solve_once(
            det_lm, lms, protected, known_of, dep, poses, prior_fn, fix_first)
        poses, lms = res.poses, res.landmarks
        det_lm, lms, protected, old = compact(det_lm, lms, protected, protected.copy())
        known_of, dep = known_of[old], dep[old]
        return det_lm, lms, protected, known_of, dep, poses, res, g

    no_prior = lambda g, known_of: g
    det_lm, lms, protected, known_of, dep, poses, res, g = rounds(
        det_lm, lms, protected, known_of, dep, poses, no_prior, True)
    if heights and len(lms):
        # crosses off the reference ceiling that the front end (at h_m) could not follow
        m0 = len(lms)
        gate = float(chi2.ppf(1 - opt.outlier_p, 3))
        before = det_lm.copy()
        det_lm = reassociate(camera, poses, det_frame, uv, theta, sig, sig_t, det_lm, lms, dep,
                             gate)
        det_lm, lms, dep = find_off_reference_crosses(
            camera, poses, det_frame, rays, det_lm, lms, dep,
            min_observations=max(opt.min_observations, 5))
        if len(lms) > m0:  # short tracks of the new crosses join them
            det_lm = reassociate(camera, poses, det_frame, uv, theta, sig, sig_t, det_lm, lms,
                                 dep, gate)
        state["height_pass_new"] = len(lms) - m0
        if len(lms) > m0 or np.any(det_lm != before):
            protected = np.r_[protected, np.zeros(len(lms) - m0, bool)]
            known_of = np.r_[known_of, np.full(len(lms) - m0, -1)]
            det_lm, lms, protected, known_of, dep, poses, res, g = rounds(
                det_lm, lms, protected, known_of, dep, poses, no_prior, True)
    flags = {}
    known = anchors if anchors is not None else existing
    if known is not None and len(known):
        name = "anchors" if anchors is not None else "existing map"
        al = align_to_known(lms, known.xyt, opt.align_tol_m, opt.align_tol_rad, name=name)
        lms = _transform_xyt(al.T, lms)
        poses = _transform_xyt(al.T, poses)
        poses[:, 2] = wrap_pi(poses[:, 2])
        known_of[:] = -1
        known_of[al.pairs[:, 0]] = al.pairs[:, 1]
        protected = known_of >= 0
        fixed_known = existing is not None and not opt.refine_existing
        if fixed_known:
            lms[protected] = known.xyt[known_of[protected]]
        if h_m is not None:  # known crosses start at (existing: keep) their own heights
            kz = known.z[known_of[protected]]
            if np.any(np.isfinite(kz)) and camera.mount.z is not None:
                dep[np.flatnonzero(protected)[np.isfinite(kz)]] = kz[np.isfinite(kz)] - camera.mount.z

        def prior_fn(g, known_of):
            idx = np.flatnonzero(known_of >= 0)
            if fixed_known:
                fl = np.zeros(g.n_landmarks, bool)
                fl[idx] = True
                return replace(g, fixed_lm=fl)
            cov = known.cov[known_of[idx]].copy()
            bad = ~np.all(np.isfinite(cov.reshape(len(idx), -1)), axis=1)
            cov[bad] = np.diag([opt.anchor_sigma_xy ** 2, opt.anchor_sigma_xy ** 2,
                                opt.anchor_sigma_theta ** 2])
            cov += np.diag([1e-14, 1e-14, 1e-16])
            info = np.linalg.inv(cov)
            S = np.swapaxes(np.linalg.cholesky(info), 1, 2)
            return replace(g, prior_lm=idx, prior_mean=known.xyt[known_of[idx]],
                           prior_sqrt_info=S)

        det_lm, lms, protected, known_of, dep, poses, res, g = rounds(
            det_lm, lms, protected, known_of, dep, poses, prior_fn, False)
    timings["solve"] = time.perf_counter() - t0
    calibration = None
    if _refine_names is not None:  # the final pass of refine_calib: camera, poses, map jointly
        from survey.solve.refine_calib import refine_calibration

        t0 = time.perf_counter()
        calibration = refine_calibration(camera, g, poses, lms, res.depth, names=_refine_names)
        camera, poses, lms = calibration.camera, calibration.poses, calibration.landmarks
        res = replace(res, poses=poses, landmarks=lms, depth=calibration.depth,
                      det_residuals=calibration.det_residuals, cost=calibration.cost_after)
        timings["refine_calib"] = time.perf_counter() - t0

    if res.depth is not None:
        g = replace(g, depth=res.depth.copy())  # the graph at its solution
    t0 = time.perf_counter()
    H, free = information_matrix(camera, g, poses, lms, res.depth)
    m = len(lms)
    dpar = g.depth_param()
    lcov, pcov, zvar = _marginals(H, free, n, m, opt.pose_covariances, depth_param=dpar)
    timings["covariance"] = time.perf_counter() - t0
    z_sigma = np.sqrt(zvar)
    resolved = np.zeros(m, bool)
    if g.n_depths:
        moved = np.abs(res.depth - h_m) > opt.height_prior_k * opt.height_prior_sigma
        resolved = moved & (z_sigma <= opt.height_sigma_max)

    # residual statistics
    used = np.flatnonzero(det_lm >= 0)
    px = res.det_residuals[:, :2] * sig[used, None]
    rms = float(np.sqrt(np.mean(np.sum(px ** 2, 1)))) if len(used) else float("nan")
    n_obs = np.bincount(det_lm[used], minlength=m)
    sq = np.bincount(det_lm[used], weights=np.sum(px ** 2, 1), minlength=m)
    lrms = np.where(n_obs > 0, np.sqrt(sq / np.maximum(n_obs, 1)), np.nan)

    # the map: ids, flags, existing crosses carried over
    ids, xyt, cov = [], [], []
    taken = set(known.ids) if known is not None else set()
    counter = 0
    for j in range(m):
        if known_of[j] >= 0:
            lid = known.ids[known_of[j]]
            flags[lid] = ["anchor"] if anchors is not None else ["existing"]
        else:
            while f"L{counter:04d}" in taken:
                counter += 1
            lid = f"L{counter:04d}"
            taken.add(lid)
            flags[lid] = ["new"]
        ids.append(lid)
    xyt = list(lms)
    cov = list(lcov)
    if existing is not None:
        fixed_known = not opt.refine_existing
        for j in np.flatnonzero(known_of >= 0):
            if fixed_known and np.all(np.isfinite(existing.cov[known_of[j]])):
                cov[j] = existing.cov[known_of[j]]
        matched = set(known_of[known_of >= 0].tolist())
        missing = [e for e in range(len(existing)) if e not in matched]
        expected = _expected_in_view(camera, poses, existing.xyt[missing], opt.unseen_margin_px)
        for e, exp in zip(missing, expected):
            lid = existing.ids[e]
            ids.append(lid)
            xyt.append(existing.xyt[e])
            cov.append(existing.cov[e])
            flags[lid] = ["existing", "unseen"] if exp else ["existing", "not_in_view"]
    xyt = np.array(xyt).reshape(-1, 3)
    cov = np.array(cov).reshape(-1, 3, 3)
    z = np.full(len(ids), np.nan)
    if existing is not None:
        zi = {lid: zz for lid, zz in zip(existing.ids, existing.z)}
        z = np.array([zi.get(lid, np.nan) for lid in ids])
    if camera.mount.z is not None:  # heights above the floor of the crosses off the reference
        z[:m][resolved] = res.depth[resolved] + camera.mount.z
    flagged = {lid: f for lid, f in flags.items() if "unseen" in f}
    extra = dict(existing.extra) if existing is not None else {}
    extra.pop("flags", None)
    extra["survey"] = {"frames": int(n), "detections": int(k), "detections_used": int(len(used)),
                        "rms_px": rms, "anchored": anchors is not None}
    if flagged:
        extra["flags"] = flagged
    lmap = Map.from_arrays(xyt, z=z, cov=cov, ids=ids, extra=extra)
    out_poses = Poses(t_frames, poses, ["ok"] * n, pcov)
    assoc = np.full(k, -1)
    assoc[used] = det_lm[used]
    # the front end's values for the final graph (benchmarks start other solvers from them)
    init_l = _initial_crosses(fe.poses, det_frame[used], det_lm[used], obs.p[used],
                              obs.phi[used], m)
    return SurveyResult(lmap, out_poses, lcov, assoc, rms, lrms, n_obs, flags,
                        state["iterations"], res.cost, state["rounds"], fe.n_loop_closures,
                        state["verification"], timings, g, (fe.poses, init_l),
                        res.depth, z_sigma, resolved, calibration)


def _initial_crosses(poses, frame, lm, p, phi, m) -> np.ndarray:
    """(M, 3) mean ceiling point and four-fold mean arm angle of each cross's detections."""
    w = se2.transform_points(poses[frame], p)
    cnt = np.maximum(np.bincount(lm, minlength=m), 1)
    xy = np.stack([np.bincount(lm, weights=w[:, c], minlength=m) / cnt for c in range(2)], 1)
    a = 4 * (phi + poses[frame, 2])
    z = np.bincount(lm, np.cos(a), minlength=m) + 1j * np.bincount(lm, np.sin(a), minlength=m)
    return np.c_[xy, wrap_quarter(np.angle(z) / 4)]


def _marginals(H, free, n, m, pose_blocks, depth_param=None):
    """Cross covariances (M, 3, 3) and pose covariances (N, 3, 3) (NaN unless asked; 0 if fixed).

    depth_param (M,): each cross's depth parameter (Graph.depth_param(), -1: none); with it the
    depth variances (M,) (NaN where none) are returned third.
    """
    npp = int(np.sum(free < 3 * n))
    pos = np.full(int(free.max()) + 1 if len(free) else 1, -1)
    pos[free] = np.arange(len(free)) - npp  # index among the map parameters, -1: fixed
    cols = 3 * n + 3 * np.arange(m)[:, None] + np.arange(3)  # (M, 3)
    cols = np.where(cols < len(pos), pos[np.minimum(cols, len(pos) - 1)], -1)
    ok = np.all(cols >= 0, axis=1)
    blocks = cols[ok]
    if depth_param is not None:
        dp = np.where(depth_param >= 0, pos[np.minimum(np.maximum(depth_param, 0), len(pos) - 1)],
                      -1)
        blocks = np.c_[blocks, dp[ok]]
    lc_free, pc_free = landmark_marginals(H, npp, pose_blocks, map_blocks=blocks)
    lcov = np.zeros((m, 3, 3))
    lcov[ok] = lc_free[:, :3, :3]
    pcov = np.full((n, 3, 3), np.nan)
    if pose_blocks:
        pcov[:] = 0.0
        pcov[np.unique(free[free < 3 * n] // 3)] = pc_free
    if depth_param is None:
        return lcov, pcov
    zvar = np.full(m, np.nan)
    has = ok & (depth_param >= 0)
    zvar[has] = lc_free[has[ok], 3, 3]
    return lcov, pcov, zvar


def _graph(base: Graph, det_lm, det_frame, uv, theta, sig, sig_t, m, fix_first) -> Graph:
    used = det_lm >= 0
    fp = np.zeros(base.n_poses, bool)
    fp[0] = fix_first
    return replace(base, n_landmarks=m, det_pose=det_frame[used], det_lm=det_lm[used],
                   det_uv=uv[used], det_theta=theta[used], det_sigma_px=sig[used],
                   det_sigma_theta=sig_t[used], fixed_pose=fp, fixed_lm=np.zeros(m, bool),
                   prior_lm=np.zeros(0, int), prior_mean=np.zeros((0, 3)),
                   prior_sqrt_info=np.zeros((0, 3, 3)))


def _expected_in_view(camera: Camera, poses, xyt, margin_px) -> list[bool]:
    """Per cross (P, 3): does any pose put it at least margin_px inside the image?"""
    out = []
    from ceilnav.localize.global_localization import footprint_diameter

    reach = footprint_diameter(camera, camera.h_m)
    for m in xyt:
        near = np.flatnonzero(np.hypot(*(poses[:, :2] - m[:2]).T) < reach)
        if len(near) == 0:
            out.append(False)
            continue
        q, _ = camera.project(poses[near], np.broadcast_to(m, (len(near), 3)))
        out.append(bool(np.any(camera.in_image(q, margin_px))))
    return out
