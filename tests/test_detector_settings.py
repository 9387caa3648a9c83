"""The detector's settings file: the sample loads, sizes in metres follow the camera, typos fail."""

from pathlib import Path

import pytest

from ceilnav.model.camera import Camera, Mount
from ceilnav.detect.settings import config_to_dict, read_detector_config
from ceilnav.errors import FormatError

SAMPLE = Path(__file__).parent.parent / "sample_configs" / "detector.yaml"
CAM = Camera.pinhole(450.0, 320.0, 240.0, (640, 480), mount=Mount(z=0.3), h_m=2.5)


def test_sample_with_a_camera_gives_pixel_ranges_around_the_true_size():
    cfg = read_detector_config(SAMPLE, CAM)
    lo, hi = cfg.arm_length_px
    assert lo < 0.25 * 450 / 2.5 < hi  # 45 px crosses on this camera
    assert config_to_dict(cfg)["arm_length_px"] == [lo, hi]


def test_sizes_in_metres_need_a_camera_and_typos_are_errors(tmp_path):
    with pytest.raises(FormatError, match="calib"):
        read_detector_config(SAMPLE, None)
    bad = tmp_path / "det.yaml"
    bad.write_text("format: ceilnav.detector-config\nversion: 1\nthreshold_ofset: 3\n")
    with pytest.raises(FormatError, match="threshold_ofset"):
        read_detector_config(bad)
