"""The survey front end's compiled kernels (survey.solve._frontend_kernels) against numpy forms.

Each kernel is a compiled copy of planar algebra that is written once elsewhere: the EKF
prediction (ceilnav.model.odometry.predict), the planar cross residual and its pose Jacobian
(ceilnav.model.factors.cross_residual), the gate's innovation ``nu^T S^-1 nu`` with
``S = J P J^T + R``, the Gauss-Newton pose update and the robust update (their numpy forms, as
the front end had them, are written out here), and the loop closure's pair test, which must never
say "no candidate" where ``GlobalLocalizer._pair_candidates`` finds one. Then the front end as a
whole on a drive round a loop with false detections, against the simulator's truth.
"""

import numpy as np
import pytest
from scipy.stats import chi2

from ceilnav.model import se2
from ceilnav.model.angles import QUARTER, quarter_diff
from ceilnav.model.camera import Camera, Mount
from ceilnav.model.factors import cross_residual
from ceilnav.localize.global_localization import (GlobalLocalizationConfig, GlobalLocalizer,
                                         footprint_diameter)
from ceilnav.model.observations import planar_obs
from ceilnav.model.odometry import OdometryNoise, predict
from ceilnav.sim.detections import simulate_detections
from ceilnav.sim.world import jittered_grid
from survey.solve import _frontend_kernels as fk
from test_survey_solve import loop_drive  # the survey tests' loop with heading drift
from survey.solve.frontend import (PAIR_SLACK, FrontendOptions, _ANGLE_FLOOR2, _odometry_steps,
                                   associate)

CAM = Camera("LENSMODEL_OPENCV5", [600.0, 600.0, 320.0, 240.0, -0.2, 0.05, 0.0, 0.0, 0.0],
             (640, 480), mount=Mount(0.1, 0.02, 0.3), h_m=2.5)
SIGMA_PX, SIGMA_TH = 0.2, np.radians(0.3)
GATE = chi2.ppf(1 - 1e-5, 3)


def _spd(rng, n, scale):
    A = rng.normal(0, 1, (n, n))
    return scale * (A @ A.T + 0.1 * np.eye(n))


def _frame(rng, n_det, n_lm):
    """A pose with covariance, detections (robot frame) and crosses near their world points."""
    pose = np.r_[rng.uniform(-5, 5, 2), rng.uniform(-np.pi, np.pi)]
    P = _spd(rng, 3, 1e-5)
    p = rng.uniform(-1.5, 1.5, (n_det, 2))  # (A, 2)
    cov = np.array([_spd(rng, 2, 1e-7) for _ in range(n_det)])  # (A, 2, 2)
    phi = rng.uniform(0, QUARTER, n_det)
    var_phi = rng.uniform(0.5, 2.0, n_det) * np.radians(0.3) ** 2 + _ANGLE_FLOOR2
    w = se2.transform_points(pose, p)
    src = rng.integers(0, n_det, n_lm)  # crosses near detections, some a few sigmas away
    lms = np.c_[w[src] + rng.normal(0, 1e-3, (n_lm, 2)) * rng.choice([1, 3, 30], (n_lm, 1)),
                (phi[src] + pose[2] + rng.normal(0, 3e-3, n_lm)) % QUARTER]  # (B, 3)
    var_m = (0.002 + 0.003 * rng.uniform(0, 30, n_lm)) ** 2
    return pose, P, p, cov, phi, var_phi, lms, var_m


# ------------------------------------------------------------------------------ numpy forms
def gate_numpy(pose, P, p, cov, phi, var_phi, lms, var_m, gate):
    """m2 (A, B) by cross_residual and np.linalg.solve; greedy one-to-one matches (A,)."""
    na, nm = len(p), len(lms)
    a_of, m_of = np.repeat(np.arange(na), nm), np.tile(np.arange(nm), na)
    r, J, _ = cross_residual(pose, lms[m_of], p[a_of], phi[a_of], marker_jacobian=False)
    S = J @ P @ np.swapaxes(J, 1, 2)
    S[:, :2, :2] += cov[a_of]
    S[:, 0, 0] += var_m[m_of]
    S[:, 1, 1] += var_m[m_of]
    S[:, 2, 2] += var_phi[a_of] + var_m[m_of]
    m2 = np.einsum("ni,ni->n", r, np.linalg.solve(S, r[..., None])[..., 0]).reshape(na, nm)
    out = np.full(na, -1)
    used_a, used_m = set(), set()
    for flat in np.argsort(m2, axis=None, kind="stable"):
        a, m = divmod(int(flat), nm)
        if m2[a, m] > gate:
            break
        if a not in used_a and m not in used_m:
            used_a.add(a)
            used_m.add(m)
            out[a] = m
    return m2, out


