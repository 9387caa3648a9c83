"""The localizer's per-frame shortcuts against the general forms they replace.

The tracking step caches candidate crosses per hypothesis, computes the frame's observations once
and runs the per-detection 3x3 algebra as compiled kernels (ceilnav.localize._kernels). Here each is
checked against the plain form: the k-d tree, ceilnav.model.observations.planar_obs,
ceilnav.model.factors.cross_residual with the innovation in numpy, and a stacked numpy EKF update
(iterations and the innovation likelihood included), with and without map covariances, on maps
with one and two ceiling heights, with no, one and many detections and several hypotheses.
(The arm-angle kernel is checked in tests/test_model.py.)
"""

import numpy as np
import pytest

from ceilnav.localize import _kernels
from ceilnav.model.angles import quarter_diff, wrap_pi
from ceilnav.model.camera import Camera, Mount
from ceilnav.model.factors import cross_residual
from ceilnav.localize.localizer import Localizer, LocalizerConfig, Track
from ceilnav.model.observations import planar_obs
from ceilnav.sim.detections import simulate_detections
from ceilnav.sim.world import jittered_grid

CAM = Camera("LENSMODEL_OPENCV5", [600.0, 600.0, 320.0, 240.0, -0.2, 0.05, 0.001, 0.0, 0.0],
             (640, 480), mount=Mount(0.1, 0.02, 0.3), tilt=(0.01, -0.02), mirrored=True,
             h_m=2.5)
SIG_PX, SIG_TH = 0.3, np.radians(0.3)


def _map(rng, two_levels):
    xyt = jittered_grid(rng, 12, 10, 1.0, 0.2)
    z = np.where(rng.random(len(xyt)) < 0.3, 2.9, 2.7) if two_levels else None
    return xyt, z


def test_cached_nearest_cross_is_the_k_d_trees():
    rng = np.random.default_rng(1)
    xyt, z = _map(rng, True)
    cam = Camera(CAM.lensmodel, CAM.intrinsics, CAM.image_size, mount=Mount(0.1, 0.02, 0.3, z=0.2),
                 h_m=2.5)
    loc = Localizer(xyt, cam, map_z=z)
    tr = Track(np.zeros(3), np.eye(3))
    pose = np.array([5.0, 4.0, 0.3])
    for step in range(60):  # a drive, so the cache is reused, moved and rebuilt
        pose = pose + np.r_[rng.normal(0, 0.15, 2), rng.normal(0, 0.1)]
        c, s = np.cos(pose[2]), np.sin(pose[2])
        rot_t = np.array([[c, s], [-s, c]])
        p = rng.uniform(-2.5, 2.5, (7, 2)) * (3.0 if step % 10 == 0 else 1.0)  # some far away
        for lv in range(len(loc.level_trees)):
            got = loc._nearest(tr, lv, p, float(np.hypot(*p.T).max()), rot_t, (pose[0], pose[1]))
            _, jj = loc.level_trees[lv].query(p @ rot_t + pose[:2])
            assert got.tolist() == loc.level_members[lv][jj].tolist()


def _localizer(rng, two_levels=True, map_cov=False, cfg=LocalizerConfig()):
    xyt, z = _map(rng, two_levels)
    mc = None
    if map_cov:
        A = rng.normal(0, 1e-3, (len(xyt), 3, 3))
        mc = A @ np.swapaxes(A, 1, 2)
    cam = Camera(CAM.lensmodel, CAM.intrinsics, CAM.image_size, mirrored=True,
                 mount=Mount(0.1, 0.02, 0.3, z=0.2), tilt=(0.01, -0.02), h_m=2.5)
    return Localizer(xyt, cam, map_z=z, map_cov=mc, config=cfg), z


def _detections(loc, z, truth, rng, n):
    """Up to n simulated detections from truth, plus two false ones and a repeated one."""
    det = simulate_detections(loc.camera, truth[None], loc.xyt, rng, map_z=z, sigma_px=SIG_PX,
                              sigma_theta=SIG_TH)
    uv, th = det.uv[:n], det.theta[:n]
    if n > 2:  # clutter: two random detections and one seen twice (one detection per cross)
        uv = np.r_[uv, rng.uniform([0, 0], [639, 479], (2, 2)), uv[:1] + 0.5]
        th = np.r_[th, rng.uniform(0, np.pi / 2, 2), th[:1]]
    return uv, th


def _six(M):
    """(N, 6) the entries (00, 01, 02, 11, 12, 22) of symmetric (N, 3, 3) matrices."""
    return M[:, [0, 0, 0, 1, 1, 2], [0, 1, 2, 1, 2, 2]]


