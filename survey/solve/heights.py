"""Crosses the front end could not follow because they are not on the reference ceiling.

The front end places every detection at the calibration's depth h_m. A cross 30 cm lower (a
bulkhead) then seems to move against the robot's motion by ``|a| (d - h_m)`` per detection (``a``
the ray per metre of depth, up to ~0.7 at the image edge): its detections scatter into many
short tracks that are dropped as too thin. With the solved poses, this pass finds them again:
for each candidate depth ``d`` on a grid (``step`` apart, ``d_range`` times h_m), the leftover
detections' world points ``T_world_robot[f_k] (mount_xy + d a_k)`` of a real cross coincide at
its depth and nowhere else. Greedily, the (depth, detection) with the most neighbours within
``tol_m`` (orientation within ``tol_rad``, one detection per frame) becomes a new cross when at
least ``min_observations`` frames agree; its members leave the pool. The bundle adjustment then
solves its depth and the verification judges it like any other cross.

Before that, ``reassociate`` gives leftover detections back to the known crosses they fit at
those crosses' solved depths (whitened residual through ``Camera.project`` under the
verification's chi-square gate, one detection per cross and frame): short tracks of a cross off
the reference ceiling are then part of it rather than a duplicate at the wrong depth.

Example:
    det_lm, lms, depth = find_off_reference_crosses(camera, poses, det_frame, rays, det_lm,
                                                    lms, depth)
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ceilnav.model import se2
from ceilnav.model.angles import QUARTER, quarter_diff, wrap_quarter
from ceilnav.model.camera import Camera, CeilingRays


def reassociate(camera: Camera, poses, det_frame, det_uv, det_theta, sigma_px, sigma_theta,
                det_lm, lms, depth, gate: float, search_m: float = 0.5,
                small: int = 10) -> np.ndarray:
    """(K,) det_lm with unassociated detections given to the crosses they fit (see module doc).

    det_uv (K, 2), det_theta (K,), sigma_px, sigma_theta (K,): the detections; gate: squared
    whitened residual (3 dof) a detection must stay under. Detections of crosses with fewer than
    ``small`` detections may move too (a short track of a bigger cross, started at the wrong
    depth); only crosses with at least ``small`` take detections.
    """
    from ceilnav.model.angles import quarter_diff as qd

    det_lm = np.asarray(det_lm).copy()
    n_obs = np.bincount(det_lm[det_lm >= 0], minlength=len(lms))
    big = n_obs >= small
    pool = np.flatnonzero((det_lm < 0) | ~big[np.maximum(det_lm, 0)])
    if len(pool) == 0 or not big.any():
        return det_lm
    rays = camera.unproject(det_uv[pool], det_theta[pool])
    P = poses[det_frame[pool]]
    w = se2.transform_points(P, camera.ceiling_points(rays))  # at h_m: within search_m
    targets = np.flatnonzero(big)
    cand = cKDTree(lms[targets, :2]).query_ball_point(w, search_m)
    kk = np.repeat(np.arange(len(pool)), [len(c) for c in cand])
    cc = targets[np.concatenate([np.asarray(c, int) for c in cand])] if len(kk) else np.zeros(0, int)
    if len(kk) == 0:
        return det_lm
    q, th = camera.project(P[kk], lms[cc], depth[cc])
    rows = pool[kk]
    r2 = (np.sum(((q - det_uv[rows]) / sigma_px[rows, None]) ** 2, 1)
          + (qd(th, det_theta[rows]) / sigma_theta[rows]) ** 2)
    ok = r2 < gate
    taken = set(zip(det_frame[det_lm >= 0].tolist(), det_lm[det_lm >= 0].tolist()))
    moved = np.zeros(len(det_lm), bool)
    for i in np.flatnonzero(ok)[np.argsort(r2[ok])]:
        k, c = rows[i], int(cc[i])
        if moved[k] or (int(det_frame[k]), c) in taken:
            continue
        det_lm[k] = c
        moved[k] = True
        taken.add((int(det_frame[k]), c))
    return det_lm


def find_off_reference_crosses(camera: Camera, poses, det_frame, rays: CeilingRays, det_lm,
                               lms, depth, *, d_range=(0.7, 1.3), step=0.02, tol_m=0.02,
                               tol_rad=np.radians(2.0), min_observations: int = 5,
                               max_failures: int = 20):
    """New crosses from the unassociated detections (det_lm == -1), each at its own depth.

    poses (N, 3); det_frame (K,); rays: the detections' CeilingRays (K,); det_lm (K,) cross per
    detection, -1 none; lms (M, 3); depth (M,). Returns (det_lm (K,), lms (M', 3), depth (M',)).
    """
    det_lm = np.asarray(det_lm).copy()
    pool = np.flatnonzero(det_lm < 0)
    if len(pool) < min_observations or camera.h_m is None:
        return det_lm, lms, depth
    h = float(camera.h_m)
    grid = np.arange(d_range[0] * h, d_range[1] * h + step / 2, step)  # (G,)
    mount = np.array([camera.mount.x, camera.mount.y])
    P = poses[det_frame[pool]]  # (L, 3)
    a = rays.a[pool]  # (L, 2)
    th = wrap_quarter(rays.phi[pool] + P[:, 2])  # world orientation of each detection
    # world points at every depth: (G, L, 2)
    w = np.stack([se2.transform_points(P, mount + d * a) for d in grid])
    alive = np.ones(len(pool), bool)
    new_lms, new_d = [], []
    m = len(lms)
    failures = 0
    while alive.sum() >= min_observations and failures < max_failures:
        best = (0, None, None)
        for gi in range(len(grid)):
            idx = np.flatnonzero(alive)
            tree = cKDTree(w[gi, idx])
            cnt = tree.query_ball_point(w[gi, idx], tol_m, return_length=True)
            k = int(np.argmax(cnt))
            if cnt[k] > best[0]:
                best = (int(cnt[k]), gi, idx[k])
        n_best, gi, seed = best
        if n_best < min_observations:
            break
        idx = np.flatnonzero(alive)
        near = idx[cKDTree(w[gi, idx]).query_ball_point(w[gi, seed], tol_m)]
        near = near[np.abs(quarter_diff(th[near], th[seed])) <= tol_rad]
        # one detection per frame: the closest to the seed
        dist = np.hypot(*(w[gi, near] - w[gi, seed]).T)
        near = near[np.argsort(dist)]
        _, first = np.unique(det_frame[pool[near]], return_index=True)
        members = near[first]
        alive[seed] = False  # a seed that does not make a cross is not tried again
        if len(members) < min_observations:
            failures += 1
            continue
        alive[members] = False
        xy = w[gi, members].mean(0)
        t = np.angle(np.exp(4j * th[members]).sum()) / 4 % QUARTER
        det_lm[pool[members]] = m + len(new_lms)
        new_lms.append(np.r_[xy, t])
        new_d.append(grid[gi])
    if not new_lms:
        return det_lm, lms, depth
    return det_lm, np.vstack([lms, new_lms]), np.r_[depth, new_d]
