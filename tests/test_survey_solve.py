"""survey solve on simulated buildings: detection-level simulation through Camera, against truth.

Gauges: with anchors the map is compared with the truth directly (it is in the anchors' frame).
Without anchors the map is in the frame of the first pose (fixed at its odometry reading, which
the simulator starts at the true first pose); the whole map is then rotated by the first frame's
heading error relative to the crosses (~0.2 degrees: tens of mm across a building), so its shape
is compared after a least-squares rigid alignment, and its gauge is checked on the first pose.
"""

import numpy as np
import pytest
import scipy.sparse as sp
from click.testing import CliRunner
from scipy.spatial import cKDTree

from ceilnav.model import se2
from ceilnav.model.angles import QUARTER, quarter_diff
from ceilnav.model.camera import Camera, Mount
from ceilnav.formats import (Detections, Map, read_map, read_poses, write_calib, write_detections,
                             write_map)
from ceilnav.model.odometry import OdometryNoise
from ceilnav.sim.detections import SimulatedDetections, simulate_detections
from ceilnav.sim.odometry import simulate_odometry
from ceilnav.sim.trajectory import DriveBuilder, lawnmower
from ceilnav.sim.world import jittered_grid
from survey.solve import SurveyOptions, solve_survey
from survey.solve.align import _procrustes, _transform_xyt
from survey.solve.ba import information_matrix
from survey.solve.covariance import (block_marginals, inverse_blocks, landmark_marginals,
                                     landmark_marginals_dense)
from survey.solve.residuals import detection_residuals

CAM = Camera("LENSMODEL_OPENCV5", [600.0, 600.0, 320.0, 240.0, -0.2, 0.05, 0.0, 0.0, 0.0],
             (640, 480), mount=Mount(0.1, 0.02, 0.3), h_m=2.5)
SIGMA_PX, SIGMA_TH = 0.2, np.radians(0.3)
OPTS = SurveyOptions(sigma_px=SIGMA_PX, sigma_theta=SIGMA_TH)
ANCHORS = [0, 8, 54, 62]  # the corners of the 9 x 7 grid


def building(seed, false_rate=0.0, replace_fraction=0.0):
    """A 9 x 7 grid of crosses 1.2 m apart, a lawnmower drive under it, drifting odometry."""
    rng = np.random.default_rng(seed)
    xyt = jittered_grid(rng, 9, 7, 1.2, 0.2, origin=(1.0, 1.0))
    truth = lawnmower((0.5, 0.5), (10.0, 8.0), 1.2, fps=10)
    odo = simulate_odometry(truth, rng, OdometryNoise(), scale_error=0.005)
    det = simulate_detections(CAM, truth, xyt, rng, sigma_px=SIGMA_PX, sigma_theta=SIGMA_TH,
                              false_rate=false_rate)
    if replace_fraction:
        det = replace_with_false(det, rng, replace_fraction)
    return xyt, truth, odo, det


def replace_with_false(det, rng, fraction):
    """Replace a fraction of the true detections by false ones anywhere in the image."""
    uv, th, lab = det.uv.copy(), det.theta.copy(), det.landmark.copy()
    pick = np.flatnonzero(rng.random(len(lab)) < fraction)
    w, h = CAM.image_size
    uv[pick] = rng.uniform([30, 30], [w - 30, h - 30], (len(pick), 2))
    th[pick] = rng.uniform(0, QUARTER, len(pick))
    lab[pick] = -1
    return SimulatedDetections(det.frame, uv, th, lab)


def solve(odo, det, **kw):
    return solve_survey(odo, CAM, det.frame, det.uv, det.theta, options=kw.pop("options", OPTS),
                        **kw)


def match(res, xyt, det, min_obs=3):
    """Truth crosses seen >= min_obs times, their map index, the errors; checks purity."""
    seen = np.bincount(det.landmark[det.landmark >= 0], minlength=len(xyt)) >= min_obs
    m = len(res.landmark_n_obs)
    est = res.map.xyt[:m]
    d, i = cKDTree(est[:, :2]).query(xyt[seen, :2])
    e = est[i] - xyt[seen]
    e[:, 2] = quarter_diff(est[i, 2], xyt[seen, 2])
    return seen, i, d, e


def assert_correct_map(res, xyt, det, max_offset=0.05):
    """Every cross found once, no false ones, every used detection on its own cross."""
    seen, i, d, _ = match(res, xyt, det)
    m = len(res.landmark_n_obs)
    assert m == seen.sum(), f"{m} crosses in the map, {seen.sum()} in the building"
    assert len(np.unique(i)) == m  # one map cross per true cross
    assert d.max() < max_offset
    used = res.assoc >= 0
    assert not np.any(used & (det.landmark < 0)), "a false detection made it into the map"
    for j in range(m):
        assert len(np.unique(det.landmark[res.assoc == j])) == 1, f"cross {j} mixes crosses"


