"""The alignment stage: the survey placed on the known crosses (anchors or an existing map).

The rigid transform ``T`` from the survey's frame (its first pose) to the known crosses' is
found without IDs (survey.solve.align.align_to_known); every cross and pose moves by it, the
matched crosses become the known ones (``known_of``, protected; an existing map's fixed ones at
their known position), and a known cross with a height starts at its depth
``z - mount.z``. Then the gauge changes (survey.solve.survey_graph: known crosses as priors or
fixed, the first pose free) and the rounds of solve and verify run again.

Example:
    st = align_to_known_crosses(problem, st)   # problem with anchors
    st.aligned, st.known_of
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ceilnav.model.angles import wrap_pi
from survey.solve.align import _transform_xyt, align_to_known
from survey.solve.problem import SurveyProblem
from survey.solve.rounds import solve_and_verify
from survey.solve.state import SurveyState


def align_to_known_crosses(problem: SurveyProblem, state: SurveyState) -> SurveyState:
    """The state in the known crosses' frame, solved with them (module doc); unchanged when
    there are none."""
    known, opt, cam = problem.known, problem.options, problem.camera
    if known is None or not len(known):
        return state
    al = align_to_known(state.landmarks, known.xyt, opt.align_tol_m, opt.align_tol_rad,
                        name=problem.known_name)
    lms = _transform_xyt(al.T, state.landmarks)  # (M, 3)
    poses = _transform_xyt(al.T, state.poses)  # (N, 3)
    poses[:, 2] = wrap_pi(poses[:, 2])
    known_of = np.full(state.m, -1)
    known_of[al.pairs[:, 0]] = al.pairs[:, 1]
    protected = known_of >= 0
    if problem.fixed_known:
        lms[protected] = known.xyt[known_of[protected]]
    depths = state.depths.copy()
    if cam.h_m is not None:  # known crosses start at (existing: keep) their own heights
        kz = known.z[known_of[protected]]
        if np.any(np.isfinite(kz)) and cam.mount.z is not None:
            depths[np.flatnonzero(protected)[np.isfinite(kz)]] = kz[np.isfinite(kz)] - cam.mount.z
    state = replace(state, landmarks=lms, poses=poses, known_of=known_of, protected=protected,
                    depths=depths, aligned=True)
    return solve_and_verify(problem, state)
