"""The survey with the calibration that `calib ceiling` found on a simulated bay (not the true
one), over more seeds than the demo test's: every cross, no false ones, millimetres, honest."""

import pytest

from cli.demo import run_demo


@pytest.mark.slow
@pytest.mark.parametrize("seed", [2, 3])
def test_survey_with_a_calibrated_camera_over_seeds(seed, tmp_path):
    res = run_demo(tmp_path, seed=seed)
    assert res.value("crosses found").startswith("96 of 96 (0 extra)")
    assert float(res.value("position RMS (no alignment)").split()[0]) < 3.0  # mm, anchors' frame
    assert float(res.value("orientation RMS").split()[0]) < 0.1  # deg
    assert 1.0 < float(res.value("covariance NEES (3 = honest)")) < 6.0
    assert float(res.value("position RMS").split()[0]) < 3.0  # mm, localization on that map