@pytest.mark.parametrize("two_levels", [False, True])
@pytest.mark.parametrize("n", [0, 1, 9])
def test_frame_observations_are_planar_obs(two_levels, n):
    rng = np.random.default_rng(3 + n + 10 * two_levels)
    loc, _ = _localizer(rng, two_levels)
    uv = rng.uniform([0, 0], [639, 479], (n, 2))
    rays = loc.camera.unproject(uv, rng.uniform(0, np.pi / 2, n))
    for sig in (0.3, rng.uniform(0.1, 1.0, n)):
        frame = loc._frame(rays, sig)
        assert frame.p.shape == (len(loc.level_depth), n, 2)
        for lv, d in enumerate(loc.level_depth):
            obs = planar_obs(loc.camera, rays, sig, loc.config.sigma_theta, d)
            R = np.zeros((n, 3, 3))
            R[:, :2, :2], R[:, 2, 2] = obs.cov_p, obs.sigma_phi ** 2
            assert np.allclose(frame.p[lv], obs.p, rtol=0, atol=1e-12)
            assert np.allclose(frame.p_max[lv], np.hypot(*obs.p.T).max(initial=0.0), atol=1e-12)
            assert np.allclose(frame.R[lv], _six(R), rtol=1e-12, atol=0)
            W = np.linalg.inv(R) if n else R
            assert np.allclose(frame.W[lv], _six(W), rtol=1e-12,
                               atol=1e-12 * np.abs(W).max(initial=0.0))
            assert np.allclose(frame.det_R[lv], np.linalg.det(R), rtol=1e-12, atol=0)
        assert np.array_equal(frame.phi, obs.phi)


def _reference_association(loc, pose, cov, frame, j):
    """Per detection: cross_residual and r^T (J P J^T + R)^-1 r on every level in numpy, the
    smallest kept, gated, one detection per cross (the best fitting)."""
    k = len(frame.phi)
    m2_all, r_all, R_all = [], [], []
    for lv in range(len(frame.p)):
        p = frame.p[lv]
        r, J, Jm = cross_residual(pose, loc.xyt[j[lv]], p, frame.phi)
        R = np.zeros((k, 3, 3))
        R[:, :2, :2] = frame.R[lv][:, [[0, 1], [1, 3]]]
        R[:, 2, 2] = frame.R[lv][:, 5]
        if loc._has_map_cov:
            R = R + Jm @ loc.map_cov[j[lv]] @ np.swapaxes(Jm, 1, 2)
        S = J @ cov @ np.swapaxes(J, 1, 2) + R
        m2_all.append(np.einsum("ni,ni->n", r, np.linalg.solve(S, r[..., None])[..., 0]))
        r_all.append(r)
        R_all.append(R)
    lv_best = np.argmin(np.array(m2_all), axis=0) if k else np.zeros(0, int)
    n_idx = np.arange(k)
    m2 = np.array(m2_all)[lv_best, n_idx]
    assign = np.where(m2 < loc.gate, j[lv_best, n_idx], -1)
    taken = set()
    for n in sorted(range(k), key=lambda i: m2[i]):
        if assign[n] in taken:
            assign[n] = -1
        elif assign[n] >= 0:
            taken.add(assign[n])
    return assign, m2, np.array(r_all)[lv_best, n_idx], np.array(R_all)[lv_best, n_idx]


