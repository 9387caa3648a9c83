"""The stages of solve_survey one by one on small simulated drives, each against the truth.

The building of tests/test_survey_solve.py (9 x 7 crosses, a lawnmower drive, 10 % false
detections, anchors at its corners) goes through front end, rounds of solve and verify,
heights (nothing to do: no mount.z), alignment, covariances and map building; the multi-height
scenario shows the heights stage finding the cross the front end lost. Before alignment the map
is in the frame of the first pose and is compared after a rigid alignment (see
tests/test_survey_solve.py); after it, directly.
"""

from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial import cKDTree

from ceilnav.formats import Map
from ceilnav.model.angles import quarter_diff
from ceilnav.sim.detections import simulate_detections
from ceilnav.sim.scenarios import build_scenario
from survey.solve import SurveyOptions, solve_survey
from survey.solve.align import _procrustes, _transform_xyt
from survey.solve.align_stage import align_to_known_crosses
from survey.solve.heights_stage import resolve_heights
from survey.solve.map_build import build_result
from survey.solve.marginals import covariances
from survey.solve.problem import SurveyProblem
from survey.solve.rounds import solve_and_verify
from survey.solve.stages import front_end
from test_survey_solve import ANCHORS, CAM, OPTS, building


def crosses_of(state, xyt):
    """For every true cross (T, 3): the nearest state cross, its index and the errors (T, 3)."""
    _, i = cKDTree(state.landmarks[:, :2]).query(xyt[:, :2])
    e = state.landmarks[i] - xyt
    e[:, 2] = quarter_diff(state.landmarks[i, 2], xyt[:, 2])
    return i, e


def rigid_errors(state, xyt):
    """(T, 3) errors after the least-squares rigid alignment onto the truth."""
    i, _ = crosses_of(state, xyt)
    est = _transform_xyt(_procrustes(state.landmarks[i, :2], xyt[:, :2]), state.landmarks[i])
    e = est - xyt
    e[:, 2] = quarter_diff(est[:, 2], xyt[:, 2])
    return e


def assert_pure(state, label):
    """No state cross mixes true crosses, no false detection (label -1) is used."""
    used = state.det_lm >= 0
    assert not np.any(used & (label < 0)), "a false detection is associated"
    for j in range(state.m):
        assert len(np.unique(label[state.det_lm == j])) <= 1, f"cross {j} mixes crosses"


@pytest.fixture(scope="module")
def run():
    xyt, truth, odo, det = building(4, false_rate=0.1)
    seen = np.bincount(det.landmark[det.landmark >= 0], minlength=len(xyt)) >= 3
    assert seen.all()  # the drive sees every cross: each must end up in the map
    anchors = Map.from_arrays(xyt[ANCHORS], ids=[f"A{k}" for k in range(len(ANCHORS))])
    pb = SurveyProblem.build(odo, CAM, det.frame, det.uv, det.theta, anchors=anchors,
                             options=OPTS)
    s = SimpleNamespace(xyt=xyt, truth=truth, odo=odo, det=det, anchors=anchors, pb=pb)
    s.front = front_end(pb)
    s.rounds = solve_and_verify(pb, s.front)
    s.heights = resolve_heights(pb, s.rounds)
    s.aligned = align_to_known_crosses(pb, s.heights)
    s.cov = covariances(pb, s.aligned)
    s.result = build_result(pb, s.cov, {})
    return s


def test_front_end_gives_every_true_cross_a_track(run):
    st, lab = run.front, run.det.landmark
    assert_pure(st, lab)
    for t in range(len(run.xyt)):
        a = st.det_lm[lab == t]
        a = a[a >= 0]
        assert len(a) >= OPTS.min_observations, f"true cross {t} has no track"
        j = np.bincount(a).argmax()
        assert np.hypot(*(st.landmarks[j, :2] - run.xyt[t, :2])) < 0.05
    assert np.hypot(*(st.poses[:, :2] - run.truth[:, :2]).T).max() < 0.05
    assert st.rounds == 0 and not st.aligned and st.graph is None


def test_rounds_solve_the_map_to_a_few_mm(run):
    st = run.rounds
    assert_pure(st, run.det.landmark)
    i, _ = crosses_of(st, run.xyt)
    assert st.m == len(run.xyt) and len(np.unique(i)) == st.m  # one cross per true cross
    e = rigid_errors(st, run.xyt)
    assert np.abs(e[:, :2]).max() < 0.002 and np.degrees(np.abs(e[:, 2]).max()) < 0.2
    np.testing.assert_array_equal(st.poses[0], run.odo[0])  # the gauge: the first pose
    assert st.graph.fixed_pose[0] and len(st.graph.prior_lm) == 0
    last = st.verification[-1]
    assert not any(last[k] for k in ("outliers", "split", "merged", "dropped"))
    assert st.rounds == len(st.verification) + 1  # the rounds, then the final solve