def rms_mm(e):
    return 1e3 * np.sqrt(np.mean(np.sum(e[:, :2] ** 2, 1)))


def rms_deg(e):
    return np.degrees(np.sqrt(np.mean(e[:, 2] ** 2)))


@pytest.fixture(scope="module")
def anchored_runs():
    out = []
    for seed in (0, 1, 2):
        xyt, truth, odo, det = building(seed)
        anchors = Map.from_arrays(xyt[ANCHORS], ids=[f"A{k}" for k in range(len(ANCHORS))])
        out.append((xyt, det, solve(odo, det, anchors=anchors)))
    return out


@pytest.mark.slow
def test_anchored_map_is_accurate_in_the_anchors_frame(anchored_runs):
    for xyt, det, res in anchored_runs:
        assert_correct_map(res, xyt, det)
        seen, i, d, e = match(res, xyt, det)
        assert rms_mm(e) <= 3.0 and rms_deg(e) <= 0.1  # no alignment: the anchors' frame
        assert [res.map.ids[j] for j in i[ANCHORS]] == ["A0", "A1", "A2", "A3"]
        assert res.rms_px < 1.5 * SIGMA_PX * np.sqrt(2)


@pytest.mark.slow
def test_covariances_match_the_errors_over_seeds(anchored_runs):
    nees = []
    for xyt, det, res in anchored_runs:
        seen, i, d, e = match(res, xyt, det)
        C = res.map.cov[i]
        anchored = np.isin(np.arange(len(xyt))[seen], ANCHORS)
        e, C = e[~anchored], C[~anchored]
        nees.append(np.einsum("ni,nij,nj->n", e, np.linalg.inv(C), e))
    nees = np.concatenate(nees)
    assert 1.5 < nees.mean() < 5.0  # 3 for honest covariances


def aligned_errors(res, xyt, det):
    """(errors (n, 3) of the seen crosses after the best rigid placement, the placement T)."""
    seen, i, _, _ = match(res, xyt, det)
    T = _procrustes(res.map.xyt[i, :2], xyt[seen, :2])
    al = _transform_xyt(T, res.map.xyt[i])
    e = al - xyt[seen]
    e[:, 2] = quarter_diff(al[:, 2], xyt[seen, 2])
    return e, T


@pytest.mark.slow
def test_without_anchors_the_gauge_is_the_first_pose():
    xyt, truth, odo, det = building(3)
    res = solve(odo, det)
    assert_correct_map(res, xyt, det)
    np.testing.assert_array_equal(res.poses.xyt[0], odo[0])
    e, T = aligned_errors(res, xyt, det)
    assert rms_mm(e) <= 3.0 and rms_deg(e) <= 0.1
    assert abs(T[2]) < np.radians(0.5)  # the gauge's rotation is small


@pytest.mark.slow
def test_false_detections_do_not_enter_the_map():
    xyt, truth, odo, det = building(4, false_rate=0.05, replace_fraction=0.05)
    assert np.mean(det.landmark < 0) > 0.05
    anchors = Map.from_arrays(xyt[ANCHORS])
    res = solve(odo, det, anchors=anchors)
    assert_correct_map(res, xyt, det)
    seen, i, d, e = match(res, xyt, det)
    assert rms_mm(e) <= 3.0 and rms_deg(e) <= 0.1


def loop_drive(seed, bias_deg_per_m=0.1):
    """One long loop round a 14 x 10 cross building and back over its start, odometry with a
    heading bias (degrees of drift per metre) and doubled noise."""
    rng = np.random.default_rng(seed)
    xyt = jittered_grid(rng, 14, 10, 1.2, 0.2, origin=(0.4, 0.4))
    b = DriveBuilder([1.0, 1.0, 0.0], fps=10)
    for x, y in [(15, 1), (15, 11), (1, 11), (1, 1), (8, 1)]:
        b.drive_to(x, y)
    truth = b.build()
    noise = OdometryNoise(alpha=(0.004, 0.001, 0.0008, 0.0002))
    odo = [truth[0]]
    for d in se2.between(truth[:-1], truth[1:]):
        d = d.copy()
        d[2] += np.radians(bias_deg_per_m) * np.hypot(d[0], d[1])
        odo.append(se2.compose(odo[-1], noise.sample(d, rng) if np.abs(d).max() > 0 else d))
    odo = np.array(odo)
    det = simulate_detections(CAM, truth, xyt, rng, sigma_px=SIGMA_PX, sigma_theta=SIGMA_TH,
                              false_rate=0.1)
    return xyt, truth, odo, det, noise


