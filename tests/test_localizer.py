"""The runtime localizer on simulated drives, against the simulator's truth."""

import numpy as np
import pytest

from ceilnav.model.angles import wrap_pi
from ceilnav.model.camera import Camera, Mount
from ceilnav.localize.localizer import Localizer, LocalizerConfig
from ceilnav.model.odometry import OdometryNoise
from ceilnav.sim.detections import simulate_detections
from ceilnav.sim.kidnap import kidnap
from ceilnav.sim.odometry import simulate_odometry
from ceilnav.sim.trajectory import DriveBuilder, lawnmower
from ceilnav.sim.world import jittered_grid

CAM = Camera("LENSMODEL_OPENCV5", [600.0, 600.0, 320.0, 240.0, -0.2, 0.05, 0.0, 0.0, 0.0],
             (640, 480), mount=Mount(0.1, 0.02, 0.3), h_m=2.5)
SIGMA_PX, SIGMA_TH = 0.2, np.radians(0.3)
NOISE = OdometryNoise()
CONFIG = LocalizerConfig(sigma_px=SIGMA_PX, sigma_theta=SIGMA_TH, odometry_noise=NOISE)


def run(loc, truth, odo, det):
    outs = []
    for i in range(len(truth)):
        r = det.rows_of(i)
        outs.append(loc.step(0.1 * i, None if odo is None else odo[i], det.uv[r], det.theta[r]))
    return outs


def errors(outs, truth, status="ok"):
    rows = [(i, o) for i, o in enumerate(outs) if o.status == status]
    e = np.array([o.pose - truth[i] for i, o in rows])
    e[:, 2] = wrap_pi(e[:, 2])
    nees = np.array([ei @ np.linalg.solve(o.cov, ei) for ei, (i, o) in zip(e, rows)])
    return np.array([i for i, _ in rows]), e, nees


@pytest.fixture(scope="module")
def kidnapped_drive():
    rng = np.random.default_rng(11)
    xyt = jittered_grid(rng, 10, 8, 1.2, 0.2)
    wheels = lawnmower((0.5, 0.5), (9, 7), 1.5, fps=10)
    k = len(wheels) // 2
    truth = kidnap(wheels, k, [5.0, 4.0, 1.0])
    odo = simulate_odometry(wheels, rng, NOISE, scale_error=0.01)  # drifts, 1 % scale error
    det = simulate_detections(CAM, truth, xyt, rng, sigma_px=SIGMA_PX, sigma_theta=SIGMA_TH)
    outs = run(Localizer(xyt, CAM, config=CONFIG), truth, odo, det)
    return truth, odo, outs, k


def test_tracks_within_millimetres_with_drifting_odometry(kidnapped_drive):
    truth, odo, outs, k = kidnapped_drive
    drift = np.hypot(*(odo[k - 1, :2] - truth[k - 1, :2]))
    assert drift > 0.05  # the odometry alone has drifted by centimetres
    idx, e, _ = errors(outs, truth)
    assert len(idx) > 0.98 * len(truth)
    assert np.sqrt(np.mean(np.sum(e[:, :2] ** 2, 1))) < 0.001
    assert np.abs(e[:, :2]).max() < 0.005
    assert np.degrees(np.sqrt(np.mean(e[:, 2] ** 2))) < 0.1


def test_recovers_from_the_kidnapping_within_a_few_frames(kidnapped_drive):
    truth, _, outs, k = kidnapped_drive
    for i in range(k, k + 3):  # never a confident wrong pose
        o = outs[i]
        assert o.status != "ok" or np.hypot(*(o.pose[:2] - truth[i, :2])) < 0.005
    recovered = [i for i in range(k, len(truth)) if outs[i].status == "ok"
                 and np.hypot(*(outs[i].pose[:2] - truth[i, :2])) < 0.005]
    assert recovered and recovered[0] - k <= 3
    assert any(o.event == "relocalized" for o in outs[k:k + 4])


def test_covariance_is_honest(kidnapped_drive):
    truth, _, outs, _ = kidnapped_drive
    _, _, nees = errors(outs, truth)
    # NEES of a consistent 3-state filter averages 3; errors are correlated over frames, so
    # the tolerance is wider than for independent samples
    assert 2.5 < nees.mean() < 3.5
    assert np.mean(nees > 16.27) < 0.01  # chi-square 3 dof, 0.1 % tail


