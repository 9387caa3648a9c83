"""detect_crosses on rendered frames, scored against frame_truth (Camera.project)."""

import cv2
import numpy as np
import pytest

from ceilnav.model.angles import quarter_diff
from ceilnav.model.camera import Camera, Mount, symmetric_arm_angle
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


@pytest.mark.slow
def test_accuracy_clean_ish_with_distractors():
    """Noise 2 grey levels, blur 0.8 px, vignetting, tile grid, lights, fixtures, cables, a lens."""
    rng, cams = _cams(10)
    r = _run(rng, cams, 12, n_touching=1)
    assert r["n"] >= 50
    assert r["recall"] >= 0.97
    assert r["fp"] == 0
    assert r["rms"] < 0.05
    assert r["ang"] < 0.1


@pytest.mark.slow
def test_bright_polarity_and_auto():
    rng, cams = _cams(11)
    r = _run(rng, cams, 8, polarity="bright", n_touching=1)
    assert r["recall"] >= 0.9 and r["fp"] == 0 and r["rms"] < 0.05 and r["ang"] < 0.15
    rng, cams = _cams(12)
    r = _run(rng, cams, 6, polarity="dark", config_polarity="auto", n_touching=1)
    assert r["recall"] >= 0.95 and r["fp"] == 0 and r["rms"] < 0.05


@pytest.mark.slow
@pytest.mark.parametrize("kw", [dict(noise_sigma=4.0, blur_px=1.2), dict(jpeg_quality=85),
                                dict(blur_px=0.5, noise_sigma=1.0, vignetting=0.35)])
def test_conditions(kw):
    rng, cams = _cams(13)
    r = _run(rng, cams, 5, **kw)
    assert r["recall"] >= 0.95 and r["fp"] == 0
    assert r["rms"] < 0.08 and r["ang"] < 0.2


@pytest.mark.slow
def test_mirrored_and_tilted_camera():
    rng, cams = _cams(14, mirrored=True, tilt_deg=2.0)
    r = _run(rng, cams, 6, distractors=False)
    assert r["recall"] >= 0.97 and r["rms"] < 0.05 and r["ang"] < 0.1


@pytest.mark.slow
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


@pytest.mark.slow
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


@pytest.mark.slow
def test_touching_lights_and_cables():
    rng, cams = _cams(17)
    r = _run(rng, cams, 8, n_touching=3)
    assert r["recall"] >= 0.93 and r["fp"] == 0 and r["rms"] < 0.06


@pytest.mark.slow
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


@pytest.mark.slow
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


@pytest.mark.slow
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


def _exact_cross_image(size, crosses, bg=200.0, fg=40.0, blur_px=0.8, ss=16):
    """A render that shares nothing with ceilnav.sim: each pixel's area covered by a cross
    (c (2,), tip-to-tip L, arm width W, angle phi; raw pixels, centres at integers; crosses apart),
    from ss x ss samples at the centres of its sub-pixels, then a Gaussian blur. No noise."""
    w, h = size
    cover = np.zeros((h, w))
    off = (np.arange(ss) + 0.5) / ss - 0.5
    for c, L, W, phi in crosses:
        u0, v0 = (int(np.floor(x - L)) for x in c)
        n = int(2 * L) + 2
        U, V = np.meshgrid((np.arange(u0, u0 + n)[:, None] + off).ravel(),
                           (np.arange(v0, v0 + n)[:, None] + off).ravel())
        x = np.abs((U - c[0]) * np.cos(phi) + (V - c[1]) * np.sin(phi))
        y = np.abs(-(U - c[0]) * np.sin(phi) + (V - c[1]) * np.cos(phi))
        inside = ((x <= L / 2) & (y <= W / 2)) | ((x <= W / 2) & (y <= L / 2))
        cover[v0:v0 + n, u0:u0 + n] += inside.reshape(n, ss, n, ss).mean((1, 3))
    img = cv2.GaussianBlur(bg + (fg - bg) * cover, (0, 0), blur_px)
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