def update_numpy(pose0, P0, lms, p, cov, phi, var_phi, var_m, iterations=3):
    """Gauss-Newton on the prior plus the planar residuals, by cross_residual."""
    info0 = np.linalg.inv(P0)
    W = np.zeros((len(p), 3, 3))
    W[:, :2, :2] = np.linalg.inv(cov + var_m[:, None, None] * np.eye(2))
    W[:, 2, 2] = 1.0 / (var_phi + var_m)
    pose = pose0.copy()
    for _ in range(iterations):
        r, J, _ = cross_residual(pose, lms, p, phi, marker_jacobian=False)
        JtW = np.swapaxes(J, 1, 2) @ W
        H = info0 + (JtW @ J).sum(0)
        dp = pose - pose0
        dp[2] = (dp[2] + np.pi) % (2 * np.pi) - np.pi
        H_inv = np.linalg.inv(H)
        pose = pose - H_inv @ (info0 @ dp + (JtW @ r[:, :, None]).sum(0)[:, 0])
        pose[2] = (pose[2] + np.pi) % (2 * np.pi) - np.pi
    return pose, H_inv


def robust_update_numpy(pose, P, p, cov, phi, var_phi, matched, lms, var_m, n_obs, gate):
    """Update on the mature matches (>= 3 detections; else all), drop the worst while any
    match's diagonal whitened residual fails the gate."""
    matched = matched.copy()
    for _ in range(len(matched)):
        good = np.flatnonzero(matched >= 0)
        if len(good) == 0:
            return pose, P, matched
        mature = good[n_obs[matched[good]] >= 3]
        use = mature if len(mature) else good
        j = matched[use]
        new_pose, new_P = update_numpy(pose, P, lms[j], p[use], cov[use], phi[use], var_phi[use],
                                       var_m[j])
        jg = matched[good]
        r, _, _ = cross_residual(new_pose, lms[jg], p[good], phi[good], marker_jacobian=False)
        var = np.c_[cov[good, 0, 0] + var_m[jg], cov[good, 1, 1] + var_m[jg],
                    var_phi[good] + var_m[jg]]
        m2 = np.sum(r * r / var, 1)
        if m2.max() <= gate:
            return new_pose, new_P, matched
        matched[good[np.argmax(m2)]] = -1
    return pose, P, matched


# ------------------------------------------------------------------------------ kernels
def test_prediction_is_ceilnavs():
    rng = np.random.default_rng(0)
    noise = OdometryNoise()
    for _ in range(50):
        pose = np.r_[rng.normal(0, 3, 2), rng.uniform(-np.pi, np.pi)]
        P = _spd(rng, 3, 1e-4)
        delta = np.r_[rng.normal(0, 0.1, 2), rng.normal(0, 0.2)]
        Q = noise.covariance(delta)
        want_pose, want_P = predict(pose, P, delta, Q)
        got_pose, got_P = pose.copy(), P.copy()
        fk.predict(got_pose, got_P, delta, Q)
        np.testing.assert_allclose(got_pose, want_pose, rtol=0, atol=1e-12)
        np.testing.assert_allclose(got_P, want_P, rtol=1e-12, atol=1e-18)


def test_cross_factor_is_cross_residual():
    rng = np.random.default_rng(1)
    pose, _, p, _, phi, _, lms, _ = _frame(rng, 40, 40)
    r, J, _ = cross_residual(pose, lms, p, phi, marker_jacobian=False)
    c, s = np.cos(pose[2]), np.sin(pose[2])
    out = np.empty(5)
    for n in range(len(p)):
        fk.cross_factor(*pose, c, s, *lms[n], *p[n], phi[n], out)
        np.testing.assert_allclose(out[:3], r[n], rtol=0, atol=1e-12)
        hx, hy = out[3], out[4]  # the pose Jacobian the kernels use
        np.testing.assert_allclose([[-c, -s, hy], [s, -c, -hx], [0, 0, -1]], J[n],
                                   rtol=0, atol=1e-12)


