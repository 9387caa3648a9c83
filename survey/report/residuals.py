"""Pixel residuals of a drive's detections against a map, through given robot poses.

For every frame with a pose (the runtime localizer's, status 'ok'), each map cross is projected
with ``Camera.project(pose, cross, depth)``; a detection is matched to the nearest projected
cross when it lies within ``gate_px`` pixels and its image angle within ``gate_theta`` (modulo
pi/2); one detection per cross, the nearest. The residual is

    r = q_projected - q_detected   (pixels, the sign of survey solve's residuals)

The gate is wide on purpose (30 px by default; crosses are hundreds of pixels apart in an image):
the localizer gates a wrong cross out of its own update, so its pose comes from the others and the
wrong cross shows as a large residual here, e.g. a cross 5 cm off at 2.5 m with f = 455 px is
about 9 px off.

Per cross: ``n_obs`` matched detections, ``n_expected`` frames where it projects inside the
image by ``expected_margin_px``, ``rms_px`` = sqrt(mean |r|^2), and the mean residual (a bias:
the cross is off).

Example:
    >>> # res = map_residuals(calib.camera, lmap, poses.xyt, ok, det_rows, det.uv, det.theta)
    >>> # res.rms_px[res.n_obs > 0]
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ceilnav.model.angles import quarter_diff
from ceilnav.localize.map_matching import match_projected
from ceilnav.model.camera import Camera
from ceilnav.errors import CeilnavError
from ceilnav.formats import Map


@dataclass
class MapResiduals:
    """Matched detections and per-cross statistics.

    frame, det, lm: (K,) frame index, detection row and map index of each match.
    r_px:           (K, 2) projected - detected, pixels.
    r_theta:        (K,) projected - detected image angle, radians (modulo pi/2).
    n_obs, n_expected: (M,) per cross; rms_px (M,) NaN without observations; mean_px (M, 2).
    n_unmatched:    detections of posed frames that matched no cross.
    """

    frame: np.ndarray
    det: np.ndarray
    lm: np.ndarray
    r_px: np.ndarray
    r_theta: np.ndarray
    n_obs: np.ndarray
    n_expected: np.ndarray
    rms_px: np.ndarray
    mean_px: np.ndarray
    n_unmatched: int


def footprint_radius(camera: Camera, max_depth: float) -> float:
    """Largest distance (m) from the camera's axis to a ceiling point seen in the image corners
    and edge midpoints at depth ``max_depth``; a bound on where crosses can appear."""
    w, h = camera.image_size
    q = np.array([[0, 0], [w - 1, 0], [0, h - 1], [w - 1, h - 1], [w / 2, 0], [w / 2, h - 1],
                  [0, h / 2], [w - 1, h / 2]], float)
    rays = camera.unproject(q, np.zeros(len(q)))
    r = np.linalg.norm(rays.a, axis=1)
    r = r[np.isfinite(r)]
    if len(r) == 0:
        raise CeilnavError("the calibration's lens does not unproject its image corners")
    return float(r.max() * max_depth)


def map_residuals(camera: Camera, lmap: Map, poses_xyt, posed, det_rows, det_uv, det_theta,
                  gate_px: float = 30.0, gate_theta: float = np.radians(10.0),
                  expected_margin_px: float = 40.0) -> MapResiduals:
    """Match each posed frame's detections to the projected map crosses; see the module doc.

    poses_xyt (N, 3); posed (N,) bool, the frames to use; det_rows: N arrays of detection rows
    (``Detections.group_by_frame``); det_uv (K, 2); det_theta (K,).
    """
    if gate_px <= 0 or gate_theta <= 0:
        raise ValueError("gate_px and gate_theta must be positive")
    m = len(lmap)
    try:
        depth = camera.depth_of(lmap.z)  # (M,)
    except ValueError as e:
        raise CeilnavError(f"map and calibration do not fit together: {e}") from None
    mount = np.array([camera.mount.x, camera.mount.y])
    radius = footprint_radius(camera, float(depth.max())) + np.hypot(*mount) + 0.1
    tree = cKDTree(lmap.xyt[:, :2])
    frames, dets, lms, r_px, r_th = [], [], [], [], []
    n_expected = np.zeros(m, int)
    n_unmatched = 0
    for i in np.flatnonzero(posed):
        pose = poses_xyt[i]
        cand = np.array(tree.query_ball_point(pose[:2], radius), int)
        rows = np.asarray(det_rows[i], int)
        if len(cand) == 0:
            n_unmatched += len(rows)
            continue
        q, th = camera.project(pose, lmap.xyt[cand], depth[cand])
        inside = camera.in_image(q)
        n_expected[cand[camera.in_image(q, expected_margin_px)]] += 1
        cand, q, th = cand[inside], q[inside], th[inside]
        if len(rows) == 0:
            continue
        if len(cand) == 0:
            n_unmatched += len(rows)
            continue
        k = match_projected(q, th, det_uv[rows], det_theta[rows], gate_px, gate_theta)
        n_unmatched += int((k < 0).sum())
        sel = np.flatnonzero(k >= 0)
        frames.append(np.full(len(sel), i))
        dets.append(rows[sel])
        lms.append(cand[k[sel]])
        r_px.append(q[k[sel]] - det_uv[rows[sel]])
        r_th.append(quarter_diff(th[k[sel]], det_theta[rows[sel]]))
    cat = (lambda a, shape: np.concatenate(a) if a else np.zeros(shape))
    frame, det, lm = (cat(frames, 0).astype(int), cat(dets, 0).astype(int),
                      cat(lms, 0).astype(int))
    r_px, r_theta = cat(r_px, (0, 2)), cat(r_th, 0)
    n_obs = np.bincount(lm, minlength=m)
    sq = np.bincount(lm, np.sum(r_px ** 2, axis=1), minlength=m)
    with np.errstate(invalid="ignore", divide="ignore"):
        rms = np.where(n_obs > 0, np.sqrt(sq / np.maximum(n_obs, 1)), np.nan)
        mean = np.stack([np.bincount(lm, r_px[:, c], minlength=m) for c in (0, 1)], -1)
        mean = np.where(n_obs[:, None] > 0, mean / np.maximum(n_obs, 1)[:, None], np.nan)
    return MapResiduals(frame, det, lm, r_px, r_theta, n_obs, n_expected, rms, mean, n_unmatched)
