"""survey solve --refine-calib on simulated buildings, against the simulator's true camera.

The survey starts from a calibration off by realistic amounts (k by 0.3 %, the mount offset by
about 1 cm, its yaw by 0.3 degrees, the principal point by 3 px, with a lens that has
distortion), with anchors at the building's corners. Detections come straight from the true
camera (ceilnav.sim.detections), odometry drifts (0.5 % scale error, not modelled).
"""

import numpy as np
import pytest
from click.testing import CliRunner
from scipy.spatial import cKDTree

from ceilnav.model.angles import quarter_diff
from ceilnav.model.calib_params import camera_from_params, params_from_camera
from ceilnav.model.camera import Camera, Mount
from ceilnav.formats import Detections, Map, read_calib, write_calib, write_detections, write_map
from ceilnav.model.odometry import OdometryNoise
from ceilnav.sim.detections import simulate_detections
from ceilnav.sim.odometry import simulate_odometry
from ceilnav.sim.trajectory import DriveBuilder
from ceilnav.sim.world import jittered_grid
from survey.solve import SurveyOptions, solve_survey
from survey.solve.refine_calib import SURVEY_NAMES

TRUE = Camera("LENSMODEL_OPENCV5", [600.0, 600.0, 320.0, 240.0, -0.2, 0.05, 0.0, 0.0, 0.0],
              (640, 480), mount=Mount(0.1, 0.02, 0.3), h_m=2.5)
P_TRUE = params_from_camera(TRUE)
START = camera_from_params(TRUE, False, {
    "f_px": 600.0 * 1.003, "cx": 323.0, "cy": 237.0, "mount.x": 0.1 + 0.008,
    "mount.y": 0.02 - 0.006, "mount.theta": 0.3 + np.radians(0.3)})
SIGMA_PX, SIGMA_TH = 0.2, np.radians(0.3)
OPTS = SurveyOptions(sigma_px=SIGMA_PX, sigma_theta=SIGMA_TH, refine_calib=True)
ANCHORS = [0, 8, 54, 62]  # the corners of the 9 x 7 grid


def simulate(seed, truth, xyt):
    rng = np.random.default_rng(seed)
    odo = simulate_odometry(truth, rng, OdometryNoise(), scale_error=0.005)
    det = simulate_detections(TRUE, truth, xyt, rng, sigma_px=SIGMA_PX, sigma_theta=SIGMA_TH)
    return odo, det


def commissioning_drive(fps=5.0):
    """Lanes 1.2 m apart over 10 x 8 m, with a full turn in place at both ends of lanes 1, 4
    and 7 (the turns determine where the camera sits on the robot)."""
    b = DriveBuilder([0.5, 0.5, 0.0], fps)
    for i in range(7):
        y = 0.5 + 1.2 * i
        xs = (0.5, 10.5) if i % 2 == 0 else (10.5, 0.5)
        b.drive_to(xs[0], y)
        if i % 3 == 0:
            b.rotate(2 * np.pi)
        b.drive_to(xs[1], y)
        if i % 3 == 0:
            b.rotate(2 * np.pi)
    return b.build()


def building(seed):
    """A 9 x 7 grid of crosses 1.2 m apart and the commissioning drive under it."""
    xyt = jittered_grid(np.random.default_rng(100 + seed), 9, 7, 1.2, 0.2, origin=(1.0, 1.0))
    truth = commissioning_drive()
    return (xyt, truth) + simulate(seed, truth, xyt)


def survey(odo, det, anchors, options=OPTS):
    return solve_survey(odo, START, det.frame, det.uv, det.theta, anchors=anchors,
                        options=options)


def map_errors(res, xyt, det):
    """(position RMS mm, orientation RMS deg) of the crosses seen >= 3 times, no alignment."""
    seen = np.bincount(det.landmark[det.landmark >= 0], minlength=len(xyt)) >= 3
    est = res.map.xyt[:len(res.landmark_n_obs)]
    _, i = cKDTree(est[:, :2]).query(xyt[seen, :2])
    e_xy = est[i, :2] - xyt[seen, :2]
    e_t = quarter_diff(est[i, 2], xyt[seen, 2])
    return 1e3 * np.sqrt(np.mean(np.sum(e_xy ** 2, 1))), np.degrees(np.sqrt(np.mean(e_t ** 2)))


@pytest.fixture(scope="module")
def runs():
    out = []
    for seed in (0, 1, 2):
        xyt, truth, odo, det = building(seed)
        anchors = Map.from_arrays(xyt[ANCHORS], ids=[f"A{k}" for k in range(len(ANCHORS))])
        out.append((xyt, det, survey(odo, det, anchors)))
    return out


def effective_offset_error(cam) -> float:
    """Largest robot-frame error (m) of a cross at h_m seen at pixels over the image."""
    w, h = TRUE.image_size
    q = np.stack(np.meshgrid(np.linspace(60, w - 60, 5), np.linspace(60, h - 60, 4)), -1)
    q = q.reshape(-1, 2)
    th = np.zeros(len(q))
    p_true = TRUE.ceiling_points(TRUE.unproject(q, th))
    p_est = cam.ceiling_points(cam.unproject(q, th))
    return float(np.hypot(*(p_est - p_true).T).max())


def errors(cal) -> dict:
    p = params_from_camera(cal.camera)
    return {n: p[n] - P_TRUE[n] for n in cal.estimated}


