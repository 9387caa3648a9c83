"""survey report on a detection-level simulated building with truth, through the CLI.

The map is an anchored survey of the building (so in the truth's frame) with one cross moved by
5 cm: the runtime localizer gates that cross out of its update, so the poses stay within a few
millimetres of the truth, and that cross alone shows pixel residuals of several pixels (5 cm at
2.5 m with f = 600 px is 12 px) while the others stay at the simulated 0.2 px noise.
"""

import re

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from ceilnav.model.camera import Camera, Mount
from ceilnav.formats import (Detections, Map, Poses, write_calib, write_detections, write_drive,
                             write_map, write_poses)
from ceilnav.model.odometry import OdometryNoise
from ceilnav.infra.report_html import HtmlReport
from ceilnav.sim.detections import simulate_detections
from ceilnav.sim.odometry import simulate_odometry
from ceilnav.sim.trajectory import lawnmower
from ceilnav.sim.world import jittered_grid
from cli.survey_cmd import main as survey_main
from survey.report.flags import flag_landmarks
from survey.solve import SurveyOptions, solve_survey

CAM = Camera("LENSMODEL_OPENCV5", [600.0, 600.0, 320.0, 240.0, -0.2, 0.05, 0.0, 0.0, 0.0],
             (640, 480), mount=Mount(0.1, 0.02, 0.3), h_m=2.5)
SIGMA_PX, SIGMA_TH = 0.2, np.radians(0.3)
FPS = 5.0
ANCHORS = [0, 8, 54, 62]  # the corners of the 9 x 7 grid
MOVED = 31  # a cross in the middle of the building


@pytest.fixture(scope="module")
def building(tmp_path_factory):
    """Files of a simulated building: drive/, truth/poses.csv, det.csv, calib.yaml, map.yaml
    (surveyed, anchored, one cross moved 5 cm in x); returns (folder, moved id)."""
    root = tmp_path_factory.mktemp("building")
    rng = np.random.default_rng(3)
    xyt = jittered_grid(rng, 9, 7, 1.2, 0.2, origin=(1.0, 1.0))
    truth = lawnmower((0.5, 0.5), (10.0, 8.0), 1.2, fps=FPS)
    odo = simulate_odometry(truth, rng, OdometryNoise(), scale_error=0.005)
    det = simulate_detections(CAM, truth, xyt, rng, sigma_px=SIGMA_PX, sigma_theta=SIGMA_TH,
                              false_rate=0.02)
    t = np.arange(len(truth)) / FPS
    sv = solve_survey(odo, CAM, det.frame, det.uv, det.theta, frame_times=t,
                      anchors=Map.from_arrays(xyt[ANCHORS]),
                      options=SurveyOptions(sigma_px=SIGMA_PX, sigma_theta=SIGMA_TH))
    lmap = sv.map
    j = int(np.argmin(np.linalg.norm(lmap.xyt[:, :2] - xyt[MOVED, :2], axis=1)))
    lmap.xyt[j, 0] += 0.05
    write_map(root / "map.yaml", lmap)
    drive = root / "drive"
    (drive / "frames").mkdir(parents=True)
    ok, png = cv2.imencode(".png", np.full((1, 1), 255, np.uint8))
    names = [f"frames/{i:05d}.png" for i in range(len(t))]
    for n in names:
        (drive / n).write_bytes(png.tobytes())
    write_drive(drive, t, names, np.c_[t, odo])
    (root / "truth").mkdir()
    write_poses(root / "truth" / "poses.csv",
                Poses(t, truth, ["ok"] * len(t), np.zeros((len(t), 3, 3))))
    write_detections(root / "det.csv", Detections(t[det.frame], det.uv, det.theta))
    write_calib(root / "calib.yaml", CAM)
    return root, lmap.ids[j]


def _args(root, out="report"):
    return ["report", str(root / "map.yaml"), "--drive", str(root / "drive"), "--calib",
            str(root / "calib.yaml"), "--detections", str(root / "det.csv"), "-o",
            str(root / out)]


@pytest.fixture(scope="module")
def report(building):
    root, moved = building
    res = CliRunner().invoke(survey_main, _args(root))
    assert res.exit_code == 0, res.output
    return root / "report", res.output, moved


@pytest.mark.slow
def test_report_writes_the_page_and_the_plots(report):
    out, text, _ = report
    for name in ("map.png", "residuals.png", "observations.png", "relocalization.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert (out / name).stat().st_size > 10_000
    page = (out / "report.html").read_text()
    assert page.count("data:image/png;base64,") == 4
    assert "report.html" in text


@pytest.mark.slow
def test_relocalization_against_truth(report):
    _, text, _ = report
    m = re.search(r"relocalization: (\d+) frames, (\d+) ok, (\d+) ambiguous, (\d+) lost", text)
    n, ok, amb, lost = map(int, m.groups())
    assert ok >= 0.98 * n and ok + amb + lost == n
    m = re.search(r"position RMS ([\d.]+) mm \(max ([\d.]+)\), heading RMS ([\d.]+) deg", text)
    rms_mm, max_mm, head_deg = map(float, m.groups())
    assert rms_mm < 2.0 and max_mm < 6.0 and head_deg < 0.1


@pytest.mark.slow
def test_only_the_moved_cross_is_flagged(report):
    out, text, moved = report
    assert re.search(r"flagged crosses \(1\): (\S+) \(high_residual\)", text).group(1) == moved
    page = (out / "report.html").read_text()
    flagged_table = page.split("<h2>Flagged crosses</h2>")[1].split("<h2>")[0]
    assert f"<td>{moved}</td>" in flagged_table
    assert len(re.findall(r"<td>L\d{4}</td>", flagged_table)) == 1


@pytest.mark.slow
def test_html_is_self_contained(report):
    page = (report[0] / "report.html").read_text()
    srcs = re.findall(r'src\s*=\s*"([^"]*)"', page)
    assert srcs and all(s.startswith("data:image/png;base64,") for s in srcs)
    assert "<script" not in page and "<link" not in page and "http" not in page


def test_html_writer_refuses_to_overwrite(tmp_path):
    rep = HtmlReport("t", inputs={"x": "<y>"})
    rep.table(["a", "b"], [[1, 0.5]])
    rep.write(tmp_path)
    assert "&lt;y&gt;" in (tmp_path / "report.html").read_text()
    with pytest.raises(Exception, match="exists"):
        rep.write(tmp_path)


def test_flag_rules_keep_the_maps_own_flags():
    rms = np.array([0.2, 0.3, np.nan, 0.25])
    f = flag_landmarks(["A", "B", "C", "D"], rms, np.array([40, 30, 0, 2]),
                       np.array([40, 30, 0, 20]), {"C": ["existing", "unseen"]})
    assert f == {"C": ["existing", "unseen"], "D": ["few_observations"]}


@pytest.mark.slow
def test_bad_inputs_are_one_line_errors(building, report, tmp_path):
    root, _ = building
    runner = CliRunner()
    args = _args(root, out=str(tmp_path / "r"))
    args[1] = str(tmp_path / "missing.yaml")
    res = runner.invoke(survey_main, args)
    assert res.exit_code != 0 and "missing.yaml" in res.output
    assert len(res.output.strip().splitlines()) == 1
    again = runner.invoke(survey_main, _args(root))  # the fixture's report exists: no --force
    assert again.exit_code != 0 and "--force" in again.output
    assert len(again.output.strip().splitlines()) == 1
