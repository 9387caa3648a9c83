"""detect_crosses on rendered frames, scored against frame_truth (Camera.project)."""

import numpy as np
import pytest

from ceilnav.detect import DetectorConfig, Detections, detect_crosses
from ceilnav.sim.frames import match, random_camera, random_frame
from ceilnav.sim.scene import CeilingScene
from ceilnav.sim.render import render_frame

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
