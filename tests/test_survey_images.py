"""End to end on rendered images: simulate the 'building' drive, detect with the real detector,
``survey solve`` with four anchors, compare the map with the simulator's truth.

Kept fast like tests/test_localize_images.py: the scenario at 1 frame per second (a few hundred
640 x 480 frames). The map is in the anchors' frame, so it is compared with the truth directly.
"""

import numpy as np
import pytest
from click.testing import CliRunner
from scipy.spatial import cKDTree

from ceilnav.model.angles import quarter_diff
from ceilnav.formats import Map, read_map, write_map
from ceilnav.sim.scenarios import build_scenario, write_scenario
from cli.survey_cmd import main as survey_main

ANCHORS = [0, 7, 40, 47]  # the corners of the 8 x 6 grid


@pytest.fixture(scope="module")
def building(tmp_path_factory):
    out = tmp_path_factory.mktemp("building")
    scn = build_scenario("building", seed=3, fps=1.0)
    write_scenario(scn, out, seed=3)
    return out, scn


@pytest.mark.slow
def test_survey_solve_on_rendered_drive_finds_every_cross_within_3_mm(building, tmp_path):
    out, scn = building
    truth = scn.scene.crosses  # (M, 3)
    anchors = tmp_path / "anchors.yaml"
    write_map(anchors, Map.from_arrays(truth[ANCHORS], ids=[f"A{i}" for i in ANCHORS]))
    map_path = tmp_path / "map.yaml"
    r = CliRunner().invoke(survey_main, [
        "solve", "--drive", str(out / "drive"), "--calib", str(out / "truth" / "calib.yaml"),
        "--detector-config", "sample_configs/detector.yaml", "--anchors", str(anchors),
        "-o", str(map_path)])
    assert r.exit_code == 0, r.output
    est = read_map(map_path).xyt  # (K, 3)
    # every true cross found, once; no cross without a true one under it
    d_truth, i_est = cKDTree(est[:, :2]).query(truth[:, :2])
    d_est, _ = cKDTree(truth[:, :2]).query(est[:, :2])
    assert len(est) == len(truth), (len(est), len(truth))
    assert np.all(d_truth < 0.05) and np.all(d_est < 0.05)
    assert len(np.unique(i_est)) == len(truth)
    # accuracy in the anchors' frame, no alignment
    e_xy = est[i_est, :2] - truth[:, :2]
    e_th = quarter_diff(est[i_est, 2], truth[:, 2])
    assert np.sqrt(np.mean(np.sum(e_xy ** 2, 1))) <= 0.003  # position RMS at most 3 mm
    assert np.degrees(np.sqrt(np.mean(e_th ** 2))) <= 0.1  # orientation RMS at most 0.1 deg