@pytest.mark.slow
@pytest.mark.parametrize("L, W", [(30.0, 3.6), (60.0, 12.0)])
def test_centres_are_unbiased_on_an_independent_render(L, W):
    """Thin (3.6 px arms) and ordinary crosses in an exact area-sampled render, default settings,
    random sub-pixel positions and angles: no bias in u or v. (The candidate mask's opening with
    an even square used to move every candidate by (+1, +1) px; from there two refinement passes
    left thin blurred crosses 0.09 px off, right and down.)"""
    rng = np.random.default_rng(int(L))
    errs = []
    for _ in range(4):
        crosses = [(np.array([80.0 + 160 * i, 120.0 + 240 * j]) + rng.uniform(-0.5, 0.5, 2), L, W,
                    rng.uniform(0, np.pi / 2)) for i in range(4) for j in range(2)]
        det = detect_crosses(_exact_cross_image((640, 480), crosses))
        assert len(det) == len(crosses)
        for c, *_ in crosses:
            errs.append(det.uv[np.argmin(np.hypot(*(det.uv - c).T))] - c)
    e = np.array(errs)  # (32, 2)
    assert np.all(np.abs(e.mean(0)) < 0.01), e.mean(0)
    assert np.sqrt(np.mean(np.sum(e ** 2, 1))) < (0.04 if W < 5 else 0.02)


# ---------------------------------------------------------------- compiled kernels vs numpy
# The numpy forms below are the specifications of ceilnav.detect._kernels (the array code the
# kernels replaced); the kernels must agree to 1e-9 px on candidates of rendered frames.
from ceilnav.detect import _kernels as _dk  # noqa: E402
from ceilnav.detect import candidates as _cand  # noqa: E402
from ceilnav.detect.fitspace import LUT_STEP, FitSpace  # noqa: E402

_Q = np.pi / 2
_BAR_ARM = np.array([[[0, 2], [0, 2]], [[1, 3], [1, 3]]])
_BAR_SIDE = np.array([[[0, 1], [1, 0]], [[0, 1], [1, 0]]])


def _reference_sample(img, pts):
    """Bilinear samples at points (..., 2) = (x, y), the point clamped to the image, NaN -> -10."""
    h, w = img.shape
    p = np.where(np.isnan(pts), -10.0, pts)
    x, y = np.clip(p[..., 0], 0, w - 1), np.clip(p[..., 1], 0, h - 1)
    j, i = np.minimum(x.astype(int), w - 2), np.minimum(y.astype(int), h - 2)
    fx, fy = x - j, y - i
    g = img.astype(float)
    return ((1 - fy) * ((1 - fx) * g[i, j] + fx * g[i, j + 1])
            + fy * ((1 - fx) * g[i + 1, j] + fx * g[i + 1, j + 1]))


def _reference_first_crossing(f, thr):
    below = f < thr[..., None]
    i = np.argmax(below, -1)
    found = below.any(-1) & (i > 0)
    i = np.maximum(i, 1)
    f1 = np.take_along_axis(f, (i - 1)[..., None], -1)[..., 0]
    f2 = np.take_along_axis(f, i[..., None], -1)[..., 0]
    den = np.where(np.abs(f1 - f2) < 1e-6, 1e-6, f1 - f2)
    return i - 1 + np.clip((f1 - thr) / den, 0, 1), found