@pytest.mark.slow
def test_loop_closure_after_heading_drift():
    xyt, truth, odo, det, noise = loop_drive(3)
    back = np.flatnonzero(np.hypot(*(truth[:, :2] - truth[0, :2]).T) < 0.05)[-1]
    drift = np.degrees(np.unwrap(odo[:, 2]) - np.unwrap(truth[:, 2]))[back]
    assert abs(drift) > 3.0  # several degrees of heading drift when the loop closes
    res = solve(odo, det, options=SurveyOptions(sigma_px=SIGMA_PX, sigma_theta=SIGMA_TH,
                                                odometry_noise=noise))
    assert res.n_loop_closures >= 1
    assert_correct_map(res, xyt, det)
    e, T = aligned_errors(res, xyt, det)
    assert rms_mm(e) <= 3.0 and rms_deg(e) <= 0.1


@pytest.mark.slow
def test_extending_an_existing_map():
    xyt, truth, odo, det = building(5)
    old = np.flatnonzero(xyt[:, 0] < 5.5)
    fake = np.array([[6.0, 4.6, 0.3]])  # in view of the drive, but nothing is there
    fake[0, :2] = 0.5 * (xyt[30, :2] + xyt[31, :2])
    exist_xyt = np.vstack([xyt[old], fake])
    cov = np.tile(np.diag([1e-6, 1e-6, 1e-6]), (len(exist_xyt), 1, 1))
    existing = Map.from_arrays(exist_xyt, cov=cov, ids=[f"E{k}" for k in range(len(exist_xyt))])
    res = solve(odo, det, existing=existing)
    fake_id = existing.ids[-1]
    assert res.flags[fake_id] == ["existing", "unseen"]
    assert res.map.extra["flags"] == {fake_id: ["existing", "unseen"]}
    by_id = {lid: k for k, lid in enumerate(res.map.ids)}
    for k, lid in enumerate(existing.ids):  # existing crosses do not move
        np.testing.assert_array_equal(res.map.xyt[by_id[lid]], existing.xyt[k])
    new = [k for k, lid in enumerate(res.map.ids) if res.flags[lid] == ["new"]]
    seen = np.bincount(det.landmark[det.landmark >= 0], minlength=len(xyt)) >= 3
    assert len(new) == np.sum(seen[xyt[:, 0] >= 5.5])
    d, i = cKDTree(xyt[:, :2]).query(res.map.xyt[new, :2])
    assert np.all(xyt[i, 0] >= 5.5)
    assert 1e3 * np.sqrt(np.mean(d ** 2)) <= 3.0  # in the existing map's frame


def test_detection_jacobians_match_finite_differences():
    rng = np.random.default_rng(0)
    poses = np.c_[rng.uniform(-0.3, 0.3, (20, 2)), rng.uniform(-3, 3, 20)]
    lms = np.c_[poses[:, :2] + rng.uniform(-0.6, 0.6, (20, 2)), rng.uniform(0, QUARTER, 20)]
    q, th = CAM.project(poses, lms)
    idx = np.arange(20)
    args = (idx, idx, q + 0.3, th, np.full(20, 0.2), np.full(20, 0.005))
    r, Jp, Jl = detection_residuals(CAM, poses, lms, *args)
    h = 1e-6
    for c in range(3):
        dp = np.zeros(3)
        dp[c] = h
        num = (detection_residuals(CAM, poses + dp, lms, *args, jacobians=False)
               - detection_residuals(CAM, poses - dp, lms, *args, jacobians=False)) / (2 * h)
        np.testing.assert_allclose(Jp[:, :, c], num, rtol=1e-4, atol=1e-3)
        num = (detection_residuals(CAM, poses, lms + dp, *args, jacobians=False)
               - detection_residuals(CAM, poses, lms - dp, *args, jacobians=False)) / (2 * h)
        np.testing.assert_allclose(Jl[:, :, c], num, rtol=1e-4, atol=1e-3)


@pytest.mark.slow
def test_schur_covariances_equal_the_direct_inverse():
    xyt, truth, odo, det = building(6)
    sl = slice(0, 400)
    keep = det.frame < 400
    d = SimulatedDetections(det.frame[keep], det.uv[keep], det.theta[keep], det.landmark[keep])
    res = solve(odo[sl], d, options=SurveyOptions(sigma_px=SIGMA_PX, sigma_theta=SIGMA_TH,
                                                  pose_covariances=True))
    H, free = information_matrix(CAM, res.graph, res.poses.xyt, res.map.xyt)
    n, m = len(res.poses), len(res.map)
    direct = block_marginals(H, free, n + np.arange(m))
    np.testing.assert_allclose(res.landmark_cov, direct, rtol=1e-6, atol=1e-16)
    direct_p = block_marginals(H, free, np.arange(n))
    np.testing.assert_allclose(res.poses.cov, direct_p, rtol=1e-6, atol=1e-16)
    assert np.all(res.poses.cov[0] == 0)  # the gauge
    # the segment-reduced Schur complement equals the former dense one, with many segments, to
    # rounding: the scaled information's condition number is ~7e8 here, so both carry errors up to
    # cond * eps ~ 1e-7 relative; measured 1e-10 (dense) and 1e-9 to 5e-9 (reduced) against a
    # Cholesky inverse of the whole H (at 3,000 frames: 6e-9 dense, 3e-9 reduced)
    npp = 3 * (n - 1)
    dense_l, dense_p = landmark_marginals_dense(H, npp, pose_blocks=True)
    for seg in (7, 60, None):
        red_l, red_p = landmark_marginals(H, npp, pose_blocks=True, segment_poses=seg)
        for red, ref in ((red_l, dense_l), (red_p, dense_p)):
            sd = np.sqrt(np.einsum("nii->ni", ref))
            rel = np.abs(red - ref) / (sd[:, :, None] * sd[:, None, :])
            assert rel.max() < 1e-8


