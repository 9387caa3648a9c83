"""survey solve with per-cross ceiling heights: the simulator's multi-height building.

Detection-level simulation (ceilnav.sim.detections, through Camera.project at every cross's own
depth) of the `multi-height` scenario: a bulkhead 30 cm below and a recess 25 cm above the
reference ceiling. Calibration: the simulator's true camera (seeds 0-2), and (seeds 1, 3) the one
`calib ceiling` finds (calibrate_ceiling, lens intrinsics given, as cli/demo.py) on a simulated
calibration bay (ceilnav.sim.bay.simulate_bay with the scenario's true camera) whose 16
crosses are at the building's reference ceiling, z = 2.8 m, so that it estimates mount.z and h_m;
the detections are always simulated through the true camera. The map is in the first pose's
frame; its shape is compared after a rigid alignment, as in tests/test_survey_solve.py. Heights
are compared directly (no alignment moves z).

Measured with the calibrated camera, seeds 0-4 (the true camera's figures in brackets): all 48
crosses found once, none false, none mixing crosses; position RMS 0.46-0.64 mm (0.50-0.68),
orientation RMS 0.033-0.039 deg (the same); height errors of the 6 bulkhead and recess crosses
at most 0.40 / 1.81 / 1.20 / 1.55 / 1.03 mm (0.42 / 1.78 / 1.20 / 1.68 / 1.04; the recess crosses
sit 0.1-1.3 mm low on average, pulled toward h_m by the Huber height prior with either camera);
the 42 others get no z, i.e. the calibration's reference ceiling, 2.8 m from the bay's map.
About 5-7 s of CPU per calibrated seed (calibration 3-5 s), hence two. The calibration itself: k
within 1.9e-5 relative, h_m and mount.z within 0.05 mm, mount offset within 0.81 mm, yaw within
0.013 deg.
"""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from calib.ceiling import calibrate_ceiling
from ceilnav.sim.bay import simulate_bay
from ceilnav.model.angles import quarter_diff
from ceilnav.sim.detections import simulate_detections
from ceilnav.sim.scenarios import build_scenario
from survey.solve import SurveyOptions, solve_survey
from survey.solve.align import _procrustes, _transform_xyt

SIGMA_PX, SIGMA_TH = 0.2, np.radians(0.3)
OPTS = SurveyOptions(sigma_px=SIGMA_PX, sigma_theta=SIGMA_TH)


def calibrated_camera(true_cam, seed):
    """`calib ceiling` on a simulated bay of crosses at the reference ceiling, intrinsics known."""
    bay = simulate_bay(seed, camera=true_cam)
    assert np.allclose(bay.known_map.z, true_cam.mount.z + true_cam.h_m)
    cal = calibrate_ceiling(bay.drive, bay.known_map, bay.detections, intrinsics=bay.lens)
    assert {"mount.z", "mount.x", "mount.y", "mount.theta"} <= set(cal.estimated)
    assert cal.camera.mount.z is not None and cal.h_m is not None  # so heights are solved
    return cal.camera


def run(seed, calibrated=False):
    scn = build_scenario("multi-height", seed=seed)
    true_cam, xyt, z = scn.camera, scn.scene.crosses, scn.scene.z
    cam = calibrated_camera(true_cam, seed) if calibrated else true_cam
    det = simulate_detections(true_cam, scn.truth, xyt, np.random.default_rng(seed), map_z=z,
                              sigma_px=SIGMA_PX, sigma_theta=SIGMA_TH)
    res = solve_survey(scn.odometry, cam, det.frame, det.uv, det.theta, options=OPTS)
    return cam, xyt, z, det, res


@pytest.fixture(scope="module", params=[(0, False), (1, False), (2, False), (1, True), (3, True)],
                ids=["true-0", "true-1", "true-2", "calibrated-1", "calibrated-3"])
def solved(request):
    return run(*request.param)


@pytest.mark.slow
def test_every_cross_found_once_and_no_false_ones(solved):
    cam, xyt, z, det, res = solved
    assert np.unique(np.round(z, 3)).size == 3  # three ceiling levels in view
    seen = np.bincount(det.landmark[det.landmark >= 0], minlength=len(xyt)) >= 3
    m = len(res.landmark_n_obs)
    assert m == seen.sum()
    d, i = cKDTree(res.map.xyt[:m, :2]).query(xyt[seen, :2])
    assert len(np.unique(i)) == m and d.max() < 0.05
    for j in range(m):
        assert len(np.unique(det.landmark[res.assoc == j])) == 1, f"cross {j} mixes crosses"


@pytest.mark.slow
def test_positions_orientations_and_heights_match_the_truth(solved):
    cam, xyt, z, det, res = solved
    m = len(res.landmark_n_obs)
    _, i = cKDTree(res.map.xyt[:m, :2]).query(xyt[:, :2])
    T = _procrustes(res.map.xyt[i, :2], xyt[:, :2])
    al = _transform_xyt(T, res.map.xyt[i])
    e = al - xyt
    e[:, 2] = quarter_diff(al[:, 2], xyt[:, 2])
    assert 1e3 * np.sqrt(np.mean(np.sum(e[:, :2] ** 2, 1))) <= 3.0
    assert np.degrees(np.sqrt(np.mean(e[:, 2] ** 2))) <= 0.1
    # heights: written for the crosses off the reference ceiling, the calibration's elsewhere
    nominal = cam.mount.z + cam.h_m
    z_map = np.where(np.isfinite(res.map.z[i]), res.map.z[i], nominal)
    assert np.abs(z_map - z).max() <= 0.01
    off = np.abs(z - nominal) > 0.1
    assert np.all(np.isfinite(res.map.z[i[off]]))  # every bulkhead and recess cross has its z
    assert np.all(res.depth_sigma[i[off]] < OPTS.height_sigma_max)
