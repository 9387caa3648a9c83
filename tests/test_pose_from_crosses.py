"""Pose from one and two crosses with unknown association, checked against the forward model."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy.stats import chi2

from ceilnav.model.angles import QUARTER, quarter_diff, wrap_pi
from ceilnav.model.camera import Camera, Mount
from ceilnav.model.observations import planar_obs
from ceilnav.localize.pose_from_crosses import pose_from_two_crosses, poses_from_one_cross, refine_pose

CAM = Camera("LENSMODEL_OPENCV5", [610.0, 608.0, 322.0, 241.0, -0.25, 0.07, 0.0004, -0.0002, 0.0],
             (640, 480), mount=Mount(0.15, -0.04, 0.6), tilt=(0.004, -0.006), h_m=2.6)
SIGMA_PX, SIGMA_TH = 0.3, np.radians(0.3)
finite = dict(allow_nan=False, allow_infinity=False)


def observe(pose, marks, rng=None):
    """Detections of crosses from a pose through the full camera model, optionally noisy."""
    q, th = CAM.project(pose[None], marks)
    if rng is not None:
        q = q + SIGMA_PX * rng.standard_normal(q.shape)
        th = th + SIGMA_TH * rng.standard_normal(th.shape)
    return planar_obs(CAM, CAM.unproject(q, th), SIGMA_PX, SIGMA_TH)


def visible_pair(pose, rng, rel_angle):
    """Two crosses in the camera's view of pose, with the given relative angle."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    while True:
        off = rng.uniform([-0.8, -0.6], [0.8, 0.6], (2, 2))
        if np.linalg.norm(off[0] - off[1]) > 0.4:
            break
    xy = pose[:2] + off @ np.array([[c, s], [-s, c]])
    t1 = rng.uniform(0, QUARTER)
    return np.c_[xy, [t1, t1 + rel_angle]]


pose_st = st.tuples(st.floats(-20, 20, **finite), st.floats(-20, 20, **finite),
                    st.floats(-np.pi, np.pi, **finite)).map(np.array)


@pytest.mark.slow
@settings(max_examples=200)
@given(pose_st, st.floats(-np.pi, np.pi, **finite), st.floats(0.1, 1.2, **finite))
def test_one_cross_candidates_each_reproduce_the_observation(pose, theta_m, r):
    mark = np.array([[pose[0] + r * np.cos(pose[2]), pose[1] + r * np.sin(pose[2]), theta_m]])
    obs = observe(pose, mark)
    cands = poses_from_one_cross(mark[0], obs)
    assert np.any([np.allclose(c[:2], pose[:2], atol=1e-6) and abs(wrap_pi(c[2] - pose[2])) < 1e-7
                   for c in cands])
    for c in cands:  # every candidate sees the cross exactly where it was seen
        q_c, th_c = CAM.project(c[None], mark)
        q_t, th_t = CAM.project(pose[None], mark)
        assert np.abs(q_c - q_t).max() < 1e-4
        assert abs(quarter_diff(th_c[0], th_t[0])) < 1e-6


@pytest.mark.slow
@settings(max_examples=200)
@given(pose_st, st.integers(0, 2**31), st.floats(0.08, QUARTER / 2 - 0.08))
def test_two_crosses_exact_without_noise(pose, seed, rel):
    rng = np.random.default_rng(seed)
    marks = visible_pair(pose, rng, rel)
    res = pose_from_two_crosses(marks, observe(pose, marks))
    assert res.status == "ok"
    assert res.hypotheses[0].assignment == (0, 1)
    assert np.allclose(res.pose[:2], pose[:2], atol=1e-6)
    assert abs(wrap_pi(res.pose[2] - pose[2])) < 1e-7
    swapped = pose_from_two_crosses(marks[::-1], observe(pose, marks))
    assert swapped.status == "ok" and swapped.hypotheses[0].assignment == (1, 0)


@pytest.mark.slow
@settings(max_examples=200)
@given(pose_st, st.integers(0, 2**31), st.floats(0.08, QUARTER - 0.08))
def test_two_crosses_with_noise_within_the_reported_covariance(pose, seed, rel):
    rng = np.random.default_rng(seed)
    marks = visible_pair(pose, rng, rel)
    res = pose_from_two_crosses(marks, observe(pose, marks, rng))
    assert res.status == "ok"
    e = res.pose - pose
    e[2] = wrap_pi(e[2])
    # a bound derived from the noise: Mahalanobis distance with the solver's own covariance,
    # at a tail probability of 1e-7
    assert e @ np.linalg.solve(res.hypotheses[0].cov, e) < chi2.ppf(1 - 1e-7, 3)
    assert np.sqrt(np.diag(res.hypotheses[0].cov))[0] < 0.01


def test_degenerate_relative_angle_is_ambiguous_with_both_hypotheses():
    rng = np.random.default_rng(4)
    for rel in [0.0, np.radians(0.2), -np.radians(0.2), QUARTER, np.radians(90.2)]:
        pose = np.array([1.0, 2.0, 0.7])
        marks = visible_pair(pose, rng, rel)
        res = pose_from_two_crosses(marks, observe(pose, marks, rng))
        assert res.status == "ambiguous"
        assert {h.assignment for h in res.hypotheses} == {(0, 1), (1, 0)}
        assert any(np.allclose(h.pose[:2], pose[:2], atol=0.01) for h in res.hypotheses)


def test_quarter_turn_relative_angle_is_resolved_by_the_heading():
    """At pi/4 the relative angle alone cannot tell the crosses apart (the seed's test), but the
    swapped assignment's baseline heading disagrees with its arms by pi/4."""
    rng = np.random.default_rng(5)
    for _ in range(20):
        pose = np.r_[rng.uniform(-5, 5, 2), rng.uniform(-np.pi, np.pi)]
        marks = visible_pair(pose, rng, np.pi / 4)
        res = pose_from_two_crosses(marks, observe(pose, marks, rng))
        assert res.status == "ok"
        assert np.allclose(res.pose[:2], pose[:2], atol=0.01)


def test_scale_check_rejects_a_wrong_pairing():
    rng = np.random.default_rng(6)
    pose = np.array([0.0, 0.0, 0.3])
    marks = visible_pair(pose, rng, 0.3)
    obs = observe(pose, marks, rng)
    stretched = marks.copy()
    stretched[1, :2] = marks[0, :2] + 1.02 * (marks[1, :2] - marks[0, :2])  # 2 % longer
    assert pose_from_two_crosses(stretched, obs).status == "inconsistent"


@pytest.mark.slow
def test_refine_pose_from_many_crosses_is_consistent():
    rng = np.random.default_rng(8)
    nees = []
    for _ in range(300):
        pose = np.r_[rng.uniform(-5, 5, 2), rng.uniform(-np.pi, np.pi)]
        marks = np.r_[visible_pair(pose, rng, 0.2), visible_pair(pose, rng, 0.5)]
        est = refine_pose(pose + [0.05, -0.03, 0.02], marks, observe(pose, marks, rng))
        e = est.pose - pose
        e[2] = wrap_pi(e[2])
        nees.append(e @ np.linalg.solve(est.cov, e))
    assert 2.6 < np.mean(nees) < 3.4  # chi-square with 3 dof: mean 3, sd of the mean 0.14
