"""detect_crosses on rendered frames, scored against frame_truth (Camera.project)."""

import numpy as np
import pytest

from ceilnav.angles import quarter_diff
from ceilnav.camera import Camera, Mount
from ceilnav.detect import DetectorConfig, Detections, detect_crosses
from ceilnav.sim.frames import match, random_camera, random_frame
from ceilnav.sim.scene import CeilingScene
from ceilnav.sim.render import frame_truth, render_frame

SIZE = (640, 480)
HFOV = (45.0, 55.0)  # crosses of about 50 px


def _cams(seed, n=3, **kw):
    rng = np.random.default_rng(seed)
    return rng, [random_camera(rng, SIZE, hfov_deg=HFOV, **kw) for _ in range(n)]


def _run(rng, cams, n_frames, polarity="dark", config_polarity=None, give_camera=True, **kw):
    errs, eth, n_true, n_found, n_false, n_part = [], [], 0, 0, 0, 0
    for i in range(n_frames):
        cam = cams[i % len(cams)]
        fr = random_frame(rng, cam, polarity=polarity, **kw)
        cfg = DetectorConfig.for_camera(cam, 0.20, 0.04, polarity=config_polarity or polarity)
        det = detect_crosses(fr.image, cfg, camera=cam if give_camera else None)
        m = match(fr, det)
        errs.append(m.err_px)
        eth.append(m.err_theta)
        n_true, n_found, n_false, n_part = (n_true + m.n_true, n_found + m.n_found,
                                            n_false + m.n_false, n_part + m.n_partial)
    e, a = np.concatenate(errs), np.concatenate(eth)
    return dict(rms=float(np.sqrt((e ** 2).sum(1).mean())), ang=float(np.rad2deg(np.sqrt((a ** 2).mean()))),
                recall=n_found / max(n_true, 1), fp=n_false, partial=n_part, n=n_true, err=e)


def test_accuracy_clean_ish_with_distractors():
    """Noise 2 grey levels, blur 0.8 px, vignetting, tile grid, lights, fixtures, cables, a lens."""
    rng, cams = _cams(10)
    r = _run(rng, cams, 12, n_touching=1)
    assert r["n"] >= 50
    assert r["recall"] >= 0.97
    assert r["fp"] == 0
    assert r["rms"] < 0.05
    assert r["ang"] < 0.1


def test_bright_polarity_and_auto():
    rng, cams = _cams(11)
    r = _run(rng, cams, 8, polarity="bright", n_touching=1)
    assert r["recall"] >= 0.9 and r["fp"] == 0 and r["rms"] < 0.05 and r["ang"] < 0.15
    rng, cams = _cams(12)
    r = _run(rng, cams, 6, polarity="dark", config_polarity="auto", n_touching=1)
    assert r["recall"] >= 0.95 and r["fp"] == 0 and r["rms"] < 0.05


@pytest.mark.parametrize("kw", [dict(noise_sigma=4.0, blur_px=1.2), dict(jpeg_quality=85),
                                dict(blur_px=0.5, noise_sigma=1.0, vignetting=0.35)])
def test_conditions(kw):
    rng, cams = _cams(13)
    r = _run(rng, cams, 5, **kw)
    assert r["recall"] >= 0.95 and r["fp"] == 0
    assert r["rms"] < 0.08 and r["ang"] < 0.2


def test_mirrored_and_tilted_camera():
    rng, cams = _cams(14, mirrored=True, tilt_deg=2.0)
    r = _run(rng, cams, 6, distractors=False)
    assert r["recall"] >= 0.97 and r["rms"] < 0.05 and r["ang"] < 0.1


def test_calibration_removes_the_lens_bias():
    """Without the camera the fit is in raw pixels: biased at the image edges by the lens."""
    rng, cams = _cams(15, n=1)
    kw = dict(distractors=False, noise_sigma=0.5, blur_px=0.8, n_crosses=(8, 10))
    state = rng.bit_generator.state
    with_cam = _run(rng, cams, 4, **kw)
    rng.bit_generator.state = state
    without = _run(rng, cams, 4, give_camera=False, **kw)
    assert with_cam["rms"] < 0.03
    assert without["rms"] > 3 * with_cam["rms"]


