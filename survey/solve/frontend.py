"""Association of identical crosses across frames: an incremental map built along the drive.

The crosses carry no IDs, so which detections are the same cross is decided here, frame by frame:

1. Predict the robot pose with the odometry increment (EKF prediction, covariance from the
   ceilnav.model.odometry noise model): ``x' = x (+) d``, ``P' = F P F^T + G Q G^T``.
2. Gate: each detection (placed on the ceiling through ``Camera.unproject``) against the crosses
   of the map built so far that were seen *recently* (within ``recent_m`` metres of driving): the
   innovation ``nu = cross_residual(x', m_j, p_a, phi_a)`` (position, angle modulo pi/2) with
   ``S = J P J^T + R_a + R_m`` must pass a chi-square gate; ``R_m`` grows with the driving since
   the cross was last seen (``drift_per_m``). Matches are made greedily, best first, one
   detection per cross.
3. Update the pose (Gauss-Newton on the odometry prior plus the matched crosses).
4. Loop closure: when the robot is within ``loop_window_m`` of crosses seen long ago ("old"),
   every ``loop_every`` frames the frame's detections are matched against those old crosses with
   ``ceilnav.localize.global_localization.GlobalLocalizer`` (pair signatures: length and relative angle,
   then 1.4 and verification), restricted to that window. A hypothesis must be unambiguous, have
   ``loop_min_inliers`` inliers, and give the same correction ``C = x_hyp (-) x'`` (within
   ``loop_agree_m``, ``loop_agree_rad``) on ``loop_consistent`` attempts in a row: consistency
   over frames. Then the pose jumps to the hypothesis and its detections join the old crosses.
5. Detections still unmatched start new crosses (running means of the world positions; angles
   by the four-fold circular mean).

Wrong or duplicated crosses that slip through (a duplicate made just before a loop closed, a
false detection) are dealt with after bundle adjustment (survey.solve.verify).

Speed. What does not depend on the sequential state is computed once for the drive (rays,
ceiling points and their covariances, odometry increments and their noise, the footprint). The
frame loop -- steps 1-3 and 5, and the cheap checks of 4 -- runs compiled
(survey.solve._frontend_kernels: copies of the planar algebra of ``cross_residual`` and
``ceilnav.model.odometry.predict``, tested against them to 1e-12) and returns to Python only for a
loop-closure attempt with enough detections and old crosses in the window. There two necessary
conditions of an accepted hypothesis are tested first, with the localizer's own tolerances and
gate (widened by ``PAIR_SLACK`` = 1e-6 relative, so that the answer is always the localizer's):
some pair of detections matches a pair of the old crosses in length, relative angle and arm
heading (else it answers 'lost'), and some three detections can be inliers of one pose (else
its best hypothesis has fewer than 3 inliers). The GlobalLocalizer is built only for attempts
that pass. On the benchmark's 10,000-frame drive 1,889 attempts reach these tests and 5 the
localizer. Being necessary conditions, the tests change no association: the pair test never
rejects a frame the localizer has candidates for (tests/test_frontend_fast.py), and on the
benchmark's drives every ``assoc`` entry, the crosses and the loop closures are those of asking
the localizer every time (poses and crosses agree to 1e-12). Association time:
``res.timings['associate']``, reported by benchmarks/bench_survey.py (docs/performance.md,
"Survey solve").
A process's first compiled call costs about 0.6 s more (numba's start-up; with an empty cache
in ``__pycache__`` the kernels compile once, for 10-30 s).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2

from ceilnav.model import se2
from ceilnav.model.angles import quarter_diff, wrap_pi
from ceilnav.model.camera import Camera, CeilingRays
from ceilnav.localize.global_localization import (GlobalLocalizationConfig, GlobalLocalizer,
                                         footprint_diameter)
from ceilnav.model.observations import planar_obs
from ceilnav.model.odometry import OdometryNoise, relative_motion
from survey.solve import _frontend_kernels as _fk

_ANGLE_FLOOR2 = np.radians(0.05) ** 2  # rad^2 added to every angle variance

LOOP_CACHE_M = 1e-3  # a cached loop-closure index is reused while its crosses moved less
LOOP_CACHE_RAD = 1e-3
PAIR_SLACK = 1e-6  # relative widening of the loop-closure pre-tests' tolerances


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


def associate(camera: Camera, frame_rows, uv, theta, sigma_px, sigma_theta, odo,
              noise: OdometryNoise = OdometryNoise(), start_pose=None,
              options: FrontendOptions = FrontendOptions(), progress=None) -> FrontendResult:
    """Associate detections across frames; initial poses and crosses (see the module doc).

    frame_rows: per frame, the indices of its detections into uv (K, 2), theta (K,), sigma_px
    (K,), sigma_theta (K,). odo (N, 3): odometry poses per frame. start_pose: the first frame's
    pose (default odo[0]). progress(n) after runs of n frames.

    Everything that does not depend on the sequential state is computed once for the whole
    drive (``_prepare_drive``). The sequential part runs compiled
    (survey.solve._frontend_kernels.run) and comes back here only for the loop-closure attempts
    that need the GlobalLocalizer (``_loop_closure``).
    """
    opt = options
    n = len(frame_rows)
    K = len(theta)
    sigma_px, sigma_theta = np.asarray(sigma_px, float), np.asarray(sigma_theta, float)
    d = _prepare_drive(camera, frame_rows, uv, theta, sigma_px, sigma_theta,
                       np.asarray(odo, float), noise, opt)
    # the incremental map (capacity: one cross per detection) and the sequential state
    xy, z4, th = np.zeros((K, 2)), np.zeros((K, 2)), np.zeros(K)
    cells, n_obs, seen = np.zeros((K, 2), np.int64), np.zeros(K, np.int64), np.zeros(K)
    state = np.zeros(4, np.int64)
    state[_fk.LAST] = -10 ** 9
    assoc = np.full(K, -1, np.int64)
    poses = np.zeros((n, 3))
    pose = np.array(odo[0] if start_pose is None else start_pose, float)
    P = np.diag([1e-8, 1e-8, 1e-10])
    matched_buf = np.zeros(max(int(d.lens.max(initial=0)), 1), np.int64)
    near_buf = np.zeros(max(K, 1), np.int64)
    loop = {"corr": None, "cache": {}}
    n_loops = 0
    fixed = (d.reach, opt.recent_m, opt.map_sigma_m, opt.drift_per_m, d.gate, opt.forget,
             opt.cell_m)
    frame = (d.starts, d.rows, d.p, d.cov, d.phi, d.var_phi)
    f = 0
    while f < n:
        stop = _fk.run(f, pose, P, d.deltas, d.Q, d.odometer, *frame, xy, z4, th, cells, n_obs,
                       seen, state, assoc, poses, matched_buf, near_buf, *fixed, opt.loop_every,
                       opt.loop_window_m, max(2, opt.loop_min_inliers))
        if progress:
            progress(stop - f + (stop < n))
        f = stop
        if f >= n:
            break
        # frame f: gated, a loop-closure attempt against the old crosses near the pose
        matched = matched_buf[:d.starts[f + 1] - d.starts[f]]
        old = near_buf[:state[_fk.N_NEAR]].copy()
        n_loops += _loop_closure(camera, d, f, pose, P, matched, old, xy, th, state, sigma_px,
                                 sigma_theta, opt, loop)
        _fk.finish_frame(f, pose, P, *frame, matched, xy, z4, th, cells, n_obs, seen, state,
                         d.odometer, opt.map_sigma_m, opt.drift_per_m, d.gate, opt.forget,
                         opt.cell_m, assoc, poses)
        f += 1
    size = int(state[_fk.SIZE])
    lms = np.c_[xy[:size], th[:size]]  # (M, 3)
    return FrontendResult(assoc, lms, poses, n_loops)


@dataclass
class _Drive:
    """What the front end computes once for the drive; detections in frame order: rows
    ``rows[starts[f]:starts[f + 1]]`` (into the input's K) are frame f's."""

    rays: CeilingRays  # (K,) input order
    lens: np.ndarray  # (N,) detections per frame
    starts: np.ndarray  # (N + 1,)
    rows: np.ndarray  # (K,)
    p: np.ndarray  # (K, 2) ceiling points at h_m, robot frame (frame order, as below)
    cov: np.ndarray  # (K, 2, 2) their covariances
    phi: np.ndarray  # (K,) arm angles, robot frame
    var_phi: np.ndarray  # (K,) their variances (plus _ANGLE_FLOOR2)
    deltas: np.ndarray  # (N, 3) odometry increments (see _odometry_steps)
    Q: np.ndarray  # (N, 3, 3) their front-end noise
    odometer: np.ndarray  # (N,) driven distance
    gate: float  # chi-square gate, 3 dof
    reach: float  # m: half the footprint plus 0.2
    glc: GlobalLocalizationConfig  # the loop-closure localizer's configuration
    loc_gate: float  # its inlier gate


def _prepare_drive(camera: Camera, frame_rows, uv, theta, sigma_px, sigma_theta, odo,
                   noise: OdometryNoise, opt: FrontendOptions) -> _Drive:
    """Rays, ceiling points and covariances, odometry steps, gates and footprint (``_Drive``)."""
    n = len(frame_rows)
    rays = camera.unproject(uv, theta)  # every detection at once
    obs = planar_obs(camera, rays, sigma_px, sigma_theta)
    diameter = footprint_diameter(camera, camera.h_m)
    # the map's pair index needs the footprint; every cross is at h_m here: computed once
    glc = GlobalLocalizationConfig(max_hypotheses=4, max_pair_dist=diameter)
    lens = np.array([len(r) for r in frame_rows])
    starts = np.zeros(n + 1, np.int64)
    starts[1:] = np.cumsum(lens)
    rows = (np.concatenate([np.asarray(r, np.int64) for r in frame_rows]) if n
            else np.zeros(0, np.int64))  # (K,)
    deltas, Q, odometer = _odometry_steps(odo, noise, opt.odometry_inflate)
    return _Drive(rays, lens, starts, rows, np.ascontiguousarray(obs.p[rows]),
                  np.ascontiguousarray(obs.cov_p[rows]), np.ascontiguousarray(obs.phi[rows]),
                  obs.sigma_phi[rows] ** 2 + _ANGLE_FLOOR2, deltas, Q, odometer,
                  chi2.ppf(1 - opt.gate_p, 3), 0.5 * diameter + 0.2, glc,
                  chi2.ppf(1 - glc.gate_p, 3))


def _loop_closure(camera, d: _Drive, f, pose, P, matched, old, xy, th, state, sigma_px,
                  sigma_theta, opt: FrontendOptions, loop) -> int:
    """Frame f's loop-closure attempt against the old crosses ``old`` (B,) near the pose.

    A hypothesis (``_try_loop``) whose correction ``C = x_hyp (-) x'`` agrees with the last
    attempt's (``loop_agree_m``, ``loop_agree_rad``) counts one more (``state[COUNT]``); at
    ``loop_consistent`` the pose and P (changed in place) jump to it and its detections join the
    old crosses in ``matched`` (A,) (one detection per cross). Returns 1 when that moved the
    pose, else 0. ``loop`` (kept across frames): the last correction and ``_try_loop``'s cache.
    """
    r0, r1 = d.starts[f], d.starts[f + 1]
    old_xyt = np.empty((len(old), 3))  # (B, 3)
    old_xyt[:, :2], old_xyt[:, 2] = xy[old], th[old]
    frows = d.rows[r0:r1]
    hit = _try_loop(camera, pose, d.rays, frows, sigma_px[frows], sigma_theta[frows], d.p[r0:r1],
                    d.cov[r0:r1], old_xyt, old, d.glc, d.loc_gate, opt, loop["cache"])
    if hit is None:
        state[_fk.COUNT] = 0
        return 0
    hpose, hcov, hassign = hit
    corr = se2.compose(hpose, se2.inverse(pose))
    prev = loop["corr"]
    agree = (prev is not None and np.hypot(*(corr[:2] - prev[:2])) < opt.loop_agree_m
             and abs(wrap_pi(corr[2] - prev[2])) < opt.loop_agree_rad)
    state[_fk.COUNT] = state[_fk.COUNT] + 1 if agree else 1
    loop["corr"] = corr
    if state[_fk.COUNT] < opt.loop_consistent:
        return 0
    moved = np.hypot(*corr[:2]) > 1e-3 or abs(corr[2]) > 1e-4
    pose[:] = hpose
    P[:] = hcov + np.diag([1e-8, 1e-8, 1e-10])
    taken = hassign >= 0
    matched[taken] = hassign[taken]
    _, first = np.unique(matched, return_index=True)
    dup = np.ones(len(matched), bool)
    dup[first] = False
    matched[dup & (matched >= 0)] = -1
    state[_fk.COUNT] = 0
    return int(moved)


def _odometry_steps(odo, noise: OdometryNoise, inflate: float):
    """Per frame f >= 1 the odometry increment ``relative_motion(odo[f-1], odo[f])`` (N, 3), its
    front-end noise ``inflate * noise.covariance`` (N, 3, 3), and the odometer (N,): the driven
    distance up to frame f (row 0: zero motion, zero distance)."""
    n = len(odo)
    deltas = np.zeros((n, 3))
    Q = np.zeros((n, 3, 3))
    for f in range(1, n):
        deltas[f] = relative_motion(odo[f - 1], odo[f])
        Q[f] = inflate * noise.covariance(deltas[f])
    odometer = np.cumsum(np.hypot(deltas[:, 0], deltas[:, 1]))  # sequential sums, as driven
    return deltas, Q, odometer


def _median(v) -> float:
    """np.median of a short vector, without its overhead (same value)."""
    s = sorted(v.tolist())
    h = len(s) // 2
    return s[h] if len(s) % 2 else (s[h - 1] + s[h]) / 2


def _try_loop(camera, pose, rays, rows, sigma_px, sigma_theta, p, cov, old_xyt, old_ids, glc,
              loc_gate, opt, cache):
    """A loop-closure hypothesis (pose, cov, assignment as landmark ids) or None.

    rays: every detection's; rows (A,) the frame's detections, sigma_px, sigma_theta (A,) theirs,
    p (A, 2), cov (A, 2, 2) their ceiling points at h_m. old_xyt (B, 3), old_ids (B,): the old
    crosses within reach of the window (at least two; the frame has at least
    ``max(2, loop_min_inliers)`` detections, since a hypothesis counts at most one inlier per
    detection).

    ``cache`` (a dict kept across frames) holds the last local map: consecutive attempts mostly
    see the same old crosses, and the map (with its GlobalLocalizer, built when first needed) is
    reused while they are the same crosses within LOOP_CACHE_M of where they were.

    Before the localizer runs, two necessary conditions of an accepted hypothesis are checked
    (compiled, with the localizer's tolerances and gate; loc_gate is its inlier gate): some pair
    of detections matches a pair of the map's crosses in length and relative angle
    (``pair_match_possible``, else the localizer answers 'lost'), and some three detections can
    be inliers of one pose (``inlier_triple_possible``, else the best hypothesis has fewer than
    3 inliers). Nearly all attempts fail one of them (crosses of the neighbouring lane: often
    only two of them in view), and the answer is the localizer's: None.
    """
    hit = cache.get("gl")
    if not (hit is not None and np.array_equal(hit[0], old_ids)
            and np.max(np.abs(hit[1][:, :2] - old_xyt[:, :2])) < LOOP_CACHE_M
            and np.max(np.abs(quarter_diff(hit[1][:, 2], old_xyt[:, 2]))) < LOOP_CACHE_RAD):
        hit = cache["gl"] = [old_ids.copy(), old_xyt.copy(), None]
    sub_ids, sub = hit[0], hit[1]
    # the detections as the localizer sees them: its pixel and angle sigmas are the medians
    s_px, s_th = _median(sigma_px), _median(sigma_theta)
    cov_loc = cov * (s_px / sigma_px)[:, None, None] ** 2  # (A, 2, 2)
    var_phi, phi = np.full(len(rows), s_th ** 2), rays.phi[rows]  # (A,)
    var_xy, var_t = glc.map_sigma_xy ** 2, glc.map_sigma_theta ** 2
    if not _fk.pair_match_possible(p, cov_loc, var_phi, phi, sub, glc.max_pair_dist,
                                   glc.n_sigma, var_xy, var_t, PAIR_SLACK):
        return None
    if opt.loop_min_inliers >= 3 and not _fk.inlier_triple_possible(
            p, cov_loc, var_phi, phi, sub, loc_gate, var_xy, var_t, PAIR_SLACK):
        return None
    if hit[2] is None:
        hit[2] = GlobalLocalizer(sub, camera, config=glc)
    res = hit[2].localize(CeilingRays(rays.a[rows], rays.phi[rows], rays.da_dq[rows]), s_px, s_th)
    if res.status != "ok" or res.best.n_inliers < opt.loop_min_inliers:
        return None
    h = res.best
    if np.hypot(*(h.pose[:2] - pose[:2])) > opt.loop_window_m:
        return None
    assign = np.where(h.assignment >= 0, sub_ids[np.maximum(h.assignment, 0)], -1)
    return h.pose, h.cov, assign