@pytest.mark.parametrize("map_cov", [False, True])
@pytest.mark.parametrize("two_levels", [False, True])
@pytest.mark.parametrize("n", [0, 1, 3, 8])
def test_association_is_the_gated_cross_residual(map_cov, two_levels, n):
    rng = np.random.default_rng(11 + n + 3 * two_levels + 7 * map_cov)
    loc, z = _localizer(rng, two_levels, map_cov)
    for trial in range(6):
        truth = np.r_[rng.uniform(3, 8, 2), rng.uniform(-np.pi, np.pi)]
        uv, th = _detections(loc, z, truth, rng, n)
        pose = truth + np.r_[rng.normal(0, 0.003, 2), rng.normal(0, 0.003)]
        A = rng.normal(0, 0.01, (3, 3))
        cov = A @ A.T + np.diag([1e-5, 1e-5, 1e-6])  # full, correlated
        frame = loc._frame(loc.camera.unproject(uv, th), SIG_PX)
        j = loc._candidates(Track(pose, cov), frame)
        assign, m2, lin, R, W, det_R, p = _kernels.associate(
            pose, cov, frame.p, frame.R, frame.W, frame.det_R, frame.phi, j, loc.xyt,
            loc.map_cov, loc._has_map_cov, loc.gate)
        ref_assign, ref_m2, ref_r, ref_R = _reference_association(loc, pose, cov, frame, j)
        assert assign.tolist() == ref_assign.tolist()
        assert np.all(np.abs(m2 - ref_m2) <= 1e-12 * np.maximum(1.0, ref_m2))
        assert np.allclose(lin[:, :2], ref_r[:, :2], rtol=0, atol=1e-12)
        assert np.all(np.abs(quarter_diff(lin[:, 2], ref_r[:, 2])) < 1e-12)
        assert np.allclose(lin[:, 3:] - p, ref_r[:, :2], rtol=0, atol=1e-12)  # h = r + p
        ref_R6 = _six(ref_R)
        assert np.allclose(R, ref_R6, rtol=1e-12, atol=1e-12 * np.abs(ref_R6).max(initial=0.0))
        ref_W = np.linalg.inv(ref_R) if len(ref_R) else ref_R
        ref_W6 = _six(ref_W)
        assert np.allclose(W, ref_W6, rtol=1e-10, atol=1e-12 * np.abs(ref_W6).max(initial=0.0))
        assert np.allclose(det_R, np.linalg.det(ref_R) if len(ref_R) else [], rtol=1e-12)
        if n > 2:  # the repeated detection: at most one of the two keeps the cross
            assert not (assign[0] >= 0 and assign[0] == assign[-1])


def _reference_update(loc, pose, cov, uv, theta, cfg, rivals):
    """The plain numpy EKF: planar_obs, cross_residual, one stacked measurement, np.linalg."""
    rays = loc.camera.unproject(uv, theta)
    best = None
    for lv, d in enumerate(loc.level_depth):
        obs = planar_obs(loc.camera, rays, cfg.sigma_px, cfg.sigma_theta, d)
        c, s = np.cos(pose[2]), np.sin(pose[2])
        _, jj = loc.level_trees[lv].query(obs.p @ np.array([[c, s], [-s, c]]) + pose[:2])
        j = loc.level_members[lv][jj]
        r, J, Jm = cross_residual(pose, loc.xyt[j], obs.p, obs.phi)
        R = np.zeros((len(j), 3, 3))
        R[:, :2, :2], R[:, 2, 2] = obs.cov_p, obs.sigma_phi ** 2
        R = R + Jm @ loc.map_cov[j] @ np.swapaxes(Jm, 1, 2)
        S = J @ cov @ np.swapaxes(J, 1, 2) + R
        m2 = np.einsum("ni,ni->n", r, np.linalg.solve(S, r[..., None])[..., 0])
        cand = dict(m2=m2, j=j, r=r, J=J, R=R, p=obs.p, phi=obs.phi)
        if best is None:
            best = cand
        else:
            better = best["m2"] > m2
            for key in best:
                best[key] = np.where(better.reshape((-1,) + (1,) * (best[key].ndim - 1)),
                                     cand[key], best[key])
    ok = best["m2"] < loc.gate
    if not ok.all() or len(set(best["j"])) < len(ok):
        return None  # the comparison uses frames whose detections all match, once each
    r, J, R = best["r"], best["J"], best["R"]
    n = len(r)
    J_st, r_st = J.reshape(-1, 3), r.reshape(-1)
    R_st = np.zeros((3 * n, 3 * n))
    for i in range(n):
        R_st[3 * i:3 * i + 3, 3 * i:3 * i + 3] = R[i]
    W_st = np.linalg.inv(R_st)
    P0_inv = np.linalg.inv(cov)
    H = P0_inv + J_st.T @ W_st @ J_st
    step = np.linalg.solve(H, J_st.T @ W_st @ r_st)
    d_log_w = 0.0
    if rivals:
        S_st = J_st @ cov @ J_st.T + R_st
        d_log_w = -0.5 * (r_st @ np.linalg.solve(S_st, r_st) + np.linalg.slogdet(S_st)[1])
    x = pose - step
    h_max = np.max(np.hypot(*(r[:, :2] + best["p"]).T))  # |R^T (m - xy)| at the prior
    iterated = False
    for _ in range(cfg.iterations - 1):
        eps = abs(step[2]) * (np.hypot(step[0], step[1]) + 0.5 * h_max * abs(step[2]))
        if eps < cfg.relinearise_tol * np.sqrt(np.diag(np.linalg.inv(H))[:2].min()):
            break
        iterated = True
        r, J, _ = cross_residual(x, loc.xyt[best["j"]], best["p"], best["phi"])
        J_st, r_st = J.reshape(-1, 3), r.reshape(-1)
        H = P0_inv + J_st.T @ W_st @ J_st
        dx0 = x - pose
        dx0[2] = wrap_pi(dx0[2])
        step = np.linalg.solve(H, P0_inv @ dx0 + J_st.T @ W_st @ r_st)
        x = x - step
    x[2] = wrap_pi(x[2])
    return x, np.linalg.inv(H), d_log_w, best["j"], J_st, W_st, iterated


