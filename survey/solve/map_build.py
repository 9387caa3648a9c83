"""The map-building stage: the SurveyResult of a solved state (map, poses, statistics, flags).

- residuals: per used detection ``px = r_k[:2] sigma_px`` (the whitened pixel residual back in
  pixels); the RMS over all, and per cross with its number of detections;
- ids: a known cross keeps its id (flag ``anchor`` or ``existing``); a new one gets the next free
  ``L0000``, ``L0001``... (flag ``new``);
- an existing map's crosses carry over: fixed ones with their own covariance, and those the
  survey did not find are appended, flagged ``unseen`` when some pose puts them at least
  ``unseen_margin_px`` inside the image, else ``not_in_view``;
- heights: ``z = depth + mount.z`` of a cross whose depth left the reference ceiling (by more
  than the prior's Huber threshold ``height_prior_k height_prior_sigma``) with a marginal sigma
  of at most ``height_sigma_max`` (``height_resolved``); an existing map's crosses keep theirs.

Example:
    res = build_result(problem, covariances(problem, st), timings={})
    res.map, res.summary()
"""

from __future__ import annotations

import numpy as np

from ceilnav.formats import Map, Poses
from ceilnav.model import se2
from ceilnav.model.angles import wrap_quarter
from ceilnav.model.camera import Camera
from survey.solve.problem import SurveyProblem
from survey.solve.result import SurveyResult
from survey.solve.state import SurveyState


def build_result(problem: SurveyProblem, state: SurveyState, timings=None) -> SurveyResult:
    """The result of a state with covariances (survey.solve.marginals); ``timings`` is kept as
    given (the same dict)."""
    res, cv, fe, m = state.ba, state.covariances, state.frontend, state.m
    used = np.flatnonzero(state.det_lm >= 0)  # (U,)
    rms, lrms, n_obs = residual_stats(problem, state)
    resolved = heights_resolved(problem, state)
    lmap, flags = survey_map(problem, state, resolved, rms)
    out_poses = Poses(problem.frame_times, state.poses, ["ok"] * problem.n, cv.pose)
    assoc = np.full(problem.k, -1)
    assoc[used] = state.det_lm[used]
    # the front end's values for the final graph (benchmarks start other solvers from them)
    init_l = initial_crosses(fe.poses, problem.det_frame[used], state.det_lm[used],
                             problem.obs.p[used], problem.obs.phi[used], m)
    return SurveyResult(lmap, out_poses, cv.landmark, assoc, rms, lrms, n_obs, flags,
                        state.iterations, res.cost, state.rounds, fe.n_loop_closures,
                        list(state.verification), {} if timings is None else timings,
                        state.graph, (fe.poses, init_l), res.depth, cv.depth_sigma, resolved,
                        state.calibration)


def residual_stats(problem: SurveyProblem, state: SurveyState):
    """(RMS px over the used detections, (M,) RMS px per cross (NaN: none), (M,) detections)."""
    used = np.flatnonzero(state.det_lm >= 0)
    px = state.ba.det_residuals[:, :2] * problem.sigma_px[used, None]  # (U, 2)
    rms = float(np.sqrt(np.mean(np.sum(px ** 2, 1)))) if len(used) else float("nan")
    n_obs = np.bincount(state.det_lm[used], minlength=state.m)
    sq = np.bincount(state.det_lm[used], weights=np.sum(px ** 2, 1), minlength=state.m)
    lrms = np.where(n_obs > 0, np.sqrt(sq / np.maximum(n_obs, 1)), np.nan)
    return rms, lrms, n_obs


def heights_resolved(problem: SurveyProblem, state: SurveyState) -> np.ndarray:
    """(M,) bool: off the reference ceiling, with a small enough marginal sigma (module doc)."""
    opt = problem.options
    resolved = np.zeros(state.m, bool)
    if state.graph.n_depths:
        moved = (np.abs(state.ba.depth - problem.camera.h_m)
                 > opt.height_prior_k * opt.height_prior_sigma)
        resolved = moved & (state.covariances.depth_sigma <= opt.height_sigma_max)
    return resolved