@pytest.mark.parametrize("n_det,n_lm", [(1, 1), (3, 5), (6, 12), (8, 3)])
def test_gate_is_the_numpy_gate(n_det, n_lm):
    rng = np.random.default_rng(10 * n_det + n_lm)
    n_matched = 0
    for _ in range(30):
        pose, P, p, cov, phi, var_phi, lms, var_m = _frame(rng, n_det, n_lm)
        want_m2, want = gate_numpy(pose, P, p, cov, phi, var_phi, lms, var_m, GATE)
        ids = np.arange(n_lm) + 7  # store ids are not 0..B-1
        xy, th = np.zeros((n_lm + 7, 2)), np.zeros(n_lm + 7)
        xy[ids], th[ids] = lms[:, :2], lms[:, 2]
        m2 = fk.innovation_m2(pose, P, p, cov, phi, var_phi, ids, var_m, xy, th)
        np.testing.assert_allclose(m2, want_m2, rtol=1e-9, atol=1e-12)
        got = np.empty(n_det, np.int64)
        fk.greedy_matches(m2, ids, GATE, got)
        assert got.tolist() == np.where(want >= 0, want + 7, -1).tolist()
        n_matched += int((got >= 0).sum())
    assert n_matched > 0  # the gate was exercised both ways


@pytest.mark.parametrize("n_det", [1, 2, 5])
def test_pose_update_is_the_numpy_update(n_det):
    rng = np.random.default_rng(n_det)
    for _ in range(20):
        pose, P, p, cov, phi, var_phi, lms, var_m = _frame(rng, n_det, n_det)
        want_pose, want_P = update_numpy(pose, P, lms, p, cov, phi, var_phi, var_m)
        got_pose, got_P = np.empty(3), np.empty((3, 3))
        fk.pose_update(pose, P, lms, p, cov, phi, var_phi, var_m, 3, got_pose, got_P)
        np.testing.assert_allclose(got_pose, want_pose, rtol=0, atol=1e-12)
        np.testing.assert_allclose(got_P, want_P, rtol=1e-9, atol=1e-20)


def test_robust_update_is_the_numpy_one():
    rng = np.random.default_rng(3)
    dropped = 0
    for trial in range(60):
        n_det = 1 + trial % 6
        pose, P, p, cov, phi, var_phi, lms, var_m = _frame(rng, n_det, n_det)
        lms[:, :2] = se2.transform_points(pose, p) + rng.normal(0, 2e-4, (n_det, 2))
        lms[:, 2] = (phi + pose[2]) % QUARTER
        bad = rng.random(n_det) < 0.3  # a few matches far off: they must be dropped
        lms[bad, :2] += rng.normal(0, 0.05, (bad.sum(), 2))
        matched = np.where(rng.random(n_det) < 0.8, np.arange(n_det), -1)
        n_obs = rng.integers(1, 6, n_det)
        odometer = 50.0
        seen = odometer - rng.uniform(0, 20, n_det)  # the store's: last seen, driven since
        var_m = (0.002 + 0.003 * (odometer - seen)) ** 2
        want_pose, want_P, want = robust_update_numpy(pose, P, p, cov, phi, var_phi, matched,
                                                      lms, var_m, n_obs, GATE)
        got_pose, got_P, got = pose.copy(), P.copy(), matched.copy()
        fk.robust_update(got_pose, got_P, p, cov, phi, var_phi, got, lms[:, :2].copy(),
                         lms[:, 2].copy(), n_obs, seen, odometer, 0.002, 0.003, GATE, 3)
        assert got.tolist() == want.tolist()
        np.testing.assert_allclose(got_pose, want_pose, rtol=0, atol=1e-12)
        np.testing.assert_allclose(got_P, want_P, rtol=1e-9, atol=1e-20)
        dropped += int(((matched >= 0) & (got < 0)).sum())
    assert dropped > 0


