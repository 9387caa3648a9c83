"""The renderer against Camera.project (truth), by methods that do not share its code."""

import numpy as np
import pytest

from ceilnav.model.camera import Camera, Mount
from ceilnav.detect import DetectorConfig, detect_crosses
from ceilnav.sim.render import convex_coverage, frame_truth, render_frame
from ceilnav.sim.scene import CeilingRegion, CeilingScene

POSE = np.array([0.1, 0.2, 0.3])


def _pinhole(**kw):
    return Camera.pinhole(700.0, 319.5, 239.5, (640, 480), mount=Mount(x=0.05, y=-0.02, theta=0.7, z=0.3),
                          h_m=2.5, **kw)


def _lens(mirrored=False, tilt=(0.0, 0.0)):
    return Camera("LENSMODEL_OPENCV5", np.array([650.0, 652.0, 322.0, 236.0, -0.25, 0.06, 4e-4, -3e-4, 0.0]),
                  (640, 480), mirrored=mirrored, mount=Mount(x=0.05, theta=-1.1, z=0.3), tilt=tilt, h_m=2.5)


def _clean(cam, scene, rng=None):
    return render_frame(cam, POSE, scene, rng or np.random.default_rng(0), blur_px=0.0, noise_sigma=0.0,
                        vignetting=0.0)


@pytest.mark.slow
def test_convex_coverage_is_exact_area():
    rng = np.random.default_rng(1)
    for _ in range(5):
        c, a = rng.uniform(10, 20, 2), rng.uniform(0, np.pi)
        L, W = rng.uniform(2, 9), rng.uniform(0.7, 4)
        d, n = np.array([np.cos(a), np.sin(a)]), np.array([-np.sin(a), np.cos(a)])
        poly = np.array([c + L * d + W * n, c - L * d + W * n, c - L * d - W * n, c + L * d - W * n])
        cov = convex_coverage(poly, 0, 0, 32, 32)
        assert cov.sum() == pytest.approx(4 * L * W, abs=1e-9)
        # against a 64x supersampled reference
        g = (np.arange(32 * 64) + 0.5) / 64 - 0.5
        X, Y = np.meshgrid(g, g)
        P = np.stack([X - c[0], Y - c[1]], -1)
        ref = ((np.abs(P @ d) <= L) & (np.abs(P @ n) <= W)).reshape(32, 64, 32, 64).mean((1, 3))
        assert np.abs(cov - ref).max() < 0.03  # reference's own sampling error
        vv, uu = np.mgrid[:32, :32]  # centroid of the sampled coverage: exact up to edge pixels' moments
        assert np.allclose([(cov * uu).sum() / cov.sum(), (cov * vv).sum() / cov.sum()], c, atol=1e-2)


def test_pinhole_cross_centroid_matches_project():
    """Untilted pinhole: the image is a similarity of the ceiling, so the intensity centroid is the
    image of the cross centre exactly (an exact method independent of the renderer)."""
    cam = _pinhole()
    rng = np.random.default_rng(2)
    for _ in range(4):
        cr = np.array([[rng.uniform(-0.4, 0.4), rng.uniform(-0.3, 0.3), rng.uniform(0, np.pi / 2)]])
        img = _clean(cam, CeilingScene(cr, 2.8)).astype(float)
        w = 200.0 - img
        vv, uu = np.mgrid[:480, :640]
        centroid = np.array([(w * uu).sum(), (w * vv).sum()]) / w.sum()
        ids, q, th, full = frame_truth(cam, POSE, CeilingScene(cr, 2.8))
        assert ids.tolist() == [0] and full[0]
        assert np.abs(centroid - q[0]).max() < 0.005
        # area: (f / depth)^2 (2 L W - W^2)
        assert w.sum() / 160.0 == pytest.approx((700 / 2.5) ** 2 * (2 * 0.2 * 0.04 - 0.04 ** 2), rel=1e-3)


@pytest.mark.slow
@pytest.mark.parametrize("mirrored,tilt", [(False, (0.0, 0.0)), (True, (0.02, -0.03))])
def test_lens_tilt_mirror_centre_matches_project(mirrored, tilt):
    """Distorted, tilted, mirrored: the edge-fit centre (in the camera's undistorted ceiling space)
    of a noise-free render matches Camera.project to < 0.02 px, and the angle too."""
    cam = _lens(mirrored, tilt)
    rng = np.random.default_rng(3)
    # crosses spread over the image, out to its corners
    q0 = np.array([[320, 240], [80, 60], [560, 420], [90, 400], [550, 70]], float)
    rays = cam.unproject(q0, np.zeros(len(q0)))
    p = cam.ceiling_points(rays, np.full(len(q0), 2.5))
    c, s = np.cos(POSE[2]), np.sin(POSE[2])
    xy = p @ np.array([[c, s], [-s, c]]) + POSE[:2]
    scene = CeilingScene(np.c_[xy, rng.uniform(0, np.pi / 2, len(xy))], 2.8)
    img = _clean(cam, scene)
    ids, q, th, full = frame_truth(cam, POSE, scene)
    assert full.all()
    det = detect_crosses(img, DetectorConfig.for_camera(cam, 0.2, 0.04, polarity="dark"), camera=cam)
    assert len(det) == len(ids)
    for k in range(len(ids)):
        j = np.argmin(np.hypot(*(det.uv - q[k]).T))
        assert np.hypot(*(det.uv[j] - q[k])) < 0.02
        d = (det.theta[j] - th[k] + np.pi / 4) % (np.pi / 2) - np.pi / 4
        assert abs(d) < np.deg2rad(0.1)


