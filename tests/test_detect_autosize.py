"""Detector settings measured on a drive's own frames (ceilnav.detect.autosize), against truth."""

import numpy as np
import pytest

from ceilnav.detect import DetectorConfig, detect_crosses
from ceilnav.detect.autosize import sample_frames, sized_config
from ceilnav.sim.frames import match, random_camera, random_frame


def _drive(seed, polarity, n=16):
    rng = np.random.default_rng(seed)
    cam = random_camera(rng, (640, 480), distortion=True, mirrored=bool(seed % 2), tilt_deg=2.0,
                        hfov_deg=(50.0, 70.0))
    frames = [random_frame(rng, cam, polarity=polarity, n_touching=int(rng.integers(0, 3)),
                           step=i % 5 == 0, blur_px=rng.uniform(0.5, 1.2),
                           noise_sigma=rng.uniform(1.0, 3.0), vignetting=rng.uniform(0.0, 0.3))
              for i in range(n)]
    return cam, frames


def _score(frames, cfg, cam):
    n_true = n_found = n_false = 0
    for fr in frames:
        m = match(fr, detect_crosses(fr.image, cfg, camera=cam))
        n_true, n_found, n_false = n_true + m.n_true, n_found + m.n_found, n_false + m.n_false
    return n_found / n_true, n_false


@pytest.mark.slow
@pytest.mark.parametrize("seed, polarity", [(1, "dark"), (2, "bright")])
def test_sizes_measured_on_the_drive_find_what_the_calibrated_sizes_find(seed, polarity):
    """Sized on 12 of 16 frames: the polarity found, ranges about the true crosses' (0.20 m by
    0.04 m, DetectorConfig.for_camera), recall as good as with those and no false crosses, where
    the wide defaults miss some (crosses merged with lights the wide top-hat keeps)."""
    cam, frames = _drive(seed, polarity)
    sized, n = sized_config([frames[i].image for i in sample_frames(len(frames))], camera=cam)
    truth = DetectorConfig.for_camera(cam, 0.20, 0.04)
    assert n >= 30 and sized.polarity == polarity
    mid = np.mean(truth.arm_length_px)
    assert sized.arm_length_px[0] < mid < sized.arm_length_px[1]
    assert sized.arm_length_px[1] / sized.arm_length_px[0] < 3.0  # the defaults': 13
    assert sized.width_ratio[0] < 0.2 < sized.width_ratio[1]
    recall, n_false = _score(frames, sized, cam)
    recall_truth, _ = _score(frames, truth, cam)
    recall_default, _ = _score(frames, DetectorConfig(), cam)
    assert n_false == 0
    assert recall >= 0.98 and recall >= recall_truth - 0.01, (recall, recall_truth)
    assert recall > recall_default, (recall, recall_default)


def test_too_few_crosses_keep_the_base_settings():
    blank = np.full((480, 640), 180, np.uint8)
    base = DetectorConfig(threshold_offset=25.0)
    assert sized_config([blank] * 3, base=base) == (base, 0)


class _Frames:
    """The two things config_for_drive asks of a drive: its length and its frames."""

    def __init__(self, images):
        self.images = images

    def __len__(self):
        return len(self.images)

    def load_image(self, i):
        return self.images[i]


@pytest.mark.slow
@pytest.mark.parametrize("W", [27.0, 4.8])  # arms 0.45 and 0.08 of the length
def test_crosses_outside_the_default_shapes_are_measured_by_the_wide_search(W):
    """Fat and thin crosses (independent exact renders, noise 2 grey levels) that the defaults'
    width ratios (0.12 to 0.35) do not admit: config_for_drive falls back on the wide search, and
    the settings it measures find every cross, none false, centres within 0.05 px."""
    from test_detect import _exact_cross_image

    from ceilnav.detect.drive import config_for_drive

    rng = np.random.default_rng(int(W))
    frames, truth = [], []
    for _ in range(12):
        crosses = [(np.array([80.0 + 160 * i, 120.0 + 240 * j]) + rng.uniform(-3, 3, 2), 60.0, W,
                    rng.uniform(0, np.pi / 2)) for i in range(4) for j in range(2)]
        img = _exact_cross_image((640, 480), crosses).astype(float) + rng.normal(0, 2, (480, 640))
        frames.append(np.clip(np.round(img), 0, 255).astype(np.uint8))
        truth.append(np.array([c for c, *_ in crosses]))
    assert len(detect_crosses(frames[0])) == 0  # the defaults see none of them
    cfg, n = config_for_drive(_Frames(frames))
    assert n == 96 and cfg.polarity == "dark"
    for img, c in zip(frames, truth):
        det = detect_crosses(img, cfg)
        assert len(det) == len(c)
        d = np.hypot(*(det.uv[:, None] - c[None]).transpose(2, 0, 1)).min(0)
        assert np.all(d < 0.05), d


def test_a_drive_without_crosses_keeps_the_defaults():
    from ceilnav.detect.drive import config_for_drive

    blank = [np.full((480, 640), 180, np.uint8)] * 4
    assert config_for_drive(_Frames(blank)) == (DetectorConfig(), 0)