@pytest.mark.slow
def test_every_parameter_is_determined_and_near_the_truth(runs):
    for _, _, res in runs:
        cal = res.calibration
        assert cal.not_observable == {} and cal.estimated == list(SURVEY_NAMES)
        e = errors(cal)
        for n in cal.estimated:
            assert abs(e[n]) <= 4 * cal.sigmas[n], (n, e[n], cal.sigmas[n])
        assert abs(cal.camera.k_px_per_m / TRUE.k_px_per_m - 1) <= 5e-4
        # the mount offset alone trades off with the principal point and the tilt (one ceiling
        # height: only the lens distortion separates them), so its sigma is ~1 mm; what the
        # localizer uses -- where a cross seen at a pixel is on the robot -- is within 1 mm
        assert effective_offset_error(cal.camera) <= 1e-3
        assert abs(np.degrees(e["mount.theta"])) <= 0.02
        # the start was far outside: the refinement did the work
        assert abs(START.k_px_per_m / TRUE.k_px_per_m - 1) > 5 * 5e-4
        assert cal.cost_after <= cal.cost_before
        assert cal.passes[0]["rms_px"][1] < cal.passes[0]["rms_px"][0]


@pytest.mark.slow
def test_reported_sigmas_match_the_errors_over_seeds(runs):
    z = np.concatenate([[errors(res.calibration)[n] / res.calibration.sigmas[n]
                         for n in res.calibration.estimated] for _, _, res in runs])
    assert 0.5 <= np.sqrt(np.mean(z ** 2)) <= 2.0, z


@pytest.mark.slow
def test_map_is_within_the_survey_accuracy(runs):
    for xyt, det, res in runs:
        pos_mm, deg = map_errors(res, xyt, det)
        assert pos_mm <= 3.0 and deg <= 0.1, (pos_mm, deg)
        assert res.rms_px < 1.5 * SIGMA_PX * np.sqrt(2)
        assert "calibration refined" in res.summary()


def straight_drive(seed=3):
    """Two rows of crosses and one straight drive between them: no rotation at all."""
    xyt = jittered_grid(np.random.default_rng(seed), 9, 2, 1.2, 0.1, origin=(1.0, 1.0))
    truth = DriveBuilder([0.3, 1.6, 0.0], fps=5).drive_to(11.0, 1.6).build()
    return (xyt, truth) + simulate(seed, truth, xyt)


@pytest.mark.slow
def test_a_drive_without_rotation_reports_the_mount_offset_not_observable():
    xyt, truth, odo, det = straight_drive()
    assert np.ptp(truth[:, 2]) == 0.0
    anchors = Map.from_arrays(xyt[[0, 8, 9, 17]])
    res = survey(odo, det, anchors)
    cal = res.calibration
    assert {"mount.x", "mount.y"} <= set(cal.not_observable)
    assert "turn" in cal.not_observable["mount.x"]
    for n in ("mount.x", "mount.y"):  # kept at the given value, not a wrong estimate
        assert cal.values[n] == params_from_camera(START)[n] and cal.sigmas[n] is None
    assert "mount.theta" in cal.estimated  # the yaw needs translation, not rotation


@pytest.mark.slow
def test_cli_writes_the_refined_calibration(tmp_path):
    import cv2

    from ceilnav.formats import write_drive
    from cli.survey_cmd import main

    xyt, truth, odo, det = straight_drive()
    t = 0.2 * np.arange(len(truth))
    drive = tmp_path / "drive"
    drive.mkdir()
    _, png = cv2.imencode(".png", np.zeros((4, 4), np.uint8))
    (drive / "f.png").write_bytes(png.tobytes())
    write_drive(drive, t, ["f.png"] * len(t), np.c_[t, odo])
    write_calib(tmp_path / "calib.yaml", START, sigmas={"h_m": 0.004})
    write_detections(tmp_path / "det.csv", Detections(t[det.frame], det.uv, det.theta))
    write_map(tmp_path / "anchors.yaml", Map.from_arrays(xyt[[0, 8, 9, 17]]))
    cfg = tmp_path / "survey.yaml"
    cfg.write_text("format: ceilnav.survey-config\nversion: 1\nsolve:\n  refine_calib: true\n")
    args = ["solve", "--drive", str(drive), "--calib", str(tmp_path / "calib.yaml"),
            "--detections", str(tmp_path / "det.csv"), "--anchors", str(tmp_path / "anchors.yaml"),
            "-o", str(tmp_path / "map.yaml"), "--calib-out", str(tmp_path / "refined.yaml"),
            "--sigma-px", str(SIGMA_PX), "--sigma-theta-deg", "0.3", "--config", str(cfg)]
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 0, r.output
    assert "calibration refined" in r.output and "refined.yaml" in r.output
    cal = read_calib(tmp_path / "refined.yaml")
    assert cal.sigmas["h_m"] == 0.004  # not refined: the given sigma stays
    assert cal.sigmas["mount.theta"] > 0 and cal.sigmas["k_px_per_m"] > 0
    assert "mount.x" in cal.extra["not_observable"]
    assert cal.camera.mount.x == START.mount.x  # kept
    assert abs(cal.k_px_per_m / TRUE.k_px_per_m - 1) < 5e-4
    assert cal.extra["refined_by"]["tool"] == "survey solve --refine-calib"
    r = CliRunner().invoke(main, args)  # the outputs exist now
    assert r.exit_code == 2 and "--force" in r.output
    r = CliRunner().invoke(main, args[:-2] + ["--calib-out", str(tmp_path / "x.yaml")])
    assert r.exit_code == 2 and "--refine-calib" in r.output
