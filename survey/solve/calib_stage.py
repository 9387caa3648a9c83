"""The calibration stage of ``survey solve --refine-calib``: two passes of the survey.

1. The solution stages (survey.solve.stages) with the given calibration, at most two rounds of
   solve and verify each; ``refine_calibration`` (survey.solve.refine_calib) on that solution
   gives camera 1 and the parameters the drive determines.
2. The solution stages again with camera 1 (association and verification anew: a wrong
   calibration makes the verification drop good detections, and what it keeps is biased
   toward that calibration), then ``refine_jointly``: the parameters pass 1 determined, refined
   jointly with the poses, crosses and depths.

The result reports against the given camera, with the not-observable parameters of both passes
and each pass's detections, RMS and cost. The covariances and the map follow with the refined
camera (survey.solve.marginals, survey.solve.map_build).

Example:
    problem, st = refine_in_survey(problem, timings)
    st.calibration.camera, st.calibration.summary()
"""

from __future__ import annotations

import time
from dataclasses import replace

from ceilnav.formats.landmark_map import wrap_theta
from survey.solve.problem import SurveyProblem
from survey.solve.refine_calib import SURVEY_NAMES, RefinedCalibration, refine_calibration
from survey.solve.stages import solution_stages, timed
from survey.solve.state import SurveyState


def refine_jointly(problem: SurveyProblem, state: SurveyState, names) -> SurveyState:
    """The state with ``names`` of the camera refined jointly with its poses, crosses and
    depths (``state.calibration``: the RefinedCalibration)."""
    cal = refine_calibration(problem.camera, state.graph, state.poses, state.landmarks,
                             state.ba.depth, names=names)
    ba = replace(state.ba, poses=cal.poses, landmarks=cal.landmarks, depth=cal.depth,
                 det_residuals=cal.det_residuals, cost=cal.cost_after)
    return replace(state, poses=cal.poses, landmarks=cal.landmarks, ba=ba, calibration=cal,
                   depths=state.depths if cal.depth is None else cal.depth)


def refine_in_survey(problem: SurveyProblem, timings: dict):
    """Both passes (module doc): (the problem with the refined camera, its solved state with
    ``calibration``). ``timings`` gets the second pass's stages, ``refine_calib`` and
    ``first_pass`` (the whole first pass)."""
    t0 = time.perf_counter()
    first = solution_stages(problem.rebuilt(options=replace(problem.options, max_rounds=2)),
                            {}).at_solution()
    lms = first.landmarks.copy()  # (M, 3) as in the map: theta in [0, pi/2)
    lms[:, 2] = wrap_theta(lms[:, 2])
    one = refine_calibration(problem.camera, first.graph, first.poses, lms, first.ba.depth)
    timings["first_pass"] = time.perf_counter() - t0
    final = problem.rebuilt(camera=one.camera)
    state = solution_stages(final, timings)
    state = timed(timings, "refine_calib", refine_jointly, final, state, one.estimated)
    return final, replace(state, calibration=_both_passes(problem.camera, one,
                                                          state.calibration))


def _both_passes(camera, one: RefinedCalibration, two: RefinedCalibration) -> RefinedCalibration:
    """Pass 2's calibration reported against the given camera, with both passes' findings."""
    sigmas = {n: None for n in SURVEY_NAMES}
    sigmas.update(two.sigmas)
    passes = [dict(detections=len(r.det_residuals), rms_px=r.rms_px,
                   cost=(r.cost_before, r.cost_after)) for r in (one, two)]
    return replace(two, start=camera, sigmas=sigmas, sigmas_start=one.sigmas_start,
                   not_observable={**one.not_observable, **two.not_observable}, passes=passes)