def _reference_map_term(loc, x, j, J_st, W_st):
    """``A^-1 (J^T W M W J) A^-1``, A = J^T W J, M the map's covariance in the residual frame."""
    c, s = np.cos(x[2]), np.sin(x[2])
    Rt = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    M_st = np.zeros_like(W_st)
    for i, jj in enumerate(j):
        M_st[3 * i:3 * i + 3, 3 * i:3 * i + 3] = Rt @ loc.map_cov[jj] @ Rt.T
    Ai = np.linalg.inv(J_st.T @ W_st @ J_st)
    return Ai @ J_st.T @ W_st @ M_st @ W_st @ J_st @ Ai


@pytest.mark.parametrize("map_cov", [False, True])
@pytest.mark.parametrize("iterations", [1, 2])
@pytest.mark.parametrize("two_levels", [False, True])
@pytest.mark.parametrize("n_max", [1, 6])
def test_update_is_the_plain_stacked_ekf(map_cov, iterations, two_levels, n_max):
    """One track or three rivals (two that match, one too far to), one to six detections."""
    rng = np.random.default_rng(7 + iterations + 2 * map_cov + 4 * two_levels + n_max)
    cfg = LocalizerConfig(sigma_px=SIG_PX, sigma_theta=SIG_TH, iterations=iterations)
    loc, z = _localizer(rng, two_levels, map_cov, cfg)
    checked = relinearised = unmatched = 0
    for trial in range(12):
        truth = np.r_[rng.uniform(3, 8, 2), rng.uniform(-np.pi, np.pi)]
        det = simulate_detections(loc.camera, truth[None], loc.xyt, rng, map_z=z,
                                  sigma_px=SIG_PX, sigma_theta=SIG_TH)
        uv, th = det.uv[:n_max], det.theta[:n_max]
        if len(uv) < min(n_max, 2):
            continue
        # a predicted pose off by millimetres to centimetres (iterations > 1 then relinearise)
        pose = truth + np.r_[rng.normal(0, 0.002 * (1 + trial % 3), 2), rng.normal(0, 0.002)]
        cov = np.diag([1e-4, 2e-4, 1e-4]) + 1e-6
        rivals = trial % 2 == 1
        tracks = [Track(pose.copy(), cov.copy())]
        if rivals:
            tracks += [Track(pose + [0.003, -0.002, 0.001], 0.5 * cov), Track(pose + 0.3, cov)]
        loc.tracks = tracks
        frame = loc._frame(loc.camera.unproject(uv, th), SIG_PX)
        for tr in tracks:
            prior_pose, prior_cov = tr.pose.copy(), tr.cov.copy()
            n_matched, k, matched = loc._update(tr, frame)
            assert k == len(uv) and len(matched) == n_matched
            if n_matched == 0:  # nothing to update with
                assert np.array_equal(tr.pose, prior_pose) and np.array_equal(tr.cov, prior_cov)
                assert tr.log_w == -loc._unmatched_penalty * k
                unmatched += 1
                continue
            ref = _reference_update(loc, prior_pose, prior_cov, uv, th, cfg, rivals)
            if ref is None:
                continue
            x, P, d_log_w, j, J_st, W_st, iterated = ref
            assert n_matched == k and matched.tolist() == j.tolist()
            assert np.allclose(tr.pose, x, rtol=0, atol=1e-12)
            assert np.allclose(tr.cov, P, rtol=1e-12, atol=0)
            assert abs(tr.log_w - d_log_w) < 1e-12 * max(1.0, abs(d_log_w))
            if map_cov:
                M = _reference_map_term(loc, x, j, J_st, W_st)
                assert np.allclose(tr.map_term, M, rtol=1e-12, atol=1e-12 * np.abs(M).max())
            checked += 1
            relinearised += iterated
    assert checked >= 6 and unmatched >= 2
    assert relinearised >= 2 or iterations == 1
