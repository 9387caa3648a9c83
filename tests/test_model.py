"""The measurement model: the seed's formulas, and the general camera reducing to them."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from ceilnav.model import seed
from ceilnav.model.angles import quarter_diff, wrap_pi
from ceilnav.model.camera import Camera, Mount

finite = dict(allow_nan=False, allow_infinity=False)
coord = st.floats(-50, 50, **finite)
angle = st.floats(-10, 10, **finite)
pose_st = st.tuples(coord, coord, angle).map(np.array)
k_st = st.floats(50, 2000, **finite)


@pytest.mark.slow
@settings(max_examples=300, deadline=None)
@given(pose_st, pose_st, k_st)
def test_seed_1_1_and_1_2_are_inverse(pose, marker, k):
    obs = seed.image_from_world(pose, marker, k)
    back = seed.world_from_image(pose, obs, k)
    assert np.allclose(back[:2], marker[:2], atol=1e-9 * (1 + np.abs(marker[:2]).max()))
    assert abs(wrap_pi(back[2] - marker[2])) < 1e-9


def test_seed_1_2_matches_the_homogeneous_form():
    # 1.2 written as matrices, with the corrected translation column -R(theta)^T r
    rng = np.random.default_rng(1)
    for _ in range(20):
        pose, marker, k = rng.normal(size=3), rng.normal(size=3), 300.0
        c, s = np.cos(pose[2]), np.sin(pose[2])
        R_t = np.array([[c, s], [-s, c]])
        xy = k * (R_t @ marker[:2] - R_t @ pose[:2])
        assert np.allclose(seed.image_from_world(pose, marker, k)[:2], xy)


@pytest.mark.slow
@settings(max_examples=300, deadline=None)
@given(pose_st, st.tuples(st.floats(-400, 400, **finite), st.floats(-300, 300, **finite),
                          angle).map(np.array), k_st)
def test_seed_1_3_each_candidate_reproduces_the_observation(marker, obs, k):
    cands = seed.poses_from_one_cross(marker, obs, k)
    assert cands.shape == (4, 3)
    for pose in cands:
        pred = seed.image_from_world(pose, marker, k)
        assert np.allclose(pred[:2], obs[:2], atol=1e-6)
        assert abs(quarter_diff(pred[2], obs[2])) < 1e-9
    # four distinct headings, a quarter turn apart
    d = np.sort(np.mod(cands[:, 2] - cands[0, 2], 2 * np.pi))
    assert np.allclose(d, [0, np.pi / 2, np.pi, 3 * np.pi / 2], atol=1e-9)


@pytest.mark.slow
@settings(max_examples=300, deadline=None)
@given(pose_st, st.floats(0.3, 2.0), st.floats(0, 2 * np.pi), angle, angle, k_st)
def test_seed_1_4_recovers_the_pose_exactly_without_noise(pose, dist, bearing, t1, t2, k):
    m1 = np.array([pose[0] + 0.3, pose[1] - 0.2, t1])
    m2 = m1 + np.array([dist * np.cos(bearing), dist * np.sin(bearing), t2 - t1])
    obs = seed.image_from_world(pose, np.stack([m1, m2]), k)
    est = seed.pose_from_two_crosses(np.stack([m1, m2]), obs, k)
    assert np.allclose(est[:2], pose[:2], atol=1e-7 * (1 + np.abs(pose[:2]).max()))
    assert abs(wrap_pi(est[2] - pose[2])) < 1e-9
    _, ratio = seed.heading_from_two_crosses(np.stack([m1, m2]), obs, k)
    assert abs(ratio - 1) < 1e-9


def test_seed_relative_angle_identification_and_its_degenerate_angles():
    k, pose = 400.0, np.array([0.2, -0.1, 0.4])
    for rel, expect in [(0.3, [(0, 1)]), (0.0, [(0, 1), (1, 0)]),
                        (np.pi / 4, [(0, 1), (1, 0)]), (np.pi / 4 + 0.002, [(0, 1), (1, 0)]),
                        (np.pi / 4 + 0.05, [(0, 1)])]:
        m = np.array([[1.0, 0.5, 0.2], [0.0, 1.2, 0.2 + rel]])
        obs = seed.image_from_world(pose, m, k)
        assert seed.identify_by_relative_angle(m, obs, sigma_theta=np.radians(0.1)) == expect
        swapped = obs[::-1]
        fits = seed.identify_by_relative_angle(m, swapped, sigma_theta=np.radians(0.1))
        assert (1, 0) in fits


# --------------------------------------------------------------------------- the general camera
def test_general_camera_reduces_to_the_seed_exactly():
    rng = np.random.default_rng(7)
    f, h = 612.0, 2.7
    cam = Camera.pinhole(f=f, cx=331.5, cy=237.25, image_size=(640, 480), h_m=h)
    poses = rng.uniform(-5, 5, (200, 3))
    marks = poses + np.c_[rng.uniform(-1, 1, (200, 2)), rng.uniform(-4, 4, 200)]
    q, th = cam.project(poses, marks)
    obs = seed.image_from_world(poses, marks, f / h)
    assert np.allclose(q[:, 0] - 331.5, obs[:, 0], atol=1e-9)
    assert np.allclose(q[:, 1] - 237.25, obs[:, 1], atol=1e-9)
    assert np.allclose(quarter_diff(th, obs[:, 2]), 0, atol=1e-12)


def _real_camera(mirrored, tilt=(0.01, -0.015)):
    intr = [905.0, 903.0, 641.0, 479.0, -0.31, 0.12, 0.0007, -0.0004, -0.02]
    return Camera("LENSMODEL_OPENCV5", intr, (1280, 960), mirrored=mirrored,
                  mount=Mount(0.12, -0.03, 0.7, 0.35), tilt=tilt, h_m=2.4)


@pytest.mark.parametrize("mirrored", [False, True])
def test_unproject_inverts_project_with_distortion_mount_tilt(mirrored):
    rng = np.random.default_rng(3)
    cam = _real_camera(mirrored)
    poses = np.c_[rng.uniform(-3, 3, (300, 2)), rng.uniform(-np.pi, np.pi, 300)]
    off = rng.uniform(-0.9, 0.9, (300, 2))
    marks = np.c_[poses[:, :2] + off, rng.uniform(0, 2, 300)]
    depth = rng.uniform(2.0, 3.0, 300)
    q, th = cam.project(poses, marks, depth)
    rays = cam.unproject(q, th)
    p_robot = cam.ceiling_points(rays, depth)
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    d = marks[:, :2] - poses[:, :2]
    truth = np.c_[c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]]
    assert np.abs(p_robot - truth).max() < 1e-7
    assert np.abs(quarter_diff(rays.phi, marks[:, 2] - poses[:, 2])).max() < 1e-6


def test_mirroring_is_a_reflection_and_rotation_is_not():
    pose = np.zeros(3)
    for mirrored, sign in [(False, 1), (True, -1)]:
        cam = Camera.pinhole(500.0, 320.0, 240.0, (640, 480), mirrored=mirrored, h_m=2.0)
        q, _ = cam.project(np.zeros((3, 3)), np.array([[0, 0, 0], [0.2, 0, 0], [0, 0.2, 0]]))
        du, dv = q[1] - q[0], q[2] - q[0]
        # robot x goes along +u; robot y along +v (rotation) or -v (reflection)
        assert du[0] > 0 and abs(du[1]) < 1e-9
        assert np.sign(dv[1]) == sign and abs(dv[0]) < 1e-9
        assert np.sign(du[0] * dv[1] - du[1] * dv[0]) == sign


def test_image_angle_is_the_symmetric_mean_of_the_projected_arms():
    """theta_i is the four-fold circular mean of the two arms' image tangents (taken here by
    projecting points 0.1 mm along each arm), not one arm's angle: with distortion the arms are
    not perpendicular in the image."""
    cam = _real_camera(False)
    pose, mark = np.array([0.3, -0.2, 0.5]), np.array([1.3, 0.6, 0.33])
    q, th = cam.project(pose[None], mark[None])
    eps, tangents = 1e-4, []
    for arm in (0.33, 0.33 + np.pi / 2):
        tips = mark[:2] + np.array([[1], [-1]]) * eps * np.array([np.cos(arm), np.sin(arm)])
        qt, _ = cam.project(np.repeat(pose[None], 2, 0), np.c_[tips, [0.33, 0.33]])
        d = qt[0] - qt[1]
        tangents.append(np.arctan2(d[1], d[0]))
    gap = quarter_diff(tangents[0], tangents[1])
    assert abs(gap) > 1e-3  # the arms really are not perpendicular in this image
    mean = np.angle(np.exp(4j * tangents[0]) + np.exp(4j * tangents[1])) / 4
    assert abs(quarter_diff(mean, th[0])) < 1e-7


def test_projection_gradients_match_finite_differences():
    cam = _real_camera(True)
    rng = np.random.default_rng(5)
    poses = np.c_[rng.uniform(-1, 1, (20, 2)), rng.uniform(-3, 3, 20)]
    marks = np.c_[poses[:, :2] + rng.uniform(-0.7, 0.7, (20, 2)), rng.uniform(0, 1.5, 20)]
    q, _, dq_dpose, dq_dmark = cam.project(poses, marks, get_gradients=True)
    eps = 1e-6
    for j in range(3):
        d = np.zeros(3)
        d[j] = eps
        num = (cam.project(poses + d, marks)[0] - cam.project(poses - d, marks)[0]) / (2 * eps)
        assert np.allclose(num, dq_dpose[:, :, j], atol=1e-3, rtol=1e-5)
    for j in range(2):
        d = np.zeros(3)
        d[j] = eps
        num = (cam.project(poses, marks + d)[0] - cam.project(poses, marks - d)[0]) / (2 * eps)
        assert np.allclose(num, dq_dmark[:, :, j], atol=1e-3, rtol=1e-5)


def test_projection_depth_gradient_matches_finite_differences():
    cam = _real_camera(True)
    rng = np.random.default_rng(6)
    poses = np.c_[rng.uniform(-1, 1, (20, 2)), rng.uniform(-3, 3, 20)]
    marks = np.c_[poses[:, :2] + rng.uniform(-0.7, 0.7, (20, 2)), rng.uniform(0, 1.5, 20)]
    depth = rng.uniform(1.8, 3.2, 20)
    out = cam.project(poses, marks, depth, get_gradients=True, get_depth_gradient=True)
    plain = cam.project(poses, marks, depth, get_gradients=True)
    for a, b in zip(out[:4], plain):
        np.testing.assert_array_equal(a, b)
    eps = 1e-6
    num = (cam.project(poses, marks, depth + eps)[0]
           - cam.project(poses, marks, depth - eps)[0]) / (2 * eps)
    assert np.abs(out[4]).max() > 10.0  # pixels per metre of depth: not a zero test
    assert np.allclose(num, out[4], atol=1e-3, rtol=1e-5)


def test_opencv_lens_through_mrcal_matches_opencv_projectpoints():
    import cv2
    cam = _real_camera(False, tilt=(0.0, 0.0))
    rng = np.random.default_rng(2)
    p_cam = np.c_[rng.uniform(-1, 1, (100, 2)), rng.uniform(2, 3, 100)]
    import mrcal
    q_mrcal = mrcal.project(p_cam, cam.lensmodel, cam.intrinsics)
    fx, fy, cx, cy = cam.intrinsics[:4]
    K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]])
    q_cv, _ = cv2.projectPoints(p_cam, np.zeros(3), np.zeros(3), K, cam.intrinsics[4:])
    assert np.abs(q_cv.reshape(-1, 2) - q_mrcal).max() < 1e-9


def test_depth_of_uses_heights_when_the_camera_height_is_known():
    cam = Camera.pinhole(500.0, 320.0, 240.0, (640, 480), mount=Mount(z=0.4), h_m=2.6)
    assert np.allclose(cam.depth_of([np.nan, 3.0, 2.5]), [2.6, 2.6, 2.1])
    with pytest.raises(ValueError):
        Camera.pinhole(500.0, 320.0, 240.0, (640, 480), h_m=2.6).depth_of([3.0])


@pytest.mark.parametrize("mirrored, v, theta_deg", [(False, 216.0, 10.0), (True, 264.0, 80.0)])
def test_the_worked_example_of_docs_conventions(mirrored, v, theta_deg):
    cam = Camera.pinhole(600.0, 320.0, 240.0, (640, 480), mirrored=mirrored,
                         mount=Mount(0.10, 0.0, np.pi / 2), h_m=2.5)
    q, th = cam.project(np.array([[2.0, 1.0, np.pi / 2]]), np.array([[1.5, 1.2, np.radians(10)]]))
    assert np.allclose(q, [[440.0, v]], atol=1e-9)
    assert np.isclose(np.degrees(th[0]), theta_deg, atol=1e-9)


@pytest.mark.parametrize("mirrored", [False, True])
@pytest.mark.parametrize("tilt", [(0.0, 0.0), (0.03, -0.02)])
def test_small_batches_unproject_as_the_array_form_does(mirrored, tilt):
    """A handful of detections (a tracking frame) has its arm angles solved by a compiled loop
    (ceilnav.localize._kernels.arm_angles), larger batches with arrays (camera._arm_angle_arrays): same
    rays, and re-projected through the model the same pixels to 1e-9 px and image angles to 1e-12 rad
    (distortion, tilt, mirroring, the projection gradients in da/dq)."""
    from ceilnav.model import camera as camera_module

    rng = np.random.default_rng(21)
    cam = _real_camera(mirrored, tilt)
    n = 4 * camera_module._SCALAR_MAX + 4
    q = rng.uniform([0.0, 0.0], [1279.0, 959.0], (n, 2))
    th = rng.uniform(0.0, np.pi / 2, n)
    big = cam.unproject(q, th)  # the array form
    small = [cam.unproject(q[i:i + 5], th[i:i + 5]) for i in range(0, n, 5)]  # the scalar form
    a = np.concatenate([r.a for r in small])
    phi = np.concatenate([r.phi for r in small])
    assert np.allclose(a, big.a, rtol=0, atol=1e-15)
    assert np.allclose(np.concatenate([r.da_dq for r in small]), big.da_dq, rtol=1e-13, atol=0)
    assert np.abs(quarter_diff(phi, big.phi)).max() < 1e-12
    # through the model: both rays put back on the ceiling and projected from the origin pose
    depth = 2.4
    for phis, rays in [(phi, big), (big.phi, big)]:
        pts = cam.ceiling_points(rays, depth)
        q_back, th_back = cam.project(np.zeros(3), np.c_[pts, phis], depth)
        assert np.abs(q_back - q).max() < 1e-6  # the unprojection itself (mrcal's solve)
    q_s, th_s = cam.project(np.zeros(3), np.c_[cam.ceiling_points(big, depth), phi], depth)
    q_b, th_b = cam.project(np.zeros(3), np.c_[cam.ceiling_points(big, depth), big.phi], depth)
    assert np.abs(q_s - q_b).max() < 1e-9
    assert np.abs(quarter_diff(th_s, th_b)).max() < 1e-12
    # and both invert the image angle (two Newton steps: 1e-9 rad in the corners of this lens)
    assert np.abs(quarter_diff(th_s, th)).max() < 1e-7
    # the two forms directly, on random non-conformal maps: none, one, many rows, 1 to 3 steps
    from ceilnav.localize._kernels import arm_angles

    for n_rows in (0, 1, 40):
        A = rng.normal(size=(n_rows, 2, 2)) * 0.1 + np.eye(2)
        t = rng.uniform(0.0, np.pi / 2, n_rows)
        for iterations in (1, 2, 3):
            phi = arm_angles(t, A, iterations)
            assert phi.shape == (n_rows,)
            d = quarter_diff(phi, camera_module._arm_angle_arrays(t, A, iterations))
            assert np.all(np.abs(d) < 1e-12)


@pytest.mark.parametrize("mirrored", [False, True])
def test_angle_gradient_matches_finite_differences(mirrored):
    """dtheta_i/dpsi from Camera.project against central differences in the cross's theta, on a
    distorted, tilted lens (where it is not +-1) and both mirrorings."""
    rng = np.random.default_rng(11)
    cam = Camera("LENSMODEL_OPENCV5", np.array([520.0, 515, 330, 236, -0.25, 0.06, 1e-3, -5e-4, 0]),
                 (640, 480), mirrored=mirrored, mount=Mount(0.1, -0.05, 0.4, 0.3),
                 tilt=(0.02, -0.015), h_m=2.4)
    poses = np.c_[rng.uniform(-1, 1, (50, 2)), rng.uniform(-np.pi, np.pi, 50)]
    lms = np.c_[poses[:, :2] + rng.uniform(-1.2, 1.2, (50, 2)), rng.uniform(0, np.pi / 2, 50)]
    *_, dth = cam.project(poses, lms, get_gradients=True, get_angle_gradient=True)
    h = 1e-6
    up, down = lms.copy(), lms.copy()
    up[:, 2] += h
    down[:, 2] -= h
    num = quarter_diff(cam.project(poses, up)[1], cam.project(poses, down)[1]) / (2 * h)
    np.testing.assert_allclose(dth, num, atol=1e-7)
    assert np.max(np.abs(np.abs(dth) - 1)) > 1e-3  # the lens makes it differ from +-1
    assert np.all(np.sign(dth) == (-1 if mirrored else 1))
