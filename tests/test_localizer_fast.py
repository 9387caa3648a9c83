"""The localizer's per-frame shortcuts against the general forms they replace.

The tracking step caches candidate crosses per hypothesis, computes the frame's observations once
and writes the 3x3 EKF algebra out in Python floats. Here each is checked against the plain form:
the k-d tree, ceilnav.observations.planar_obs, ceilnav.factors.cross_residual and a stacked numpy
EKF update (iterations and the innovation likelihood included), with and without map
covariances, on a map with two ceiling heights.
"""

import numpy as np
import pytest

from ceilnav.angles import wrap_pi
from ceilnav.camera import Camera, Mount
from ceilnav.factors import cross_residual
from ceilnav.localizer import Localizer, LocalizerConfig, Track
from ceilnav.observations import planar_obs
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
            level = type("L", (), {"p": p, "p_max": float(np.hypot(*p.T).max())})()
            got = loc._nearest(tr, lv, level, rot_t, (pose[0], pose[1]))
            _, jj = loc.level_trees[lv].query(p @ rot_t + pose[:2])
            assert got == loc.level_members[lv][jj].tolist()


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
    for _ in range(cfg.iterations - 1):
        eps = abs(step[2]) * (np.hypot(step[0], step[1]) + 0.5 * h_max * abs(step[2]))
        if eps < cfg.relinearise_tol * np.sqrt(np.diag(np.linalg.inv(H))[:2].min()):
            break
        r, J, _ = cross_residual(x, loc.xyt[best["j"]], best["p"], best["phi"])
        J_st, r_st = J.reshape(-1, 3), r.reshape(-1)
        H = P0_inv + J_st.T @ W_st @ J_st
        dx0 = x - pose
        dx0[2] = wrap_pi(dx0[2])
        step = np.linalg.solve(H, P0_inv @ dx0 + J_st.T @ W_st @ r_st)
        x = x - step
    x[2] = wrap_pi(x[2])
    return x, np.linalg.inv(H), d_log_w


@pytest.mark.parametrize("map_cov", [False, True])
@pytest.mark.parametrize("iterations", [1, 2])
def test_update_is_the_plain_stacked_ekf(map_cov, iterations):
    rng = np.random.default_rng(7 + iterations + 2 * map_cov)
    xyt, z = _map(rng, True)
    mc = None
    if map_cov:
        A = rng.normal(0, 1e-3, (len(xyt), 3, 3))
        mc = A @ np.swapaxes(A, 1, 2)
    cfg = LocalizerConfig(sigma_px=SIG_PX, sigma_theta=SIG_TH, iterations=iterations)
    cam_z = Camera(CAM.lensmodel, CAM.intrinsics, CAM.image_size, mirrored=True,
                   mount=Mount(0.1, 0.02, 0.3, z=0.2), tilt=(0.01, -0.02), h_m=2.5)
    loc = Localizer(xyt, cam_z, map_z=z, map_cov=mc, config=cfg)
    checked = 0
    for trial in range(16):
        truth = np.r_[rng.uniform(3, 8, 2), rng.uniform(-np.pi, np.pi)]
        det = simulate_detections(cam_z, truth[None], xyt, rng, map_z=z, sigma_px=SIG_PX,
                                  sigma_theta=SIG_TH)
        if len(det.uv) < 2:
            continue
        uv, th = det.uv[:6], det.theta[:6]
        # a predicted pose off by millimetres to centimetres (iterations > 1 then relinearise)
        pose = truth + np.r_[rng.normal(0, 0.002 * (1 + trial % 3), 2), rng.normal(0, 0.002)]
        cov = np.diag([1e-4, 2e-4, 1e-4]) + 1e-6
        rivals = trial % 2 == 1
        tracks = [Track(pose.copy(), cov.copy())]
        if rivals:
            tracks.append(Track(pose + 0.3, cov.copy()))
        loc.tracks = tracks
        rays = cam_z.unproject(uv, th)
        n_matched, k, _ = loc._update(tracks[0], loc._frame(rays, SIG_PX))
        ref = _reference_update(loc, pose, cov, uv, th, cfg, rivals)
        if ref is None:
            continue
        assert n_matched == k == len(uv)
        assert np.allclose(tracks[0].pose, ref[0], rtol=0, atol=1e-12)
        assert np.allclose(tracks[0].cov, ref[1], rtol=1e-9, atol=1e-20)
        assert abs(tracks[0].log_w - ref[2]) < 1e-6 * max(1.0, abs(ref[2]))
        checked += 1
    assert checked >= 8