def test_rejects_distractors_only():
    """Tile grid, lights, fixtures and cables, no crosses: nothing is reported (both polarities)."""
    rng, cams = _cams(16)
    n_det = 0
    for i in range(10):
        cam = cams[i % len(cams)]
        pol = ("dark", "bright")[i % 2]
        pose = np.array([rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-np.pi, np.pi)])
        scene = CeilingScene.random(rng, np.zeros((0, 3)), 2.8, polarity=pol, light_density=0.3,
                                    fixture_density=1.0, cable_density=0.2,
                                    extent=(pose[0] - 4, pose[1] - 4, pose[0] + 4, pose[1] + 4))
        img = render_frame(cam, pose, scene, rng)
        det = detect_crosses(img, DetectorConfig.for_camera(cam, 0.2, 0.04, polarity="auto"), camera=cam)
        n_det += len(det)
    assert n_det == 0


def test_touching_lights_and_cables():
    rng, cams = _cams(17)
    r = _run(rng, cams, 8, n_touching=3)
    assert r["recall"] >= 0.93 and r["fp"] == 0 and r["rms"] < 0.06


def test_border_crosses_not_reported():
    rng, cams = _cams(18)
    r = _run(rng, cams, 8, distractors=False, near_border=2)
    assert r["partial"] <= 1  # crosses cut by the border are rejected (the odd one barely cut)
    assert r["fp"] == 0 and r["recall"] >= 0.97


def test_detections_fields_and_input_checks():
    rng, cams = _cams(19, n=1)
    fr = random_frame(rng, cams[0], distractors=False)
    det = detect_crosses(fr.image, DetectorConfig.for_camera(cams[0], 0.2, 0.04), camera=cams[0])
    assert isinstance(det, Detections) and det.uv.shape == (len(det), 2)
    assert np.all((det.theta >= 0) & (det.theta < np.pi / 2))
    assert np.all(det.sigma_px > 0) and np.all(det.sigma_px < 0.1)
    assert np.all((det.score > 0) & (det.score <= 1))
    assert np.all(det.polarity == -1)
    with pytest.raises(ValueError):
        detect_crosses(fr.image.astype(float))
    with pytest.raises(ValueError):
        detect_crosses(fr.image[:100], camera=cams[0])
    with pytest.raises(ValueError):
        DetectorConfig(polarity="grey")
    with pytest.raises(ValueError):
        DetectorConfig(arm_length_px=(50.0, 20.0))
    cfg = DetectorConfig.for_camera(cams[0], 0.2, 0.04)
    assert cfg.arm_length_px[0] < 0.2 * cams[0].focal_px / 2.5 < cfg.arm_length_px[1]
    assert cfg.width_px[0] < 0.04 * cams[0].focal_px / 2.5 < cfg.width_px[1]


def test_sigma_px_is_calibrated():
    """The reported sigma_px is the right order of magnitude for the actual centre error."""
    rng, cams = _cams(20)
    errs, sig = [], []
    for i in range(6):
        cam = cams[i % 3]
        fr = random_frame(rng, cam, distractors=False, noise_sigma=6.0)
        det = detect_crosses(fr.image, DetectorConfig.for_camera(cam, 0.2, 0.04, polarity="dark"),
                             camera=cam)
        for k in range(len(fr.ids)):
            if not fr.fully_visible[k] or len(det) == 0:
                continue
            j = np.argmin(np.hypot(*(det.uv - fr.q_px[k]).T))
            errs.append(det.uv[j] - fr.q_px[k])
            sig.append(det.sigma_px[j])
    errs, sig = np.array(errs), np.array(sig)
    ratio = np.sqrt((errs ** 2).mean()) / np.sqrt((sig ** 2).mean())
    assert 0.3 < ratio < 3.0


# ------------------------------------------------------------------ fixed failure cases (issue 3)
PIN = Camera.pinhole(450.0, 319.5, 239.5, (640, 480), mount=Mount(z=0.3), h_m=2.5)


def _one_cross(camera, polarity, seed, th=0.3, xy=(0.3, 0.1), lights=(), cables=(), **scene_kw):
    """One rendered cross (with these lights and cables), detected: (det, truth q, truth theta)."""
    scene = CeilingScene(np.array([[xy[0], xy[1], th]]), z=2.8, polarity=polarity,
                         lights=np.array(lights, float).reshape(-1, 5),
                         cables=np.array(cables, float).reshape(-1, 5), **scene_kw)
    img = render_frame(camera, np.zeros(3), scene, np.random.default_rng(seed), blur_px=0.8,
                       noise_sigma=2.0)
    ids, q, theta, full = frame_truth(camera, np.zeros(3), scene)
    assert ids.tolist() == [0] and full[0]  # a whole cross in view: it must be found
    det = detect_crosses(img, DetectorConfig.for_camera(camera, 0.2, 0.04, polarity=polarity),
                         camera=camera)
    return det, q[0], theta[0]


