"""calib ceiling on rendered images: simulate a bay, detect the crosses, calibrate, compare."""

import mrcal
import numpy as np
import pytest
from click.testing import CliRunner

from ceilnav.model.angles import wrap_pi
from ceilnav.formats import read_calib
from ceilnav.sim.scenarios import build_scenario, write_scenario
from cli.calib_cmd import main as calib_main
from cli.survey_cmd import main as survey_main


@pytest.mark.slow
@pytest.mark.parametrize("mirrored", [True])
def test_calib_ceiling_on_a_rendered_bay(tmp_path, mirrored):
    scn = build_scenario("bay", seed=4, fps=5.0, mirrored=mirrored)
    write_scenario(scn, tmp_path, seed=4)
    truth = scn.camera
    lens = tmp_path / "lens.cameramodel"  # what `calib intrinsics` would have given
    mrcal.cameramodel(intrinsics=(truth.lensmodel, truth.intrinsics),
                      imagersize=truth.image_size).write(str(lens))
    det = tmp_path / "det.csv"
    r = CliRunner().invoke(survey_main, ["detect", "--drive", str(tmp_path / "drive"),
                                         "--detector-config", "sample_configs/detector.yaml",
                                         "--calib", str(tmp_path / "truth" / "calib.yaml"),
                                         "-o", str(det)])
    assert r.exit_code == 0, r.output
    out = tmp_path / "calib.yaml"
    r = CliRunner().invoke(calib_main, ["ceiling", "--drive", str(tmp_path / "drive"), "--map",
                                        str(tmp_path / "truth" / "map.yaml"), "--intrinsics",
                                        str(lens), "--detections", str(det), "-o", str(out)])
    assert r.exit_code == 0, r.output
    cam = read_calib(out).camera
    assert cam.mirrored == mirrored
    assert abs(cam.k_px_per_m / truth.k_px_per_m - 1) < 5e-4
    assert abs(cam.h_m / truth.h_m - 1) < 2e-3
    assert np.hypot(cam.mount.x - truth.mount.x, cam.mount.y - truth.mount.y) < 0.002
    assert abs(np.degrees(wrap_pi(cam.mount.theta - truth.mount.theta))) < 0.05
