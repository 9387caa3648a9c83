"""The stages of ``solve_survey`` up to the solved map, each timed under its name.

1. ``associate`` (``front_end``): association and initial values (survey.solve.frontend); crosses
   with fewer than ``min_observations`` detections lose them.
2. ``rounds``: solve and verify until nothing changes (survey.solve.rounds), gauge: the first pose.
3. ``heights``: crosses off the reference ceiling (survey.solve.heights_stage).
4. ``align``: onto the anchors or the existing map, re-solved (survey.solve.align_stage).

Then (survey.solve.solve) ``refine_calib`` (survey.solve.calib_stage), ``covariance``
(survey.solve.marginals) and ``map`` (survey.solve.map_build). Each stage takes the problem and
a SurveyState and returns the next state.

Example:
    timings = {}
    st = solution_stages(SurveyProblem.build(odo, camera, det_frame, det_uv, det_theta), timings)
    timings  # {'associate': ..., 'rounds': ..., 'heights': ..., 'align': ...}
"""

from __future__ import annotations

import time

import numpy as np

from survey.solve.align_stage import align_to_known_crosses
from survey.solve.frontend import associate
from survey.solve.heights_stage import resolve_heights
from survey.solve.problem import SurveyProblem
from survey.solve.rounds import solve_and_verify
from survey.solve.state import SurveyState


def timed(timings: dict, name: str, stage, *args):
    """``stage(*args)``, its wall time added to ``timings[name]`` (s)."""
    t0 = time.perf_counter()
    out = stage(*args)
    timings[name] = timings.get(name, 0.0) + time.perf_counter() - t0
    return out


def front_end(problem: SurveyProblem) -> SurveyState:
    """The first state: the front end's associations, crosses and poses (module doc, 1)."""
    opt = problem.options
    fe = associate(problem.camera, problem.frame_rows, problem.uv, problem.theta,
                   problem.sigma_px, problem.sigma_theta, problem.odometry, opt.odometry_noise,
                   options=opt.frontend, progress=problem.stage_progress("associate"))
    det_lm, lms = fe.assoc.copy(), fe.landmarks.copy()  # (K,), (M, 3)
    counts = np.bincount(det_lm[det_lm >= 0], minlength=len(lms))
    det_lm[(det_lm >= 0) & (counts[np.maximum(det_lm, 0)] < opt.min_observations)] = -1
    m = len(lms)
    return SurveyState(det_lm, lms, np.zeros(m, bool), np.full(m, -1),
                       np.full(m, problem.start_depth), fe.poses.copy(), fe)


def solution_stages(problem: SurveyProblem, timings: dict) -> SurveyState:
    """Stages 1-4 of the module doc: the solved state, in the known crosses' frame if any."""
    state = timed(timings, "associate", front_end, problem)
    state = timed(timings, "rounds", solve_and_verify, problem, state)
    state = timed(timings, "heights", resolve_heights, problem, state)
    return timed(timings, "align", align_to_known_crosses, problem, state)