def _reference_median_rows(x):
    fin = np.isfinite(x)
    cnt = fin.sum(1)
    srt = np.sort(np.where(fin, x, np.inf), 1)
    med = srt[np.arange(len(x)), np.maximum(cnt - 1, 0) // 2]
    return np.where(cnt > 0, med, np.nan)


def _inside(p, shape):
    h, w = shape
    return (p[..., 0] >= 0) & (p[..., 0] <= w - 1) & (p[..., 1] >= 0) & (p[..., 1] <= h - 1)


def _reference_edge_points(img, sign, c, phi, W, L, T, S, min_contrast):
    K = len(c)
    ang = phi[:, None] + _Q * np.arange(4)[None]
    D = np.stack([np.cos(ang), np.sin(ang)], -1)
    N = np.stack([-D[..., 1], D[..., 0]], -1)
    sides = np.array([1.0, -1.0])
    m = 1.5 + 0.15 * W
    t0, t1 = W / 2 + m, np.maximum(L / 2 - m, W / 2 + m + 1.0)
    t = t0[:, None] + (t1 - t0)[:, None] * np.linspace(0, 1, T)[None]
    s_len = 0.9 * W + 2.5
    s = (-0.5 * W + 0.5)[:, None] + s_len[:, None] * np.linspace(0, 1, S)[None]
    base = (c[:, None, None, None, :] + t[:, None, None, :, None] * D[:, :, None, None, :]
            + (sides[None, None, :, None, None] * (W / 2)[:, None, None, None, None])
            * N[:, :, None, None, :])
    out_dir = sides[None, None, :, None] * N[:, :, None, :]
    pts = base[:, :, :, :, None, :] + s[:, None, None, None, :, None] * out_dir[:, :, :, None, None, :]
    f = sign * _reference_sample(img, pts)
    inner, outer = f[..., :3].mean(-1), f[..., -3:].mean(-1)
    idx, found = _reference_first_crossing(f, 0.5 * (inner + outer))
    valid = found & (inner - outer >= min_contrast) & _inside(pts[..., 0, :], img.shape) \
        & _inside(pts[..., -1, :], img.shape)
    s_edge = s[:, 0][:, None, None, None] + idx * (s_len / (S - 1))[:, None, None, None]
    with np.errstate(all="ignore"):
        med = _reference_median_rows(np.where(valid, s_edge, np.nan).reshape(K * 8, T)).reshape(K, 4, 2)
    valid &= np.abs(s_edge - med[..., None]) <= np.maximum(1.5, 0.2 * W)[:, None, None, None]
    E = base + s_edge[..., None] * out_dir[:, :, :, None, :]
    lin = _reference_median_rows(np.where(valid, inner, np.nan).reshape(K, -1))
    lout = _reference_median_rows(np.where(valid, outer, np.nan).reshape(K, -1))
    return E, valid, lin, lout


def _reference_fit_bars(X, valid):
    K, T = X.shape[0], X.shape[3]
    V = valid[:, _BAR_ARM, _BAR_SIDE].reshape(K, 2, 2, 2 * T)
    G = np.where(V[..., None], X[:, _BAR_ARM, _BAR_SIDE].reshape(K, 2, 2, 2 * T, 2), 0.0)
    w = V.astype(float)
    for it in range(3):
        cnt = w.sum(-1)
        mean = np.einsum("kbli,kbliu->kblu", w, G) / np.maximum(cnt, 1)[..., None]
        dG = G - mean[..., None, :]
        C = np.einsum("kbli,kbliu,kbliv->kbuv", w, dG, dG)
        ang_major = 0.5 * np.arctan2(2 * C[..., 0, 1], C[..., 0, 0] - C[..., 1, 1])
        n = np.stack([-np.sin(ang_major), np.cos(ang_major)], -1)
        off = np.einsum("kbu,kblu->kbl", n, mean)
        flip = off[..., 0] < off[..., 1]
        n = np.where(flip[..., None], -n, n)
        off = np.where(flip[..., None], -off, off)
        r = np.einsum("kbu,kbliu->kbli", n, G) - off[..., None]
        if it == 2:
            break
        ra = np.where(w > 0, np.abs(r), np.nan)
        with np.errstate(all="ignore"):
            mad = 1.4826 * _reference_median_rows(ra.reshape(K, -1))
            mad_bar = 1.4826 * _reference_median_rows(ra.reshape(K * 2, -1)).reshape(K, 2)
        fin = lambda x: np.where(np.isfinite(x), x, 1.0)  # noqa: E731
        thr = np.repeat(np.maximum(3 * fin(mad), 0.15)[:, None], 2, 1)
        kept = (V & (np.abs(r) < thr[:, :, None, None])).sum((2, 3))
        weak = kept < 0.25 * np.maximum(V.sum((2, 3)), 1)
        thr = np.where(weak, np.maximum(3 * fin(mad_bar), 0.15), thr)
        w = (V & (np.abs(r) < thr[:, :, None, None])).astype(float)
    return n, off, w.sum(-1), (w * r * r).sum((1, 2, 3))


def _reference_tip_profiles(img, sign, uv, theta, r_min, r_max, R, thr):
    ang = theta[:, None] + _Q * np.arange(4)[None]
    D2 = np.stack([np.cos(ang), np.sin(ang)], -1)
    rr = r_min[:, None] + (r_max - r_min)[:, None] * np.linspace(0, 1, R)[None]
    tp = uv[:, None, None, :] + rr[:, None, :, None] * D2[:, :, None, :]
    ft = sign * _reference_sample(img, tp)
    ti, found = _reference_first_crossing(ft, np.broadcast_to(thr[:, None], (len(uv), 4)))
    half = r_min[:, None] + ti * ((r_max - r_min) / (R - 1))[:, None]
    found &= _inside(uv[:, None, :] + half[..., None] * D2, img.shape)
    cont = ~(ft < thr[:, None, None]).any(-1) & _inside(tp[:, :, -1], img.shape)
    return half, found, cont


def _reference_blob_estimate(roi, dt):
    ys, xs = np.nonzero(roi)
    ty, tx = np.nonzero(dt >= dt.max() - 0.5)
    cx, cy = tx.mean(), ty.mean()
    dx, dy = xs - cx, ys - cy
    a, b = dx * dx - dy * dy, 2 * dx * dy
    r2 = np.maximum(dx * dx + dy * dy, 1e-12)
    phi = (np.arctan2(np.sum(2 * a * b / r2), np.sum((a * a - b * b) / r2)) / 4) % _Q
    c, s = np.cos(phi), np.sin(phi)
    L = float(np.max(np.maximum(np.abs(c * dx + s * dy), np.abs(-s * dx + c * dy)))) * 2 + 1
    return cx, cy, phi, L - np.sqrt(max(L * L - len(xs), 0.0)), L


def _reference_table_bilinear(g, q, step):
    x = np.nan_to_num(q / step, nan=0.0)
    gh, gw = g.shape[:2]
    i0 = np.clip(np.floor(x[:, 1]).astype(int), 0, gh - 2)
    j0 = np.clip(np.floor(x[:, 0]).astype(int), 0, gw - 2)
    fy, fx = (x[:, 1] - i0)[:, None], (x[:, 0] - j0)[:, None]
    return ((1 - fy) * ((1 - fx) * g[i0, j0] + fx * g[i0, j0 + 1])
            + fy * ((1 - fx) * g[i0 + 1, j0] + fx * g[i0 + 1, j0 + 1]))


def _reference_bar_centres(n, off):
    mid = off.mean(-1)
    det = n[:, 0, 0] * n[:, 1, 1] - n[:, 0, 1] * n[:, 1, 0]
    det = np.where(np.abs(det) < 1e-9, 1e-9, det)
    xc = np.stack([(mid[:, 0] * n[:, 1, 1] - mid[:, 1] * n[:, 0, 1]) / det,
                   (n[:, 0, 0] * mid[:, 1] - n[:, 1, 0] * mid[:, 0]) / det], -1)
    alpha = np.arctan2(n[..., 0], -n[..., 1])
    a_mean = np.angle(np.exp(4j * alpha).sum(1)) / 4
    return xc, np.stack([np.cos(a_mean), np.sin(a_mean)], -1), \
        np.abs(quarter_diff(alpha[:, 0], alpha[:, 1])), det


def _reference_arm_lengths(half_px, half, found, cont):
    fin = lambda x: np.where(np.isfinite(x), x, 0.0)  # noqa: E731
    hmed = fin(_reference_median_rows(np.where(found, half_px, np.nan)))
    agree = found & (np.abs(half_px - hmed[:, None]) <= 0.12 * hmed[:, None] + 1.5)
    hraw = fin(_reference_median_rows(np.where(found, half, np.nan)))
    return hmed, agree.sum(1), (agree | cont).sum(1), np.where(found, half, hraw[:, None])


def _reference_pass_scales(d1, d2, cnt, ssr, det, off, inflation, r_cap, ratio_min):
    fin = lambda x, v: np.where(np.isfinite(x), x, v)  # noqa: E731
    scale = np.sqrt(np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]))
    n_in = cnt.sum((1, 2))
    resid = np.sqrt(ssr / np.maximum(n_in, 1)) * scale
    var_mid = 0.25 * (resid[:, None] / scale[:, None]) ** 2 * (1 / np.maximum(cnt[..., 0], 1)
                                                              + 1 / np.maximum(cnt[..., 1], 1))
    sigma = np.sqrt(var_mid.mean(1) / np.maximum(np.abs(det), 0.5)) * scale
    sigma = np.hypot(inflation * sigma, 0.005)
    width = (off[..., 0] - off[..., 1]).mean(1) * scale
    r_max = np.minimum(r_cap, 0.6 * width / ratio_min)
    width = fin(width, 0.0)
    r_min = 0.5 * width + 1.0
    return scale, resid, sigma, width, r_min, fin(np.maximum(r_max, r_min + 1.0), 2.0), n_in


