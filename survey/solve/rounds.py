"""Rounds of solve and verify: bundle adjustment, then no wrong association left standing.

One round: the bundle adjustment (survey.solve.ba.solve_graph) of the state's graph
(survey.solve.survey_graph), then the verification (survey.solve.verify.check_associations) of
every associated detection against the solution: outliers leave, wrongly merged crosses split,
duplicates merge, thin crosses go. Until a verification changes nothing (at most
``max_rounds``). Those solves serve only the next verification, so they stop early (relative
cost decrease ``VERIFY_REL_TOL``); the final solve, on the last verification's associations,
goes on to 1e-10 from there (when that verification changed nothing, it continues the last
round's LM for a few iterations).

Example:
    st = solve_and_verify(problem, front_end(problem))
    st.ba.cost, st.rounds, st.verification[-1]
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from survey.solve.ba import solve_graph
from survey.solve.problem import SurveyProblem
from survey.solve.state import SurveyState
from survey.solve.survey_graph import survey_graph
from survey.solve.verify import check_associations

VERIFY_REL_TOL = 1e-6  # LM stop of the solves whose only use is the next verification


def solve_once(problem: SurveyProblem, state: SurveyState, rel_tol: float = 1e-10) -> SurveyState:
    """The state compacted and solved: its poses, crosses and depths at the solution."""
    st = state.compacted()
    g = survey_graph(problem, st)
    progress = problem.progress
    res = solve_graph(problem.camera, g, st.poses, st.landmarks.copy(),
                      problem.options.max_iterations, rel_tol=rel_tol,
                      progress=(lambda it, c: progress("solve", 1)) if progress else None)
    return replace(st, poses=res.poses, landmarks=res.landmarks, graph=g, ba=res,
                   depths=st.depths if res.depth is None else res.depth.copy(),
                   rounds=st.rounds + 1, iterations=st.iterations + res.iterations)


def verify(problem: SurveyProblem, state: SurveyState) -> tuple[SurveyState, bool]:
    """One verification of the last solve's associations: (the new state, changed?)."""
    opt = problem.options
    r2 = np.full(problem.k, np.nan)  # (K,) squared whitened residual norms
    r2[state.det_lm >= 0] = np.sum(state.ba.det_residuals ** 2, 1)
    det_lm, lms, protected, changed, stats = check_associations(
        state.det_lm, problem.det_frame, r2, state.poses, state.landmarks, problem.obs.p,
        problem.obs.phi, outlier_p=opt.outlier_p, min_observations=opt.min_observations,
        merge_m=opt.merge_m, merge_rad=opt.merge_rad, protected=state.protected)
    stats["iterations"] = state.ba.iterations
    st = replace(state, det_lm=det_lm, landmarks=lms, protected=protected,
                 verification=state.verification + (stats,))
    return st.with_new_crosses(problem.start_depth), changed


def solve_and_verify(problem: SurveyProblem, state: SurveyState) -> SurveyState:
    """Rounds until the verification changes nothing, then the final solve (module doc)."""
    for _ in range(problem.options.max_rounds):
        state, changed = verify(problem, solve_once(problem, state, VERIFY_REL_TOL))
        if not changed:
            break
    return solve_once(problem, state).compacted()
