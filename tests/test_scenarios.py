"""`survey simulate`: scenarios written as drive folders that the tools read, with their truth."""

import numpy as np
import pytest
from click.testing import CliRunner

from ceilnav.formats import read_calib, read_detections, read_drive, read_map, read_poses
from ceilnav.sim.scenarios import SCENARIOS, build_scenario
from cli.survey_cmd import main as survey_main


@pytest.mark.parametrize("name", [s for s in SCENARIOS if s != "board"])
def test_scenarios_are_deterministic_and_stay_under_the_crosses(name):
    a, b = build_scenario(name, seed=3), build_scenario(name, seed=3)
    assert np.array_equal(a.truth, b.truth) and np.array_equal(a.odometry, b.odometry)
    assert np.array_equal(a.scene.crosses, b.scene.crosses)
    lo, hi = a.scene.crosses[:, :2].min(0) - 0.5, a.scene.crosses[:, :2].max(0) + 0.5
    assert np.all((a.truth[:, :2] >= lo) & (a.truth[:, :2] <= hi))
    if name == "multi-height":
        assert len(np.unique(a.scene.z)) == 3
    if name == "relocalization":
        k = a.kidnap_frame
        assert np.hypot(*(a.truth[k, :2] - a.truth[k - 1, :2])) > 0.5  # a jump the wheels missed
        assert np.hypot(*(a.odometry[k, :2] - a.odometry[k - 1, :2])) < 0.2


@pytest.mark.slow
def test_simulate_writes_a_drive_the_localizer_follows(tmp_path):
    out = tmp_path / "bay"
    r = CliRunner().invoke(survey_main, ["simulate", "bay", str(out), "--fps", "1"])
    assert r.exit_code == 0, r.output
    drive = read_drive(out / "drive")
    assert len(drive) > 30 and drive.odometry is not None
    img = drive.load_image(0)
    assert img.shape == (480, 640)
    calib, lmap = read_calib(out / "truth" / "calib.yaml"), read_map(out / "truth" / "map.yaml")
    det = read_detections(out / "truth" / "detections.csv")
    truth = read_poses(out / "truth" / "poses.csv")
    # the truth is consistent: projecting the true map from the true poses gives the truth's pixels
    rows = det.group_by_frame(drive.frame_times)
    ids = {f"L{i:04d}": i for i in range(len(lmap))}
    for i in (0, len(drive) // 2):
        j = [ids[s] for s in det.extra["id"][rows[i]]]
        q, _ = calib.camera.project(truth.xyt[i][None], lmap.xyt[j], calib.camera.depth_of(lmap.z[j]))
        assert np.abs(q - det.uv[rows[i]]).max() < 1e-9
    # the image shows dark crosses where the truth says
    u, v = np.round(det.uv[rows[0][0]]).astype(int)
    assert img[v, u] < 110 < np.median(img)
    # never overwritten without --force
    r = CliRunner().invoke(survey_main, ["simulate", "bay", str(out), "--fps", "1"])
    assert r.exit_code == 2 and "--force" in r.output


def test_unknown_scenario_is_a_one_line_error(tmp_path):
    r = CliRunner().invoke(survey_main, ["simulate", "castle", str(tmp_path / "x")])
    assert r.exit_code == 2 and "castle" in r.output and "bay" in r.output