def _reference_pass_checks(uv, theta, reach, n_in, cnt, resid, perp, off, width, hmed, n_agree,
                           n_ends, T, shape, max_resid, perp_max, min_frac, w_range, l_range,
                           r_range, margin):
    frac = n_in / (8 * T)
    ok = (frac >= min_frac) & (cnt.min((1, 2)) >= 3) & (resid <= max_resid) & (perp <= perp_max)
    wf = off[..., 0] - off[..., 1]
    wr = wf[:, 0] / np.where(wf[:, 1] == 0, 1e-9, wf[:, 1])
    ok &= (wr > 0.8) & (wr < 1.25)
    ok &= (n_agree >= 3) | ((n_agree == 2) & (n_ends == 4))
    length = 2 * hmed
    ok &= (width >= 0.8 * w_range[0]) & (width <= 1.2 * w_range[1])
    ok &= (length >= l_range[0]) & (length <= l_range[1])
    ratio = width / np.maximum(length, 1e-9)
    ok &= (ratio >= r_range[0]) & (ratio <= r_range[1])
    ang = theta[:, None] + _Q * np.arange(4)[None]
    D2 = np.stack([np.cos(ang), np.sin(ang)], -1)
    ok &= _inside(uv[:, None, :] + (reach[..., None] + margin) * D2, shape).all(1)
    ok &= np.isfinite(uv).all(1)
    return ok, frac * n_ends / 4


