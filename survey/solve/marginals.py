"""The covariance stage: marginal covariances of every cross, depth and (optionally) pose.

From the information matrix ``H = J^T W J`` of the final graph at its solution
(survey.solve.ba.information_matrix, over the free parameters: poses first, then the crosses'
``(x, y, theta)`` and the depth variables), the blocks of ``H^-1`` that the map needs, without
the whole inverse (survey.solve.covariance.landmark_marginals): each cross's 3 x 3 block (with
its depth, 4 x 4, where the depth is a variable) and, with ``pose_covariances``, each pose's.
Fixed variables (the gauge) have zero covariance.

Example:
    st = covariances(problem, st)
    st.covariances.landmark[j], st.covariances.depth_sigma[j]
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from survey.solve.ba import information_matrix
from survey.solve.covariance import landmark_marginals
from survey.solve.problem import SurveyProblem
from survey.solve.state import SurveyState


@dataclass(frozen=True, eq=False)
class SurveyCovariances:
    landmark: np.ndarray  # (M, 3, 3) of each cross's (x, y, theta); 0 when fixed
    pose: np.ndarray  # (N, 3, 3) of each pose; NaN unless asked, 0 for fixed poses
    depth_sigma: np.ndarray  # (M,) marginal sigma of each cross's depth (NaN: not a variable)


def covariances(problem: SurveyProblem, state: SurveyState) -> SurveyState:
    """The state with its graph at the solution and its covariances (module doc)."""
    state = state.at_solution()
    g = state.graph
    H, free = information_matrix(state.camera(problem.camera), g, state.poses, state.landmarks,
                                 state.ba.depth)
    lcov, pcov, zvar = marginal_blocks(H, free, problem.n, state.m,
                                       problem.options.pose_covariances,
                                       depth_param=g.depth_param())
    return replace(state, covariances=SurveyCovariances(lcov, pcov, np.sqrt(zvar)))


def marginal_blocks(H, free, n, m, pose_blocks, depth_param=None):
    """Cross covariances (M, 3, 3) and pose covariances (N, 3, 3) (NaN unless asked; 0 if fixed).

    H (F, F) over the free parameters ``free`` (F,) (indices into the graph's parameters: 3 N
    pose parameters, then 3 M cross parameters, then the depths). depth_param (M,): each cross's
    depth parameter (Graph.depth_param(), -1: none); with it the depth variances (M,) (NaN where
    none) are returned third.
    """
    npp = int(np.sum(free < 3 * n))
    pos = np.full(int(free.max()) + 1 if len(free) else 1, -1)
    pos[free] = np.arange(len(free)) - npp  # index among the map parameters, -1: fixed
    cols = 3 * n + 3 * np.arange(m)[:, None] + np.arange(3)  # (M, 3)
    cols = np.where(cols < len(pos), pos[np.minimum(cols, len(pos) - 1)], -1)
    ok = np.all(cols >= 0, axis=1)
    blocks = cols[ok]
    if depth_param is not None:
        dp = np.where(depth_param >= 0, pos[np.minimum(np.maximum(depth_param, 0), len(pos) - 1)],
                      -1)
        blocks = np.c_[blocks, dp[ok]]
    lc_free, pc_free = landmark_marginals(H, npp, pose_blocks, map_blocks=blocks)
    lcov = np.zeros((m, 3, 3))
    lcov[ok] = lc_free[:, :3, :3]
    pcov = np.full((n, 3, 3), np.nan)
    if pose_blocks:
        pcov[:] = 0.0
        pcov[np.unique(free[free < 3 * n] // 3)] = pc_free
    if depth_param is None:
        return lcov, pcov
    zvar = np.full(m, np.nan)
    has = ok & (depth_param >= 0)
    zvar[has] = lc_free[has[ok], 3, 3]
    return lcov, pcov, zvar
