"""Global localization (a kidnapped robot) on random maps, and honesty on symmetric ones."""

import numpy as np
import pytest

from ceilnav.model.angles import wrap_pi
from ceilnav.model.camera import Camera, CeilingRays, Mount
from ceilnav.localize.global_localization import GlobalLocalizer
from ceilnav.localize.pair_index import PairIndex
from ceilnav.sim.detections import simulate_detections
from ceilnav.sim.world import jittered_grid, map_for_area

CAM = Camera("LENSMODEL_OPENCV5", [600.0, 600.0, 320.0, 240.0, -0.2, 0.05, 0.0, 0.0, 0.0],
             (640, 480), mount=Mount(0.1, 0.0, 0.3), h_m=2.5)
SIGMA_PX, SIGMA_TH = 0.3, np.radians(0.3)


def kidnapped_views(rng, xyt, n_views, n_det=3):
    """(true pose, rays of n_det detections) for random poses with at least n_det crosses in view."""
    out = []
    while len(out) < n_views:
        j = rng.integers(len(xyt))
        pose = np.r_[xyt[j, :2] + rng.uniform(-0.5, 0.5, 2), rng.uniform(-np.pi, np.pi)]
        det = simulate_detections(CAM, pose[None], xyt, rng, sigma_px=SIGMA_PX,
                                  sigma_theta=SIGMA_TH)
        if len(det.uv) >= n_det:
            sel = rng.choice(len(det.uv), n_det, replace=False)
            out.append((pose, CAM.unproject(det.uv[sel], det.theta[sel])))
    return out


@pytest.mark.parametrize("n_map", [1000, pytest.param(10000, marks=pytest.mark.slow)])
def test_finds_the_true_pose_from_three_detections(n_map):
    rng = np.random.default_rng(n_map)
    xyt = map_for_area(rng, n_map, density=0.8)
    gl = GlobalLocalizer(xyt, CAM)
    for pose, rays in kidnapped_views(rng, xyt, 25):
        res = gl.localize(rays, SIGMA_PX, SIGMA_TH)
        assert res.status == "ok", res.reason
        assert np.hypot(*(res.best.pose[:2] - pose[:2])) < 0.005
        assert abs(wrap_pi(res.best.pose[2] - pose[2])) < np.radians(0.3)
        assert res.best.n_inliers == 3
        assert res.probabilities[0] > 0.99


def test_a_symmetric_map_is_ambiguous_not_a_guess():
    # a perfect grid of crosses that all point the same way: every grid cell looks the same
    rng = np.random.default_rng(2)
    xyt = jittered_grid(rng, 20, 20, 1.0, jitter=0.0, random_theta=False)
    gl = GlobalLocalizer(xyt, CAM)
    for pose, rays in kidnapped_views(rng, xyt, 10):
        res = gl.localize(rays, SIGMA_PX, SIGMA_TH)
        assert res.status == "ambiguous"
        assert len(res.hypotheses) > 1
        # the rivals all explain every detection equally well, and each differs from the truth
        # by a symmetry of the grid: a quarter turn and a whole number of cells
        assert res.hypotheses[0].n_inliers == res.hypotheses[1].n_inliers == 3
        assert res.probabilities[0] < 0.99
        for h in res.hypotheses:
            turn = wrap_pi(h.pose[2] - pose[2])
            k = np.round(turn / (np.pi / 2))
            assert abs(turn - k * np.pi / 2) < np.radians(0.3)
            c, s = np.cos(k * np.pi / 2), np.sin(k * np.pi / 2)
            t = h.pose[:2] - np.array([[c, -s], [s, c]]) @ pose[:2]  # must be a lattice vector
            assert np.abs(t - np.round(t)).max() < 0.005


def test_false_detections_do_not_win():
    rng = np.random.default_rng(3)
    xyt = map_for_area(rng, 2000, density=0.8)
    gl = GlobalLocalizer(xyt, CAM)
    for pose, rays in kidnapped_views(rng, xyt, 15, n_det=3):
        # two false detections anywhere in the image
        q = rng.uniform([40, 40], [600, 440], (2, 2))
        fake = CAM.unproject(q, rng.uniform(0, np.pi / 2, 2))
        both = CeilingRays(np.r_[rays.a, fake.a], np.r_[rays.phi, fake.phi],
                           np.r_[rays.da_dq, fake.da_dq])
        res = gl.localize(both, SIGMA_PX, SIGMA_TH)
        assert res.status == "ok"
        assert np.hypot(*(res.best.pose[:2] - pose[:2])) < 0.005
        assert res.best.n_inliers == 3


def test_one_cross_in_a_small_map_gives_all_quarter_turn_hypotheses():
    xyt = np.array([[0.0, 0.0, 0.2], [3.0, 0.0, 0.7]])
    gl = GlobalLocalizer(xyt, CAM)
    pose = np.array([0.1, 0.2, 0.5])
    q, th = CAM.project(pose[None], xyt[:1])
    res = gl.localize(CAM.unproject(q, th), SIGMA_PX, SIGMA_TH)
    assert res.status == "ambiguous" and len(res.hypotheses) == 8
    assert any(np.allclose(h.pose, pose, atol=1e-6) for h in res.hypotheses)