def _kernel_case(seed=40):
    """A rendered frame with a lens and distractors, its candidates perturbed (some far off)."""
    rng, cams = _cams(seed, n=1, distortion=True)
    cam = cams[0]
    fr = random_frame(rng, cam, polarity="dark", n_touching=2, noise_sigma=2.0, blur_px=0.8)
    cfg = DetectorConfig.for_camera(cam, 0.20, 0.04, polarity="dark")
    cand = _cand.find_candidates(255 - fr.image, cfg)
    k = len(cand)
    c = cand.centre + rng.normal(0, 0.7, (k, 2))
    c[0] = [-3.0, 5.0]  # partly outside the image
    phi = cand.phi + rng.normal(0, 0.03, k)
    W = np.clip(cand.width, *cfg.width_px)
    L = np.clip(cand.length, *cfg.arm_length_px)
    return fr.image, cam, cfg, c, phi, W, L


def test_kernels_edge_points_and_bar_fits_match_numpy():
    img, cam, cfg, c, phi, W, L = _kernel_case()
    assert len(c) >= 5
    S = min(int(np.ceil((0.9 * W + 2.5).max() / 0.4)) + 1, 25)
    got = _dk.edge_points(img, -1.0, c, phi, W, L, 10, S, 35.0)
    ref = _reference_edge_points(img, -1.0, c, phi, W, L, 10, S, 35.0)
    assert np.array_equal(got[1], ref[1]) and 0 < got[1].mean() < 1
    assert np.abs(got[0] - ref[0]).max() < 1e-9
    np.testing.assert_allclose(got[2:], ref[2:], atol=1e-9)
    X = FitSpace(cam).to_fit(got[0].reshape(-1, 2)).reshape(got[0].shape)
    fk, fr_ = _dk.fit_bars(X, got[1]), _reference_fit_bars(X, got[1])
    for a, b in zip(fk, fr_):
        np.testing.assert_allclose(a, b, atol=1e-9)
    bk, br = _dk.bar_centres(fk[0], fk[1]), _reference_bar_centres(fk[0], fk[1])
    for a, b in zip(bk, br):
        np.testing.assert_allclose(a, b, atol=1e-9)
    rng = np.random.default_rng(4)
    d1, d2 = rng.normal(0, 1, (2, len(c), 2))
    d1[1] = 0.0  # a degenerate candidate: scale 0
    args = (d1, d2, fk[2], fk[3], bk[3], fk[1], 2.5, 0.6 * cfg.arm_length_px[1], cfg.width_ratio[0])
    with np.errstate(all="ignore"):
        for a, b in zip(_dk.pass_scales(*args), _reference_pass_scales(*args)):
            np.testing.assert_allclose(a, b, atol=1e-9)


def _reference_pass_fit(img, sign, c, phi, W, L, T, S, min_contrast, lut, step, eps):
    """pass_fit as separate kernels and numpy (the former refine._pass, steps 1 and 2)."""
    E, valid, lin, lout = _dk.edge_points(img, sign, c, phi, W, L, T, S, min_contrast)
    X = _reference_table_bilinear(lut, E.reshape(-1, 2), step).reshape(E.shape)
    n, off, cnt, ssr = _dk.fit_bars(X, valid)
    xc, u1, perp, det = _dk.bar_centres(n, off)
    u2 = np.stack([-u1[:, 1], u1[:, 0]], -1)
    P = np.concatenate([xc, xc + eps * u1, xc - eps * u1, xc + eps * u2, xc - eps * u2])
    return P, xc, perp, det, off, cnt, ssr, lin, lout


def _reference_pass_finish(img, sign, raw, xc, perp, det, off, cnt, ssr, lin, lout, lut, step,
                           eps, T, inflation, r_cap, ratio_min, *limits):
    """pass_finish as separate kernels and numpy (the former refine._pass, step 3 and checks):
    its outputs, and the arguments it gives pass_checks."""
    K = len(xc)
    raw = raw.reshape(5, K, 2)
    uv = raw[0]
    d1, d2 = (raw[1] - raw[2]) / (2 * eps), (raw[3] - raw[4]) / (2 * eps)
    theta = symmetric_arm_angle(d1, d2)
    scale, resid, sigma, width, r_min, r_max, n_in = _dk.pass_scales(
        d1, d2, cnt, ssr, det, off, inflation, r_cap, ratio_min)
    R = min(int(np.ceil(np.max(r_max - r_min) / 0.5)) + 2, 64)
    thr = 0.5 * (lin + lout)
    thr = np.where(np.isfinite(thr), thr, 1e9)
    half, found, cont, tip = _dk.tip_profiles(img, sign, uv, theta, r_min, r_max, R, thr)
    tf = _reference_table_bilinear(lut, tip.reshape(-1, 2), step).reshape(K, 4, 2)
    half_px = np.linalg.norm(tf - xc[:, None], axis=-1) * scale[:, None]
    hmed, n_agree, n_ends, reach = _dk.arm_lengths(half_px, half, found, cont)
    checks = (uv, theta, reach, n_in, cnt, resid, perp, off, width, hmed, n_agree, n_ends, T,
              img.shape, *limits)
    ok, score = _dk.pass_checks(*checks)
    return (uv, theta, sigma, score, width, 2 * hmed, ok), checks