def survey_map(problem: SurveyProblem, state: SurveyState, resolved, rms: float):
    """(the Map with ids, z, covariances and extra, flags: id -> list of flags)."""
    existing, m = problem.existing, state.m
    camera = state.camera(problem.camera)
    ids, flags = _ids_and_flags(problem, state.known_of)
    xyt, cov = list(state.landmarks), list(state.covariances.landmark)
    if existing is not None:
        for j in np.flatnonzero(state.known_of >= 0):
            if problem.fixed_known and np.all(np.isfinite(existing.cov[state.known_of[j]])):
                cov[j] = existing.cov[state.known_of[j]]
        matched = set(state.known_of[state.known_of >= 0].tolist())
        missing = [e for e in range(len(existing)) if e not in matched]
        expected = expected_in_view(camera, state.poses, existing.xyt[missing],
                                    problem.options.unseen_margin_px)
        for e, exp in zip(missing, expected):
            lid = existing.ids[e]
            ids.append(lid)
            xyt.append(existing.xyt[e])
            cov.append(existing.cov[e])
            flags[lid] = ["existing", "unseen"] if exp else ["existing", "not_in_view"]
    z = np.full(len(ids), np.nan)
    if existing is not None:
        zi = {lid: zz for lid, zz in zip(existing.ids, existing.z)}
        z = np.array([zi.get(lid, np.nan) for lid in ids])
    if camera.mount.z is not None:  # heights above the floor of the crosses off the reference
        z[:m][resolved] = state.ba.depth[resolved] + camera.mount.z
    flagged = {lid: f for lid, f in flags.items() if "unseen" in f}
    extra = dict(existing.extra) if existing is not None else {}
    extra.pop("flags", None)
    extra["survey"] = {"frames": int(problem.n), "detections": int(problem.k),
                       "detections_used": int(np.count_nonzero(state.det_lm >= 0)),
                       "rms_px": rms, "anchored": problem.anchors is not None}
    if flagged:
        extra["flags"] = flagged
    lmap = Map.from_arrays(np.array(xyt).reshape(-1, 3), z=z, cov=np.array(cov).reshape(-1, 3, 3),
                           ids=ids, extra=extra)
    return lmap, flags


def _ids_and_flags(problem: SurveyProblem, known_of):
    """(M ids, id -> flags): known crosses keep theirs, new ones get the next free L%04d."""
    known = problem.known
    ids, flags = [], {}
    taken = set(known.ids) if known is not None else set()
    counter = 0
    for j in range(len(known_of)):
        if known_of[j] >= 0:
            lid = known.ids[known_of[j]]
            flags[lid] = ["anchor"] if problem.anchors is not None else ["existing"]
        else:
            while f"L{counter:04d}" in taken:
                counter += 1
            lid = f"L{counter:04d}"
            taken.add(lid)
            flags[lid] = ["new"]
        ids.append(lid)
    return ids, flags


def initial_crosses(poses, frame, lm, p, phi, m) -> np.ndarray:
    """(M, 3) mean ceiling point and four-fold mean arm angle of each cross's detections.

    poses (N, 3); frame (U,), lm (U,): frame and cross of each detection; p (U, 2), phi (U,):
    its ceiling point and arm angle in the robot frame.
    """
    w = se2.transform_points(poses[frame], p)
    cnt = np.maximum(np.bincount(lm, minlength=m), 1)
    xy = np.stack([np.bincount(lm, weights=w[:, c], minlength=m) / cnt for c in range(2)], 1)
    a = 4 * (phi + poses[frame, 2])
    z = np.bincount(lm, np.cos(a), minlength=m) + 1j * np.bincount(lm, np.sin(a), minlength=m)
    return np.c_[xy, wrap_quarter(np.angle(z) / 4)]


def expected_in_view(camera: Camera, poses, xyt, margin_px) -> list[bool]:
    """Per cross (P, 3): does any pose (N, 3) put it at least margin_px inside the image?"""
    out = []
    from ceilnav.localize.global_localization import footprint_diameter

    reach = footprint_diameter(camera, camera.h_m)
    for m in xyt:
        near = np.flatnonzero(np.hypot(*(poses[:, :2] - m[:2]).T) < reach)
        if len(near) == 0:
            out.append(False)
            continue
        q, _ = camera.project(poses[near], np.broadcast_to(m, (len(near), 3)))
        out.append(bool(np.any(camera.in_image(q, margin_px))))
    return out