def test_one_cross_in_a_large_map_is_lost_with_a_reason():
    rng = np.random.default_rng(4)
    xyt = map_for_area(rng, 500)
    gl = GlobalLocalizer(xyt, CAM)
    q, th = CAM.project(np.r_[xyt[0, :2], 0.0][None], xyt[:1])
    res = gl.localize(CAM.unproject(q, th), SIGMA_PX, SIGMA_TH)
    assert res.status == "lost" and "one cross" in res.reason


def test_pair_index_matches_brute_force():
    rng = np.random.default_rng(5)
    xyt = map_for_area(rng, 300, density=1.0)
    idx = PairIndex(xyt, max_dist=2.0)
    diff = xyt[None, :, :2] - xyt[:, None, :2]
    dist = np.hypot(diff[..., 0], diff[..., 1])  # (i, j)
    rel = xyt[None, :, 2] - xyt[:, None, 2]
    close = np.argwhere((dist > 0) & (dist <= 2.0))
    found = 0
    for _ in range(50):  # near a real pair's key, so that most queries hit something
        i, j = close[rng.integers(len(close))]
        d = dist[i, j] + rng.uniform(-0.04, 0.04)
        dth = (rel[i, j] + rng.uniform(-0.03, 0.03)) % (np.pi / 2)
        got = {tuple(p) for p in idx.query(d, dth, 0.05, np.radians(2))}
        a = (rel - dth + np.pi / 4) % (np.pi / 2) - np.pi / 4
        ok = (dist > 0) & (dist <= 2.0) & (np.abs(dist - d) <= 0.05) & (np.abs(a) <= np.radians(2))
        want = {tuple(p) for p in np.argwhere(ok)}
        assert got == want
        found += len(want) > 0
    assert found > 25


def test_a_pair_of_false_detections_is_no_better_than_chance():
    """Among many false detections a hypothesis that explains two of them (a chance match of a
    map pair) is 'lost' ("no better than chance"), never 'ok' at a wrong pose; two true
    detections alone, or three true among the false ones, are accepted."""
    rng = np.random.default_rng(8)
    xyt = jittered_grid(rng, 10, 8, 1.2, 0.2)
    gl = GlobalLocalizer(xyt, CAM)
    n_wrong_ok = n_rejected = 0
    for pose, rays in kidnapped_views(rng, xyt, 40, n_det=2):
        alone = gl.localize(rays, SIGMA_PX, SIGMA_TH)
        assert alone.status != "lost" and alone.chance < 1e-3  # 'ambiguous': a rival pair
        assert any(np.hypot(*(h.pose[:2] - pose[:2])) < 0.005 for h in alone.hypotheses)
        fake = CAM.unproject(rng.uniform([30, 30], [610, 450], (25, 2)),
                             rng.uniform(0, np.pi / 2, 25))
        res = gl.localize(CeilingRays(fake.a, fake.phi, fake.da_dq), SIGMA_PX, SIGMA_TH)
        if res.hypotheses:  # only false detections: whatever matched is chance
            n_rejected += res.status == "lost" and "chance" in res.reason
            n_wrong_ok += res.status == "ok"
    assert n_wrong_ok == 0 and n_rejected >= 2
    n_ok = 0
    for pose, rays in kidnapped_views(rng, xyt, 6, n_det=3):
        fake = CAM.unproject(rng.uniform([30, 30], [610, 450], (10, 2)),
                             rng.uniform(0, np.pi / 2, 10))
        both = CeilingRays(np.r_[rays.a, fake.a], np.r_[rays.phi, fake.phi],
                           np.r_[rays.da_dq, fake.da_dq])
        res = gl.localize(both, SIGMA_PX, SIGMA_TH)
        right = res.best is not None and np.hypot(*(res.best.pose[:2] - pose[:2])) < 0.005
        assert res.status != "ok" or right
        assert not (right and "chance" in res.reason)  # a true triple is never called chance
        n_ok += res.status == "ok"
    assert n_ok == 6


def test_three_true_crosses_among_many_false_ones_are_found():
    """3 true detections among 25 false ones: the 20 longest pairs usually all hold a false one
    (then the others are tried); the robot is placed every time, and 25 false detections alone
    never give 'ok'."""
    rng = np.random.default_rng(11)
    xyt = jittered_grid(rng, 10, 8, 1.2, 0.2)
    gl = GlobalLocalizer(xyt, CAM)
    for pose, rays in kidnapped_views(rng, xyt, 12, n_det=3):
        fake = CAM.unproject(rng.uniform([30, 30], [610, 450], (25, 2)),
                             rng.uniform(0, np.pi / 2, 25))
        for n_true in (3, 0):
            both = CeilingRays(np.r_[rays.a[:n_true], fake.a], np.r_[rays.phi[:n_true], fake.phi],
                               np.r_[rays.da_dq[:n_true], fake.da_dq])
            res = gl.localize(both, SIGMA_PX, SIGMA_TH)
            if n_true == 0:
                assert res.status != "ok", res.best.pose
                continue
            assert res.status == "ok", res.reason
            assert np.hypot(*(res.best.pose[:2] - pose[:2])) < 0.005
            assert abs(wrap_pi(res.best.pose[2] - pose[2])) < np.radians(0.3)
            assert res.best.n_inliers == 3
            assert set(np.flatnonzero(res.best.assignment >= 0)) == {0, 1, 2}