def _assert_found(det, q, theta, tol_px):
    assert len(det) == 1, f"{len(det)} detections"
    err = np.hypot(*(det.uv[0] - q))
    assert err < tol_px, f"centre error {err:.4f} px"
    assert abs(np.rad2deg(quarter_diff(det.theta[0], theta))) < 0.2


@pytest.mark.parametrize("polarity", ["bright", "dark"])
@pytest.mark.parametrize("edge_m", [0.05, 0.06])
def test_cross_with_two_tips_on_a_light_panel(polarity, edge_m):
    """A panel's corner over two arms: its edge crosses them 0.05 m from the centre (tips at 0.1).

    A bright cross on a brighter panel loses those two tips (the panel is brighter than the
    marker): the detector used to reject it (it wanted 3 tips).
    """
    th = 0.3
    diag = np.array([np.cos(th + np.pi / 4), np.sin(th + np.pi / 4)])
    centre = np.array([0.3, 0.1]) + diag * (edge_m + 0.3)
    for seed in range(3):
        det, q, theta = _one_cross(PIN, polarity, seed, th=th,
                                   lights=[[*centre, 0.6, 0.6, th + np.pi / 4]])
        _assert_found(det, q, theta, 0.05)


@pytest.mark.parametrize("polarity", ["bright", "dark"])
def test_cross_touching_a_panel_cut_by_the_image_border(polarity):
    """A panel larger than the view (its outline is open) whose edge crosses one arm at 0.08 m."""
    th = 0.3
    d = np.array([np.cos(th), np.sin(th)])
    centre = np.array([0.3, 0.1]) + d * (0.08 + 1.0)
    for seed in range(4):
        det, q, theta = _one_cross(PIN, polarity, seed, th=th,
                                   lights=[[*centre, 4.0, 2.0, th + np.pi / 2]])
        _assert_found(det, q, theta, 0.05)


def test_dark_cross_crossed_by_cables():
    """Dark cables (1.2 cm) across two arms of a dark cross, on a tile grid."""
    th = 0.3
    d, n = np.array([np.cos(th), np.sin(th)]), np.array([-np.sin(th), np.cos(th)])
    c = np.array([0.3, 0.1])
    cables = [[*(c + 0.06 * d - n), *(c + 0.06 * d + n), 0.012],
              [*(c + 0.07 * n - d), *(c + 0.07 * n + d), 0.012]]
    for seed in range(3):
        det, q, theta = _one_cross(PIN, "dark", seed, th=th, cables=cables, tile_size=0.6,
                                   tile_origin=(0.13, 0.07))
        _assert_found(det, q, theta, 0.2)  # the cables cover edge profiles: fewer, noisier


@pytest.mark.parametrize("length_px", [22.0, 26.0])
@pytest.mark.parametrize("polarity", ["dark", "bright"])
def test_small_cross_near_the_size_limit(length_px, polarity):
    """Crosses of 22 and 26 px tip to tip (arms 4.4 and 5.2 px wide), sizes from the calibration."""
    f = length_px * 2.5 / 0.2
    cam = Camera.pinhole(f, 319.5, 239.5, (640, 480), mount=Mount(z=0.3), h_m=2.5)
    for seed in range(3):
        det, q, theta = _one_cross(cam, polarity, seed)
        _assert_found(det, q, theta, 0.06)


def test_bright_crosses_touching_lights_and_cables():
    """Random frames with 3 lights and 3 cables forced onto crosses, bright polarity."""
    rng, cams = _cams(21)
    r = _run(rng, cams, 10, polarity="bright", n_touching=3)
    assert r["n"] >= 40
    assert r["recall"] >= 0.9 and r["fp"] == 0 and r["rms"] < 0.05


@pytest.mark.parametrize("length_px", [32.0, 40.0])
def test_crosses_just_above_the_third_pass_limit(length_px):
    """Crosses of 32 and 40 px stop after two passes (refine.MORE_PASSES_BELOW_PX = 30): still
    accurate at noise 2 and blur 0.8 px, at several arm angles (profiles oblique to the pixels)."""
    f = length_px * 2.5 / 0.2
    cam = Camera.pinhole(f, 319.5, 239.5, (640, 480), mount=Mount(z=0.3), h_m=2.5)
    errs = []
    for seed, th in enumerate([0.0, 0.2, 0.45, 0.7, 1.1, 1.4]):
        det, q, theta = _one_cross(cam, "dark", seed, th=th)
        _assert_found(det, q, theta, 0.08)
        errs.append(np.hypot(*(det.uv[0] - q)))
    assert np.sqrt(np.mean(np.square(errs))) < 0.04
