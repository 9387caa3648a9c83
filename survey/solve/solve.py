"""``solve_survey``: the plain API of ``survey solve``. Detections and odometry in, a map out.

The stages (docs/survey.md has the maths), each a function from a SurveyState
(survey.solve.state) to the next, timed under its name in ``SurveyResult.timings``:

1. ``associate`` (survey.solve.stages.front_end, survey.solve.frontend): poses from odometry
   corrected by the crosses seen so far, crosses from the ceiling points of their detections,
   loop closures by pair signatures (GlobalLocalizer) with consistency over frames.
2. ``rounds`` (survey.solve.rounds): bundle adjustment (survey.solve.ba) over every pose and
   cross -- pixel and image-angle residuals through ``Camera.project``, odometry factors with
   the noise model's information, Huber loss; gauge: the first pose (fixed at its odometry
   reading) -- and verification (survey.solve.verify: outliers, split, merge, drop), re-solved
   until nothing changes. With ``solve_heights`` every cross's ceiling depth is a variable too,
   held to the calibration's h_m by a tight Huber prior (the reference ceiling keeps the
   calibration's scale; a cross elsewhere moves).
3. ``heights`` (survey.solve.heights_stage): crosses off the reference ceiling that the front
   end could not follow, then the rounds again.
4. ``align`` (survey.solve.align_stage): with anchors or an existing map, the survey placed on
   them (survey.solve.align); anchors become strong priors, existing crosses fixed variables
   (or priors with ``refine_existing``); the first pose is released and the rounds run again.
5. ``refine_calib`` (survey.solve.calib_stage, with ``refine_calib``): the calibration refined
   on a first pass, the survey solved again with it and the calibration refined jointly.
6. ``covariance`` (survey.solve.marginals): marginal covariances of every cross (and optionally
   pose) from the information matrix (survey.solve.covariance).
7. ``map`` (survey.solve.map_build): ids, flags (existing crosses expected in view but never
   found), residual statistics. A cross's height ``z`` (above the floor) goes into the map when
   its depth left the reference ceiling (the prior's Huber threshold) and its marginal sigma is
   at most ``height_sigma_max``.

Example:
    res = solve_survey(odo, camera, det_frame, det_uv, det_theta, options=SurveyOptions())
    write_map("map.yaml", res.map); print(res.summary())
"""

from __future__ import annotations

from ceilnav.formats import Map
from ceilnav.model.camera import Camera
from survey.solve.calib_stage import refine_in_survey
from survey.solve.map_build import build_result
from survey.solve.marginals import covariances
from survey.solve.options import SurveyOptions
from survey.solve.problem import SurveyProblem
from survey.solve.result import SurveyResult
from survey.solve.stages import solution_stages, timed

__all__ = ["solve_survey", "SurveyOptions", "SurveyResult"]


def solve_survey(odometry, camera: Camera, det_frame, det_uv, det_theta, det_sigma_px=None,
                 frame_times=None, anchors: Map | None = None, existing: Map | None = None,
                 options: SurveyOptions = SurveyOptions(), progress=None) -> SurveyResult:
    """Survey the crosses of a drive (see the module docstring).

    odometry (N, 3): odometry poses at the N frames; det_frame (K,) frame of each detection;
    det_uv (K, 2) px; det_theta (K,) image angles; det_sigma_px (K,) or None (options.sigma_px);
    frame_times (N,) for the output poses (default 0, 1, ...). anchors: known crosses in the
    building's frame; existing: an earlier map to extend. ``progress(step, n)`` for long steps.
    With ``options.refine_calib`` the survey runs twice: with the given calibration, then with
    the calibration refined on that solution, refined again at the end (``res.calibration``).
    """
    problem = SurveyProblem.build(odometry, camera, det_frame, det_uv, det_theta, det_sigma_px,
                                  frame_times, anchors, existing, options, progress)
    timings = {}
    if problem.options.refine_calib:
        problem, state = refine_in_survey(problem, timings)
    else:
        state = solution_stages(problem, timings)
    state = timed(timings, "covariance", covariances, problem, state)
    return timed(timings, "map", build_result, problem, state, timings)