def test_reduced_schur_with_a_height_block_equals_selected_inverse_columns():
    rng = np.random.default_rng(3)
    n_pose, m = 60, 8
    A = sp.lil_matrix((3 * n_pose + 3 * m + 2,) * 2)  # poses, crosses, two heights
    for i in range(n_pose):  # a chain of poses, each seeing 2 random crosses
        blk = slice(3 * i, 3 * i + 6) if i < n_pose - 1 else slice(3 * i, 3 * i + 3)
        w = 3 * (2 if i < n_pose - 1 else 1)
        B = rng.standard_normal((w, w))
        A[blk, blk] += B @ B.T + 3 * np.eye(w)
        for j in rng.choice(m, 2, replace=False):
            cols = np.r_[3 * i:3 * i + 3, 3 * n_pose + 3 * j:3 * n_pose + 3 * j + 3,
                         [3 * n_pose + 3 * m + j % 2]]
            C = rng.standard_normal((7, 7))
            A[np.ix_(cols, cols)] += C @ C.T
    H = A.tocsc()
    blocks = np.c_[3 * np.arange(m)[:, None] + np.arange(3),
                   np.where(np.arange(m) < 2, 3 * m + np.arange(m), -1)]
    lc, _ = landmark_marginals(H, 3 * n_pose, map_blocks=blocks, segment_poses=5)
    ref = inverse_blocks(H, np.where(blocks >= 0, 3 * n_pose + blocks, -1))
    np.testing.assert_allclose(lc, ref, rtol=1e-9, atol=1e-12 * np.abs(ref).max())
    assert np.all(lc[2:, 3, :] == 0) and np.all(lc[:2, 3, 3] > 0)


@pytest.mark.slow
def test_cli_writes_map_poses_and_report(tmp_path):
    import cv2

    from ceilnav.formats import write_drive
    from cli.survey_cmd import main

    xyt, truth, odo, det = building(7)
    t = 0.1 * np.arange(len(truth))
    drive = tmp_path / "drive"
    drive.mkdir()
    ok, png = cv2.imencode(".png", np.zeros((4, 4), np.uint8))
    (drive / "f.png").write_bytes(png.tobytes())
    write_drive(drive, t, ["f.png"] * len(t), np.c_[t, odo])
    write_calib(tmp_path / "calib.yaml", CAM)
    write_detections(tmp_path / "det.csv", Detections(t[det.frame], det.uv, det.theta))
    write_map(tmp_path / "anchors.yaml", Map.from_arrays(xyt[ANCHORS]))
    args = ["solve", "--drive", str(drive), "--calib", str(tmp_path / "calib.yaml"),
            "--detections", str(tmp_path / "det.csv"), "--anchors", str(tmp_path / "anchors.yaml"),
            "-o", str(tmp_path / "map.yaml"), "--poses", str(tmp_path / "poses.csv"),
            "--pose-covariances", "--report", str(tmp_path / "report"),
            "--sigma-px", str(SIGMA_PX), "--sigma-theta-deg", "0.3"]
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 0, r.output
    assert "RMS residual" in r.output and "worst landmarks" in r.output
    lmap = read_map(tmp_path / "map.yaml")
    seen = np.bincount(det.landmark[det.landmark >= 0], minlength=len(xyt)) >= 3
    assert len(lmap) == seen.sum() and np.all(np.isfinite(lmap.cov))
    poses = read_poses(tmp_path / "poses.csv")
    assert len(poses) == len(t) and np.all(np.isfinite(poses.cov))
    assert np.hypot(*(poses.xyt - truth)[:, :2].T).max() < 0.01
    for name in ("summary.txt", "landmarks.csv", "map.png"):
        assert (tmp_path / "report" / name).exists()
    r = CliRunner().invoke(main, args)  # the outputs exist now
    assert r.exit_code == 2 and "--force" in r.output