def test_heights_stage_without_mount_z_changes_nothing(run):
    assert not run.pb.heights
    assert run.heights is run.rounds


def test_alignment_puts_the_map_in_the_anchors_frame(run):
    st = run.aligned
    assert st.aligned and st.m == len(run.xyt)
    assert_pure(st, run.det.landmark)
    i, e = crosses_of(st, run.xyt)  # no alignment: the anchors' frame
    assert np.abs(e[:, :2]).max() < 0.002 and np.degrees(np.abs(e[:, 2]).max()) < 0.2
    np.testing.assert_array_equal(st.known_of[i[ANCHORS]], np.arange(len(ANCHORS)))
    assert np.count_nonzero(st.known_of >= 0) == len(ANCHORS)
    assert not st.graph.fixed_pose.any() and len(st.graph.prior_lm) == len(ANCHORS)
    assert np.abs(st.poses[:, :2] - run.truth[:, :2]).max() < 0.005


def test_covariances_match_the_errors_and_move_nothing(run):
    st, before = run.cov, run.aligned
    np.testing.assert_array_equal(st.landmarks, before.landmarks)
    np.testing.assert_array_equal(st.poses, before.poses)
    i, e = crosses_of(st, run.xyt)
    new = st.known_of[i] < 0
    C = st.covariances.landmark[i[new], :2, :2]  # (T', 2, 2)
    nees = np.einsum("ki,kij,kj->k", e[new, :2], np.linalg.inv(C), e[new, :2])
    assert 0.5 < nees.mean() < 4.0  # 2 for honest covariances (2 dof)
    assert np.isnan(st.covariances.pose).all()  # not asked for


def test_map_build_names_the_anchors_and_equals_solve_survey(run):
    res = run.result
    _, i = cKDTree(res.map.xyt[:, :2]).query(run.xyt[:, :2])
    assert [res.map.ids[j] for j in i[ANCHORS]] == ["A0", "A1", "A2", "A3"]
    assert sum(f == ["new"] for f in res.flags.values()) == len(run.xyt) - len(ANCHORS)
    np.testing.assert_array_equal(res.assoc[res.assoc >= 0], run.cov.det_lm[run.cov.det_lm >= 0])
    whole = solve_survey(run.odo, CAM, run.det.frame, run.det.uv, run.det.theta,
                         anchors=run.anchors, options=OPTS)
    assert whole.map.ids == res.map.ids
    np.testing.assert_array_equal(whole.map.xyt, res.map.xyt)
    np.testing.assert_array_equal(whole.map.cov, res.map.cov)
    np.testing.assert_array_equal(whole.assoc, res.assoc)
    assert whole.summary() == res.summary()
    assert {"associate", "rounds", "heights", "align", "covariance", "map"} <= set(whole.timings)


@pytest.mark.slow
def test_heights_stage_finds_the_cross_off_the_reference_ceiling():
    scn = build_scenario("multi-height", seed=0)
    cam, xyt, z = scn.camera, scn.scene.crosses, scn.scene.z
    det = simulate_detections(cam, scn.truth, xyt, np.random.default_rng(0), map_z=z,
                              sigma_px=0.2, sigma_theta=np.radians(0.3))
    pb = SurveyProblem.build(scn.odometry, cam, det.frame, det.uv, det.theta,
                             options=SurveyOptions(sigma_px=0.2, sigma_theta=np.radians(0.3)))
    assert pb.heights
    before = solve_and_verify(pb, front_end(pb))
    _, e = crosses_of(before, xyt)
    assert np.sum(np.hypot(*e[:, :2].T) < 0.02) < len(xyt)  # the front end lost one
    st = resolve_heights(pb, before)
    assert st.n_height_crosses >= 1
    assert_pure(st, det.landmark)
    i, _ = crosses_of(st, xyt)
    assert st.m == len(xyt) and len(np.unique(i)) == st.m
    e = rigid_errors(st, xyt)
    assert np.abs(e[:, :2]).max() < 0.003 and np.degrees(np.abs(e[:, 2]).max()) < 0.2
    depth_true = z - cam.mount.z  # (T,)
    assert np.abs(st.depths[i] - depth_true).max() < 0.003
    off = np.abs(z - (cam.mount.z + cam.h_m)) > 0.05
    assert off.sum() >= 4 and np.abs(st.depths[i[off]] - cam.h_m).min() > 0.2