def _recorded_passes(monkeypatch, seed, camera=True):
    """(pass_fit args, pass_fit out, pass_finish args, pass_finish out) of a real refinement."""
    from ceilnav.detect.refine import refine

    img, cam, cfg, *_ = _kernel_case(seed)
    calls = {"pass_fit": [], "pass_finish": []}
    for name in calls:
        kernel = getattr(_dk, name)
        monkeypatch.setattr(_dk, name, lambda *a, _k=kernel, _n=name: (
            calls[_n].append((a, _k(*a))), calls[_n][-1][1])[1])
    with np.errstate(all="ignore"):
        refine(img, -1.0, _cand.find_candidates(255 - img, cfg), cfg,
               FitSpace(cam if camera else None))
    monkeypatch.undo()
    return calls


@pytest.mark.parametrize("camera", [True, False])
def test_kernel_passes_match_the_separate_kernels(monkeypatch, camera):
    """pass_fit and pass_finish are the separate kernels and numpy steps composed (1e-9)."""
    calls = _recorded_passes(monkeypatch, 42, camera)
    assert len(calls["pass_fit"]) >= 2 and len(calls["pass_finish"]) == len(calls["pass_fit"])
    with np.errstate(all="ignore"):
        for args, out in calls["pass_fit"]:
            for a, b in zip(out, _reference_pass_fit(*args)):
                np.testing.assert_allclose(a, b, atol=1e-9)
        n_ok = 0
        for args, out in calls["pass_finish"]:
            ref, _ = _reference_pass_finish(*args)
            assert np.array_equal(out[-1], ref[-1])
            for a, b in zip(out[:-1], ref[:-1]):
                np.testing.assert_allclose(a, b, atol=1e-9)
            n_ok += int(out[-1].sum())
    assert n_ok > 0
    # without a camera the fit space is the raw image: the one-cell identity table is exact
    q = np.random.default_rng(1).uniform(-60, 700, (200, 2))
    np.testing.assert_allclose(_dk.table_bilinear(FitSpace().table, q, FitSpace().table_step), q,
                               atol=1e-12)


def test_kernel_angle_and_duplicates_match_numpy():
    rng = np.random.default_rng(11)
    d1, d2 = rng.normal(0, 1, (2, 300, 2))
    d1[0] = 0.0
    with np.errstate(all="ignore"):
        np.testing.assert_allclose(_dk.symmetric_angle(d1, d2), symmetric_arm_angle(d1, d2),
                                   atol=1e-12)
    for t in range(20):
        K = int(rng.integers(1, 12))
        uv = rng.uniform(0, 30, (K, 2))
        score = rng.integers(0, 4, K) / 4.0  # ties
        width = rng.uniform(3, 12, K)
        live = rng.random(K) < 0.8
        assert np.array_equal(_dk.duplicates(uv, score, width, live),
                              _reference_duplicates(uv, score, width, live))


