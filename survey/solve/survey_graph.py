"""The factor graph of a survey state: its detections, gauge, known crosses and depths.

- detections: every associated detection (``det_lm >= 0``) of the state, on its cross;
- odometry: the problem's factors (``SurveyProblem.base``);
- gauge: before alignment the first pose is fixed (at its odometry reading); after it the
  known crosses hold the map: fixed variables (an existing map, without ``refine_existing``) or
  priors ``S (m_j - mu_k)`` with ``S^T S = (C_k + eps)^-1``, ``C_k`` the known cross's
  covariance (anchors without one: ``anchor_sigma_xy``, ``anchor_sigma_theta``);
- depths (when the camera has h_m): each cross at ``state.depths``; with ``problem.heights``
  the depths of the crosses that are not fixed are variables, held to h_m by the Huber prior
  (``height_prior_sigma``, ``height_prior_k``).

Example:
    g = survey_graph(problem, state)
    res = solve_graph(problem.camera, g, state.poses, state.landmarks)
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from survey.solve.graph import Graph
from survey.solve.problem import SurveyProblem
from survey.solve.state import SurveyState


def survey_graph(problem: SurveyProblem, state: SurveyState) -> Graph:
    """The graph over the state's N poses and M crosses (see the module doc)."""
    used = state.det_lm >= 0
    m = state.m
    fixed_pose = np.zeros(problem.n, bool)
    fixed_pose[0] = not state.aligned
    g = replace(problem.base, n_landmarks=m, det_pose=problem.det_frame[used],
                det_lm=state.det_lm[used], det_uv=problem.uv[used],
                det_theta=problem.theta[used], det_sigma_px=problem.sigma_px[used],
                det_sigma_theta=problem.sigma_theta[used], fixed_pose=fixed_pose,
                fixed_lm=np.zeros(m, bool), prior_lm=np.zeros(0, int),
                prior_mean=np.zeros((0, 3)), prior_sqrt_info=np.zeros((0, 3, 3)))
    if state.aligned:
        g = known_crosses(problem, g, state.known_of)
    return with_depths(problem, g, state.depths)


def known_crosses(problem: SurveyProblem, g: Graph, known_of) -> Graph:
    """g with the known crosses (known_of (M,) >= 0) fixed or as priors (see the module doc)."""
    opt, known = problem.options, problem.known
    idx = np.flatnonzero(known_of >= 0)
    if problem.fixed_known:
        fl = np.zeros(g.n_landmarks, bool)
        fl[idx] = True
        return replace(g, fixed_lm=fl)
    cov = known.cov[known_of[idx]].copy()  # (P, 3, 3)
    bad = ~np.all(np.isfinite(cov.reshape(len(idx), -1)), axis=1)
    cov[bad] = np.diag([opt.anchor_sigma_xy ** 2, opt.anchor_sigma_xy ** 2,
                        opt.anchor_sigma_theta ** 2])
    cov += np.diag([1e-14, 1e-14, 1e-16])
    info = np.linalg.inv(cov)
    S = np.swapaxes(np.linalg.cholesky(info), 1, 2)  # (P, 3, 3) upper: S^T S = info
    return replace(g, prior_lm=idx, prior_mean=known.xyt[known_of[idx]], prior_sqrt_info=S)


def with_depths(problem: SurveyProblem, g: Graph, depths) -> Graph:
    """g with the crosses at depths (M,) and, with ``problem.heights``, depth variables."""
    opt, h_m = problem.options, problem.camera.h_m
    if h_m is None:
        return g
    var = ~g.fixed_lm if problem.heights else np.zeros(g.n_landmarks, bool)
    return replace(g, depth=depths.copy(), depth_var=var if var.any() else None,
                   depth_prior=np.full(g.n_landmarks, float(h_m)),
                   depth_prior_sigma=opt.height_prior_sigma, depth_prior_k=opt.height_prior_k)