def test_one_cross_in_view_keeps_the_four_hypotheses_until_it_can_tell():
    # a calibration bay: four crosses; the robot starts under the first with only it in view
    xyt = np.array([[0.0, 0.0, 0.2], [1.6, 0.2, 0.6], [1.5, 1.4, 1.0], [0.1, 1.5, 1.3]])
    b = DriveBuilder([0.0, 0.0, 0.3], fps=10, speed=0.3)
    truth = b.stop(0.5).drive_to(0.8, 0.7).stop(0.5).build()
    rng = np.random.default_rng(3)
    odo = simulate_odometry(truth, rng, NOISE)
    det = simulate_detections(CAM, truth, xyt, rng, sigma_px=SIGMA_PX, sigma_theta=SIGMA_TH)
    assert len(det.rows_of(0)) == 1
    outs = run(Localizer(xyt, CAM, config=CONFIG), truth, odo, det)
    assert outs[0].status == "ambiguous" and outs[0].n_hypotheses >= 4
    assert any(np.hypot(*(p[:2] - truth[0, :2])) < 0.005 and abs(wrap_pi(p[2] - truth[0, 2])) < 0.01
               for p, _ in outs[0].hypotheses)
    last = outs[-1]
    assert last.status == "ok" and np.hypot(*(last.pose[:2] - truth[-1, :2])) < 0.003


def test_no_detections_then_back():
    rng = np.random.default_rng(5)
    xyt = jittered_grid(rng, 8, 8, 1.2, 0.2)
    truth = lawnmower((1.0, 1.0), (6, 3), 1.5, fps=10)
    odo = simulate_odometry(truth, rng, NOISE)
    det = simulate_detections(CAM, truth, xyt, rng, sigma_px=SIGMA_PX, sigma_theta=SIGMA_TH)
    dark = (det.frame >= 50) & (det.frame < 90)  # four seconds without a single detection
    for name in ("frame", "uv", "theta", "landmark"):
        setattr(det, name, getattr(det, name)[~dark])
    outs = run(Localizer(xyt, CAM, config=CONFIG), truth, odo, det)
    # while blind the covariance grows and still covers the error
    sig = [np.sqrt(outs[i].cov[0, 0] + outs[i].cov[1, 1]) for i in (50, 89)]
    assert sig[1] > 3 * sig[0]
    idx, e, nees = errors(outs, truth)
    assert np.all(nees < 25)
    assert np.hypot(*(outs[-1].pose[:2] - truth[-1, :2])) < 0.003


def test_false_detections_and_a_removed_cross_do_not_fool_it():
    rng = np.random.default_rng(6)
    xyt = jittered_grid(rng, 8, 8, 1.2, 0.2)
    truth = lawnmower((1.0, 1.0), (6, 4), 1.5, fps=10)
    odo = simulate_odometry(truth, rng, NOISE)
    removed = 20  # a cross taken off the ceiling after the survey: still in the map
    ceiling = np.delete(xyt, removed, axis=0)
    det = simulate_detections(CAM, truth, ceiling, rng, sigma_px=SIGMA_PX,
                              sigma_theta=SIGMA_TH, false_rate=0.3)
    outs = run(Localizer(xyt, CAM, config=CONFIG), truth, odo, det)
    idx, e, _ = errors(outs, truth)
    assert len(idx) > 0.9 * len(truth)
    assert np.abs(e[:, :2]).max() < 0.005  # whenever it says ok, it is right


def test_without_odometry_it_still_tracks():
    rng = np.random.default_rng(7)
    xyt = jittered_grid(rng, 8, 8, 1.0, 0.2)
    truth = lawnmower((1.0, 1.0), (5, 3), 1.5, fps=10)
    det = simulate_detections(CAM, truth, xyt, rng, sigma_px=SIGMA_PX, sigma_theta=SIGMA_TH)
    outs = run(Localizer(xyt, CAM, config=CONFIG), truth, None, det)
    idx, e, _ = errors(outs, truth)
    assert len(idx) > 0.8 * len(truth)
    assert np.abs(e[:, :2]).max() < 0.005