def test_kernel_blobs_and_medians_match_opencv_and_numpy():
    """mask_blobs: the 8-connected components of connectedComponentsWithStats (boxes, areas,
    pixels), their distances, in raster order of their first pixel, which reversed is the order of
    findContours' outer outlines (the candidate search's order before); odd widths, runs at the
    row ends and the tail bytes of the word scan included."""
    img = _kernel_case(41)[0]
    rng = np.random.default_rng(2)
    masks = [(255 - img > 120).astype(np.uint8), np.zeros((5, 13), np.uint8)]
    for t in range(40):
        h, w = rng.integers(1, 60, 2)
        masks.append((rng.random((h, w)) < rng.uniform(0.02, 0.9)).astype(np.uint8))
    n_blobs = 0
    for m in masks:
        box, est, dmax, roi_flat, dt_flat, off = _dk.mask_blobs(m, 1.0, 1.0, np.inf, np.inf)
        n, lab, st, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
        order = np.lexsort(st[1:, :5].T[::-1])
        assert np.array_equal(box[np.lexsort(box.T[::-1])], st[1:][order])
        for i, (x, y, bw, bh, area) in enumerate(box.tolist()):
            roi = roi_flat[off[i]:off[i + 1]].reshape(bh, bw)
            dt = dt_flat[off[i]:off[i + 1]].reshape(bh, bw)
            assert int(roi.sum()) == area and np.array_equal(dt, _cand._dist(roi))
            assert dmax[i] == dt.max()
            ref = [j for j in range(1, n) if tuple(st[j]) == (x, y, bw, bh, area)
                   and np.array_equal(lab[y:y + bh, x:x + bw] == j, roi.astype(bool))]
            assert len(ref) == 1
        first = [np.flatnonzero(roi_flat[off[i]:off[i + 1]])[0] // b[2] * 10000 + b[0]
                 + np.flatnonzero(roi_flat[off[i]:off[i + 1]])[0] % b[2] + b[1] * 10000
                 for i, b in enumerate(box)]
        assert first == sorted(first)  # raster order of the first pixel
        cs, hier = cv2.findContours(m, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
        outer = [cv2.boundingRect(cs[i]) for i in np.flatnonzero(hier[0, :, 3] < 0)] if cs else []
        assert outer == [tuple(b[:4]) for b in box[::-1].tolist()]
        n_blobs += len(box)
    assert n_blobs > 200
    rng = np.random.default_rng(2)
    for t in range(300):  # quickselect: np.sort's lower median, NaN last, ties
        n = int(rng.integers(0, 90))
        b = rng.integers(0, 6, n).astype(float) if t % 2 else rng.normal(size=n)
        if t % 5 == 0 and n:
            b[rng.random(n) < 0.3] = np.nan
        ref_m = np.sort(b)[(n - 1) // 2] if n else np.nan
        np.testing.assert_equal(_dk._lower_median(b.copy(), n), ref_m)


def _reference_duplicates(uv, score, width, live):
    d = np.hypot(*(uv[:, None] - uv[None]).transpose(2, 0, 1))  # (K, K)
    order = np.lexsort((np.arange(len(uv)), -score))  # best first, ties by index
    rank = np.empty(len(uv), int)
    rank[order] = np.arange(len(uv))
    near = (d <= 0.5 * np.fmax(width[:, None], width[None])) & live[None] & live[:, None]
    return (near & (rank[None] < rank[:, None])).any(1)


def test_kernel_checks_match_numpy(monkeypatch):
    """pass_checks on the arguments of real refinement passes, and on perturbed copies."""
    calls = _recorded_passes(monkeypatch, 42)
    with np.errstate(all="ignore"):
        seen = [_reference_pass_finish(*args)[1] for args, _ in calls["pass_finish"]]
    kernel = _dk.pass_checks
    rng = np.random.default_rng(5)
    n_ok = n_all = 0
    for args in seen:
        for scale in (None, 0.97, 1.03):
            a = list(args)
            if scale is not None:  # move width, residual and perpendicularity across their limits
                a[8] = a[8] * scale
                a[5] = rng.uniform(0.0, 0.6, len(a[5]))  # limit 0.4
                a[6] = rng.uniform(0.0, 0.1, len(a[6]))  # limit 0.07
                a[0] = a[0].copy()
                a[0][0] = np.nan
            ok_k, score_k = kernel(*a)
            ok_r, score_r = _reference_pass_checks(*a)
            assert np.array_equal(ok_k, ok_r)
            np.testing.assert_allclose(score_k, score_r, atol=1e-12)
            n_ok, n_all = n_ok + int(ok_k.sum()), n_all + len(ok_k)
    assert 0 < n_ok < n_all


def test_kernels_tips_blobs_and_table_match_numpy():
    img, cam, cfg, c, phi, W, L = _kernel_case(41)
    rng = np.random.default_rng(3)
    r_min = 0.5 * W + 1.0
    r_max = np.maximum(0.6 * L * rng.uniform(0.8, 1.6, len(L)), r_min + 1.0)
    thr = -rng.uniform(80, 160, len(c))
    R = min(int(np.ceil(np.max(r_max - r_min) / 0.5)) + 2, 64)
    got = _dk.tip_profiles(img, -1.0, c, phi, r_min, r_max, R, thr)
    ref = _reference_tip_profiles(img, -1.0, c, phi, r_min, r_max, R, thr)
    assert np.array_equal(got[1], ref[1]) and np.array_equal(got[2], ref[2]) and got[1].any()
    np.testing.assert_allclose(got[0], ref[0], atol=1e-9)
    ang = phi[:, None] + _Q * np.arange(4)[None]
    np.testing.assert_allclose(got[3], c[:, None] + got[0][..., None]
                               * np.stack([np.cos(ang), np.sin(ang)], -1), atol=1e-9)
    half_px = got[0] * rng.uniform(0.8, 1.2, got[0].shape)
    found = got[1] & (rng.random(got[1].shape) < 0.8)
    found[0] = False  # no tip at all
    arms = _dk.arm_lengths(half_px, got[0], found, got[2])
    for a, b in zip(arms, _reference_arm_lengths(half_px, got[0], found, got[2])):
        np.testing.assert_allclose(a, b, atol=1e-9)
    # sampling: inside, on and beyond the border, NaN
    pts = np.r_[rng.uniform(-5, 650, (500, 2)), [[np.nan, 3.0], [639.0, 479.0]]]
    np.testing.assert_allclose(_dk.sample_bilinear(img, pts), _reference_sample(img, pts), atol=1e-9)
    # the fit-space table (built by mrcal) and its interpolation
    fs = FitSpace(cam)
    q = np.r_[rng.uniform(-3, 645, (500, 2)), [[np.nan, 10.0]]]
    np.testing.assert_allclose(fs.to_fit(q), _reference_table_bilinear(fs._lut, q, LUT_STEP),
                               atol=1e-9)
    # blob estimates, on the candidate search's own blobs
    mask = (255 - img > 120).astype(np.uint8)
    n_blobs = 0
    n_est = 0
    for roi, dt, dmax, area, est, x, y in _cand._blobs(mask, 30.0, 5.0):
        ref_roi = _reference_blob(mask, x, y, roi.shape[1], roi.shape[0])
        assert np.array_equal(roi, ref_roi) and area == int(ref_roi.sum())
        assert np.array_equal(dt, _cand._dist(roi)) and dmax == dt.max()
        ref = _reference_blob_estimate(roi, dt)
        np.testing.assert_allclose(_dk.blob_estimate(roi, dt), ref, atol=1e-9)
        bh, bw = roi.shape
        if 0.6 * bh <= bw <= 1.67 * bh:  # estimated: what a lone cross looks like
            np.testing.assert_allclose(est, ref, atol=1e-9)
            n_est += 1
        else:
            assert np.isnan(est).all()
        n_blobs += 1
    assert n_blobs >= 3 and n_est >= 2


def _reference_blob(mask, x, y, bw, bh):
    """The largest 8-connected component of mask[y:y+bh, x:x+bw] whose bounding box is the ROI's."""
    n, lab, st, _ = cv2.connectedComponentsWithStats(np.ascontiguousarray(mask[y:y + bh, x:x + bw]),
                                                     connectivity=8)
    full = [i for i in range(1, n) if tuple(st[i, :4]) == (0, 0, bw, bh)]
    i = max(full, key=lambda i: st[i, 4])
    return (lab == i).astype(np.uint8)


def test_kernel_distances_and_components_match_opencv():
    """chamfer_dt is cv2's 5x5 chamfer on the zero-padded mask, bit for bit; component_estimates
    labels as connectedComponentsWithStats (8-connectivity) and estimates as blob_estimate."""
    rng = np.random.default_rng(7)
    for t in range(60):
        h, w = rng.integers(1, 70, 2)
        m = (rng.random((h, w)) < rng.uniform(0.3, 0.97)).astype(np.uint8)
        if t % 2:
            m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8))
        assert np.array_equal(_dk.chamfer_dt(m), _cand._dist(m))
    img = _kernel_case(41)[0]
    blobs = cv2.dilate((rng.random((90, 120)) < 0.01).astype(np.uint8), np.ones((5, 5), np.uint8))
    masks = [(255 - img > 120).astype(np.uint8), blobs | (rng.random((90, 120)) < 0.2)]
    for m in masks:
        got = _dk.component_estimates(m, 12.0, 2000.0, 4.0, 200.0)
        n, lab, st, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
        ref = []
        for i in range(1, n):
            x, y, bw, bh, area = st[i]
            if 12 <= area <= 2000 and 4 <= max(bw, bh) <= 200:
                roi = (lab[y:y + bh, x:x + bw] == i).astype(np.uint8)
                cx, cy, phi, W, L = _reference_blob_estimate(roi, _cand._dist(roi))
                ref.append((cx + x, cy + y, phi, W, L))
        assert len(ref) >= 3 and got.shape == (len(ref), 5)
        np.testing.assert_allclose(got[np.lexsort(got.T[::-1])], np.array(ref)[np.lexsort(np.array(ref).T[::-1])],
                                   atol=1e-9)