def test_frame_truth_border():
    cam = _pinhole()
    rays = cam.unproject(np.array([[320.0, 240.0], [2.0, 240.0], [330.0, 470.0]]), np.zeros(3))
    p = cam.ceiling_points(rays, np.full(3, 2.5))
    c, s = np.cos(POSE[2]), np.sin(POSE[2])
    xy = p @ np.array([[c, s], [-s, c]]) + POSE[:2]
    scene = CeilingScene(np.c_[xy, [0.1, 0.2, 0.3]], 2.8)
    ids, q, th, full = frame_truth(cam, POSE, scene)
    assert ids.tolist() == [0, 1, 2]
    assert full.tolist() == [True, False, False]  # centre inside, arms cut by the border
    assert np.allclose(q, [[320, 240], [2, 240], [330, 470]], atol=1e-6)


def test_bulkhead_occludes_in_the_image():
    """A cross right behind a bulkhead, seen through it, is not drawn; a cross beside it is."""
    cam = Camera.pinhole(500.0, 319.5, 239.5, (640, 480), mount=Mount(z=0.3), h_m=2.5)
    pose = np.zeros(3)
    box = CeilingRegion(0.45, -2.0, 0.68, 2.0, 2.3)  # bulkhead; the cross at x=0.8 is behind it
    scene = CeilingScene(np.array([[0.8, 0.0, 0.2], [-0.4, 0.0, 0.3]]), 2.8, regions=[box])
    ids, q, th, full = frame_truth(cam, pose, scene)
    img = render_frame(cam, pose, scene, np.random.default_rng(0), blur_px=0, noise_sigma=0, vignetting=0)
    vis = dict(zip(ids.tolist(), full.tolist()))
    assert vis[1] is True
    assert vis.get(0, False) is False
    u, v = np.round(q[ids.tolist().index(1)]).astype(int)
    assert img[v, u] < 60  # the visible cross is dark at its centre
    if 0 in vis:
        u, v = np.round(q[ids.tolist().index(0)]).astype(int)
        assert img[v, u] > 150  # hidden: the bulkhead's face or wall is there


def test_cross_overhanging_a_step_is_not_whole():
    """A cross on a bulkhead with an arm past the bulkhead's edge is drawn cut: not fully visible."""
    cam = Camera.pinhole(500.0, 319.5, 239.5, (640, 480), mount=Mount(z=0.3), h_m=2.5)
    pose = np.zeros(3)
    box = CeilingRegion(0.0, -2.0, 2.0, 2.0, 2.3)  # bulkhead; its edge x=0 faces the camera
    # cross 0 at x=0.05: its arm along -x reaches x=-0.05, past the edge; cross 1 wholly on it
    scene = CeilingScene(np.array([[0.05, 0.0, 0.0], [0.5, 0.0, 0.0]]), np.array([2.3, 2.3]),
                         regions=[box], base_z=2.8)
    ids, q, th, full = frame_truth(cam, pose, scene)
    assert ids.tolist() == [0, 1]
    assert full.tolist() == [False, True]
    img = render_frame(cam, pose, scene, np.random.default_rng(0), blur_px=0, noise_sigma=0, vignetting=0)
    # the renderer cuts it: the arm's end past the edge (x=-0.04 on the bulkhead plane) is ceiling
    scale = 500.0 / 2.0  # pixels per metre at depth 2.3 - 0.3
    u_tip, u_mid = 319.5 + (-0.04) * scale, 319.5 + 0.05 * scale
    ucols = [round(u_tip), round(u_mid)]
    vrow = int(round(q[0, 1]))
    assert img[vrow, ucols[1]] < 60 and img[vrow, ucols[0]] > 150


def test_deterministic_and_options():
    cam = _lens()
    rng = np.random.default_rng(4)
    scene = CeilingScene.random(rng, np.array([[0.3, 0.2, 0.4], [-0.2, 0.1, 1.0]]), 2.8,
                                n_touching_lights=1, n_touching_cables=1)
    a = render_frame(cam, POSE, scene, np.random.default_rng(7))
    b = render_frame(cam, POSE, scene, np.random.default_rng(7))
    c = render_frame(cam, POSE, scene, np.random.default_rng(8))
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    j = render_frame(cam, POSE, scene, np.random.default_rng(7), jpeg_quality=80)
    assert j.dtype == np.uint8 and j.shape == a.shape and 0 < np.abs(j.astype(int) - a).mean() < 4
    with pytest.raises(ValueError):
        render_frame(cam, POSE, scene, rng, supersample=0)


def test_polarity_and_distractors_drawn():
    cam = _pinhole()
    rng = np.random.default_rng(5)
    cr = np.array([[0.1, 0.2, 0.3]])
    for pol, dark in (("dark", True), ("bright", False)):
        scene = CeilingScene.random(rng, cr, 2.8, polarity=pol, light_density=0.5, fixture_density=1.0)
        assert len(scene.lights) and len(scene.fixtures) and scene.tile_size == 0.6
        # no distractor covers the cross centre
        from ceilnav.sim.scene import _rect_distance
        assert all(_rect_distance(cr[:, :2], L)[0] > 0.02 for L in scene.lights)
        img = _clean(cam, scene)
        ids, q, _, _ = frame_truth(cam, POSE, scene)
        u, v = np.round(q[0]).astype(int)
        bg = np.median(img)
        assert (img[v, u] < bg - 100) if dark else (img[v, u] > bg + 100)


def test_scene_input_checks():
    with pytest.raises(ValueError):
        CeilingScene(np.zeros((1, 3)), 2.8, polarity="grey")
    with pytest.raises(ValueError):
        CeilingScene(np.zeros((1, 3)), 2.8, arm_width=0.3, arm_length=0.2)
    with pytest.raises(ValueError):
        CeilingRegion(1.0, 0.0, 0.0, 1.0, 2.5)
