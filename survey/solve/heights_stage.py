"""The heights stage: crosses off the reference ceiling that the front end (at h_m) lost.

With the solved poses and depths (survey.solve.heights): leftover detections go back to the
crosses they fit at those crosses' depths (``reassociate``, under the verification's
chi-square gate ``chi2(3).ppf(1 - outlier_p)``); the rest are searched for crosses at other
depths (``find_off_reference_crosses``, at least ``max(min_observations, 5)`` frames), whose
short tracks then join them (``reassociate`` again). When anything moved, the rounds of solve
and verify run again (survey.solve.rounds). Only with ``problem.heights``.

Example:
    st = resolve_heights(problem, solve_and_verify(problem, front_end(problem)))
    st.n_height_crosses, st.depths
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.stats import chi2

from survey.solve.heights import find_off_reference_crosses, reassociate
from survey.solve.problem import SurveyProblem
from survey.solve.rounds import solve_and_verify
from survey.solve.state import SurveyState


def resolve_heights(problem: SurveyProblem, state: SurveyState) -> SurveyState:
    """The state with the crosses off the reference ceiling found and solved (module doc)."""
    if not (problem.heights and state.m):
        return state
    pb, opt = problem, problem.options
    m0 = state.m
    gate = float(chi2.ppf(1 - opt.outlier_p, 3))

    def fit(det_lm, lms, depths):  # leftover detections to the crosses they fit
        return reassociate(pb.camera, state.poses, pb.det_frame, pb.uv, pb.theta, pb.sigma_px,
                           pb.sigma_theta, det_lm, lms, depths, gate)

    det_lm = fit(state.det_lm, state.landmarks, state.depths)
    det_lm, lms, depths = find_off_reference_crosses(
        pb.camera, state.poses, pb.det_frame, pb.rays, det_lm, state.landmarks, state.depths,
        min_observations=max(opt.min_observations, 5))
    if len(lms) > m0:  # short tracks of the new crosses join them
        det_lm = fit(det_lm, lms, depths)
    moved = len(lms) > m0 or np.any(det_lm != state.det_lm)
    state = replace(state, det_lm=det_lm, landmarks=lms, depths=depths,
                    n_height_crosses=len(lms) - m0)
    if not moved:
        return state
    return solve_and_verify(problem, state.with_new_crosses(problem.start_depth))