def test_pair_test_never_rejects_a_frame_the_localizer_has_candidates_for():
    """``pair_match_possible`` is False exactly when the localizer's pair step finds nothing
    (frames of at most 6 detections: the localizer tries all their pairs)."""
    rng = np.random.default_rng(4)
    xyt = jittered_grid(rng, 8, 6, 1.2, 0.2)
    diameter = footprint_diameter(CAM, CAM.h_m)
    glc = GlobalLocalizationConfig(max_hypotheses=4, max_pair_dist=diameter)
    poses = np.c_[rng.uniform(1, 8, 80), rng.uniform(1, 6, 80), rng.uniform(-np.pi, np.pi, 80)]
    det = simulate_detections(CAM, poses, xyt, rng, sigma_px=SIGMA_PX, sigma_theta=SIGMA_TH,
                              false_rate=0.5)
    outcomes = []
    for f in range(len(poses)):
        rows = np.flatnonzero(det.frame == f)[:6]
        if len(rows) < 2:
            continue
        sig_px = rng.uniform(0.15, 0.4, len(rows))  # per-detection sigmas: the median is used
        rays = CAM.unproject(det.uv[rows], det.theta[rows])
        obs = planar_obs(CAM, rays, sig_px, SIGMA_TH)
        for kind in range(3):
            sub = xyt[np.hypot(*(xyt[:, :2] - poses[f, :2]).T) < 3.5].copy()
            if kind == 1:  # the crosses of a neighbouring lane: same layout, others' angles
                sub[:, 2] = rng.uniform(0, QUARTER, len(sub))
            if kind == 2:  # a jittered copy: lengths off by centimetres
                sub[:, :2] += rng.normal(0, 0.03, (len(sub), 2))
            if len(sub) < 2:
                continue
            gl = GlobalLocalizer(sub, CAM, config=glc)
            s_px = float(np.median(sig_px))
            obs_loc = [planar_obs(CAM, rays, s_px, SIGMA_TH, d) for d in gl.level_depth]
            has = len(gl._pair_candidates(obs_loc)[0]) > 0
            scale = (s_px / sig_px)[:, None, None] ** 2
            args = (obs.p, obs.cov_p * scale, np.full(len(rows), SIGMA_TH ** 2), obs.phi, sub,
                    diameter, glc.n_sigma, glc.map_sigma_xy ** 2, glc.map_sigma_theta ** 2)
            assert fk.pair_match_possible(*args, PAIR_SLACK) or not has
            assert fk.pair_match_possible(*args, 0.0) == has
            outcomes.append(has)
    assert 0 < sum(outcomes) < len(outcomes)  # both answers were tested


def test_odometry_steps_are_the_per_frame_model():
    rng = np.random.default_rng(5)
    odo = np.cumsum(np.c_[rng.normal(0.05, 0.01, (30, 2)), rng.normal(0, 0.05, 30)], 0)
    noise = OdometryNoise()
    deltas, Q, odometer = _odometry_steps(odo, noise, 4.0)
    dist = 0.0
    for f in range(1, len(odo)):
        d = se2.between(odo[f - 1], odo[f])
        np.testing.assert_allclose(deltas[f], d, atol=1e-12)
        np.testing.assert_allclose(Q[f], 4.0 * noise.covariance(d), rtol=1e-12)
        dist += np.hypot(d[0], d[1])
        assert odometer[f] == pytest.approx(dist, abs=1e-12)


# ------------------------------------------------------------------------------ the whole
def test_associations_round_a_loop_match_the_truth():
    """A loop round a building, back over its start with heading drift, 10 % false detections:
    loop closures happen, every cross of the map with 3 or more detections is one true cross, and
    nearly every true detection is associated with its cross."""
    # 48 m round: the start is old (recent_m 40 m)
    xyt, truth, odo, det, noise = loop_drive(2, bias_deg_per_m=0.15)
    order = np.argsort(det.frame, kind="stable")
    bounds = np.searchsorted(det.frame[order], np.arange(len(odo) + 1))
    frame_rows = [order[bounds[i]:bounds[i + 1]] for i in range(len(odo))]
    k = len(det.theta)
    fe = associate(CAM, frame_rows, det.uv, det.theta, np.full(k, SIGMA_PX), np.full(k, SIGMA_TH),
                   odo, noise, options=FrontendOptions())
    assert fe.n_loop_closures >= 1
    assert fe.poses.shape == (len(odo), 3) and fe.assoc.min() >= 0  # every detection placed
    counts = np.bincount(fe.assoc, minlength=len(fe.landmarks))
    true_det = det.landmark >= 0
    for j in np.flatnonzero(counts >= 3):
        labels = np.unique(det.landmark[(fe.assoc == j) & true_det])
        assert len(labels) <= 1, f"front-end cross {j} mixes true crosses {labels}"
    in_big = counts[fe.assoc] >= 3
    assert in_big[true_det].mean() > 0.97
    assert in_big[~true_det].mean() < 0.05  # false detections do not repeat
