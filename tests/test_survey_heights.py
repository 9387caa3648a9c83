"""survey solve with per-cross ceiling heights: the simulator's multi-height building.

Detection-level simulation (ceilnav.sim.detections, through Camera.project at every cross's own
depth) of the `multi-height` scenario: a bulkhead 30 cm below and a recess 25 cm above the
reference ceiling. Calibration: the simulator's true camera (not one from `calib ceiling`; see
docs/survey.md). The map is in the first pose's frame; its shape is compared after a rigid
alignment, as in tests/test_survey_solve.py. Heights are compared directly (no alignment moves z).
"""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from ceilnav.angles import quarter_diff
from ceilnav.sim.detections import simulate_detections
from ceilnav.sim.scenarios import build_scenario
from survey.solve import SurveyOptions, solve_survey
from survey.solve.align import _procrustes, _transform_xyt

SIGMA_PX, SIGMA_TH = 0.2, np.radians(0.3)
OPTS = SurveyOptions(sigma_px=SIGMA_PX, sigma_theta=SIGMA_TH)


def run(seed):
    scn = build_scenario("multi-height", seed=seed)
    cam, xyt, z = scn.camera, scn.scene.crosses, scn.scene.z
    det = simulate_detections(cam, scn.truth, xyt, np.random.default_rng(seed), map_z=z,
                              sigma_px=SIGMA_PX, sigma_theta=SIGMA_TH)
    res = solve_survey(scn.odometry, cam, det.frame, det.uv, det.theta, options=OPTS)
    return cam, xyt, z, det, res


@pytest.fixture(scope="module", params=[0, 1, 2])
def solved(request):
    return run(request.param)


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
