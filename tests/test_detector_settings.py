"""The detector's settings file: the sample loads, sizes in metres follow the camera, typos fail."""

from pathlib import Path

import pytest

from ceilnav.model.camera import Camera, Mount
from ceilnav.detect.settings import config_to_settings, read_detector_config
from ceilnav.errors import FormatError

SAMPLE = Path(__file__).parent.parent / "sample_configs" / "detector.yaml"
CAM = Camera.pinhole(450.0, 320.0, 240.0, (640, 480), mount=Mount(z=0.3), h_m=2.5)


def test_sample_with_a_camera_gives_pixel_ranges_around_the_true_size():
    cfg = read_detector_config(SAMPLE, CAM)
    lo, hi = cfg.arm_length_px
    assert lo < 0.25 * 450 / 2.5 < hi  # 45 px crosses on this camera
    assert config_to_settings(cfg)["arm_length_px"] == (lo, hi)


def test_sizes_in_metres_need_a_camera_and_typos_are_errors(tmp_path):
    with pytest.raises(FormatError, match="calib"):
        read_detector_config(SAMPLE, None)
    bad = tmp_path / "det.yaml"
    bad.write_text("format: ceilnav.detector-config\nversion: 1\nthreshold_ofset: 3\n")
    with pytest.raises(FormatError, match="threshold_ofset"):
        read_detector_config(bad)


def test_dump_reads_back_to_the_same_settings(tmp_path):
    from ceilnav.detect.settings import dump_detector_config

    cfg = read_detector_config(SAMPLE, CAM)
    f = tmp_path / "printed.yaml"
    f.write_text(dump_detector_config(cfg))
    assert read_detector_config(f) == cfg  # pixel ranges: no camera needed to read it back


@pytest.mark.parametrize("line,parts", [
    ("polarity: grey", ["polarity", "one of dark, bright, auto", "'grey'"]),
    ("arm_length_px: [24]", ["arm_length_px", "a list of 2"]),
    ("arm_length_px: [24, -3]", ["arm_length_px[1]", "> 0"]),
    ("min_contrast: .nan", ["min_contrast", "finite"]),
    ("arm_length_m: 0.2", ["arm_length_m", "arm_width_m"]),  # one of the two sizes only
    ("width_ratio: [0.5, 0.2]", ["consistent detector settings"]),
])
def test_bad_values_name_the_file_and_the_key(tmp_path, line, parts):
    bad = tmp_path / "det.yaml"
    bad.write_text(f"format: ceilnav.detector-config\nversion: 1\n{line}\n")
    with pytest.raises(FormatError) as e:
        read_detector_config(bad, CAM)
    msg = str(e.value)
    assert msg.startswith(str(bad)) and "\n" not in msg
    for p in parts:
        assert p in msg, (p, msg)
