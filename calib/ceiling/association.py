"""Which known cross is which: the scale bootstrap, global localization, then tracking.

The crosses are identical, so association has to come from geometry:

1. **Scale** (``bootstrap_depth``). With a rough camera at depth 1 m, two detections in one
   image are ``L`` apart per metre of depth and at relative angle ``dphi`` (mod pi/2); two map
   crosses are ``D`` metres apart at relative angle ``dtheta``. Every pair of detections votes,
   for every map pair whose relative angle matches (either sign: mirroring flips it), for the
   depth ``D / L`` (``|delta image| = k |delta map|``). Wrong matches scatter; the true depth
   collects one vote from every pair of every frame: the mode of the votes (0.2 % bins in log
   depth), refined by the median of the votes within 0.5 % of it.
2. **Global localization** (``global_fixes``): with that depth, the core's GlobalLocalizer
   (pair invariants, verification, refinement) places the camera in frames with two or more
   crosses and names the cross behind each detection. Only confident ('ok') answers are kept.
3. **Tracking** (``associate_by_projection``): after each solve, every map cross is projected
   through the current camera from every frame's current pose and each detection is given the
   nearest one within a gate (and the angle modulo pi/2 within a gate), one detection per cross.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ceilnav.model import se2
from ceilnav.model.angles import quarter_diff, wrap_pi, wrap_quarter
from ceilnav.model.camera import Camera
from ceilnav.localize.global_localization import GlobalLocalizer
from ceilnav.model.odometry import relative_motion


def bootstrap_depth(cam1: Camera, uv, theta, groups, map_xyt, angle_tol=np.radians(1.5),
                    max_pair_m: float = 6.0, level=None, which=None):
    """Depth (m) that makes image distances match map distances, and the number of votes.

    cam1: rough camera (its h_m is ignored: rays per metre of depth); groups: detection rows
    per frame. With ``level`` (M,) (a ceiling-height code per cross) only pairs of crosses on
    level ``which`` vote. Returns (depth, n_votes_at_mode).
    """
    tree = cKDTree(map_xyt[:, :2])
    mp = np.array(sorted(tree.query_pairs(max_pair_m)), int).reshape(-1, 2)
    if level is not None and len(mp):
        mp = mp[(level[mp[:, 0]] == which) & (level[mp[:, 1]] == which)]
    if len(mp) == 0:
        return None, 0
    dm = np.hypot(*(map_xyt[mp[:, 1], :2] - map_xyt[mp[:, 0], :2]).T)  # (P,)
    tm = wrap_quarter(map_xyt[mp[:, 1], 2] - map_xyt[mp[:, 0], 2])
    votes = []
    for rows in groups:
        if len(rows) < 2:
            continue
        rays = cam1.unproject(uv[rows], theta[rows])
        a, b = np.triu_indices(len(rows), 1)
        L = np.hypot(*(rays.a[b] - rays.a[a]).T)  # (Q,)
        dphi = wrap_quarter(rays.phi[b] - rays.phi[a])
        match = ((np.abs(quarter_diff(dphi[:, None], tm[None])) < angle_tol)
                 | (np.abs(quarter_diff(dphi[:, None], -tm[None])) < angle_tol))
        qi, pi = np.nonzero(match & (L[:, None] > 1e-6))
        votes.append(dm[pi] / L[qi])
    if not votes:
        return None, 0
    v = np.concatenate(votes)
    v = v[(v > 0.2) & (v < 50.0)]
    if len(v) == 0:
        return None, 0
    lv = np.log(v)
    bins = np.arange(np.log(0.2), np.log(50.0) + 0.002, 0.002)
    hist, _ = np.histogram(lv, bins)
    smooth = np.convolve(hist, np.ones(3), "same")
    mode = 0.5 * (bins[np.argmax(smooth)] + bins[np.argmax(smooth) + 1])
    near = np.abs(lv - mode) < 0.005
    return float(np.exp(np.median(lv[near]))), int(near.sum())


def bootstrap_heights(cam1: Camera, uv, theta, groups, map_xyt, map_z, f0: float):
    """Initial (f, h_m, mount.z) from the depth votes of each ceiling level.

    Per level of height z_l (NaN: the reference ceiling) the votes give ``D_l = (f0 / f) d_l``
    with ``d_l = z_l - mount.z`` (or h_m). With two or more known heights the line
    ``D_l = a z_l - b`` gives ``f = f0 / a`` and ``mount.z = b / a``; with one, f = f0.
    Returns (f, h_m or None, mount.z or None, votes) or None when no level got votes.
    """
    z = np.asarray(map_z, float)
    code = np.where(np.isfinite(z), np.round(np.nan_to_num(z) / 0.01), np.iinfo(np.int64).min)
    code = code.astype(np.int64)
    found = {}
    for c in np.unique(code):
        d, votes = bootstrap_depth(cam1, uv, theta, groups, map_xyt, level=code, which=c)
        if d is not None and votes >= 5:
            found[c] = (d, votes)
    if not found:
        return None
    ref = found.pop(np.iinfo(np.int64).min, None)
    levels = [(float(np.median(z[code == c])), d, v) for c, (d, v) in found.items()]
    votes = sum(v for *_, v in levels) + (ref[1] if ref else 0)
    if len(levels) >= 2:
        zl, D = np.array([lv[0] for lv in levels]), np.array([lv[1] for lv in levels])
        a, mb = np.polyfit(zl, D, 1)  # D = a z + mb
        if a > 0:
            mz = -mb / a
            return f0 / a, (ref[0] / a if ref else None), mz, votes
    f = f0
    if levels:
        zl, D, _ = max(levels, key=lambda lv: lv[2])
        mz = zl - D
    else:
        mz = None
    return f, (ref[0] if ref else None), mz, votes


def global_fixes(cam: Camera, map_xyt, map_z, uv, theta, groups, max_frames: int = 300,
                 sigma_px: float = 1.0, sigma_theta: float = np.radians(1.0),
                 verbose: bool = False):
    """Camera poses of frames global localization is sure about: {frame: (pose (3,), rows, map)}.

    The pose is of the rough camera's robot frame (its mount is zero): the camera's own pose.
    """
    gl = GlobalLocalizer(map_xyt, cam, map_z)
    cand = [i for i, rows in enumerate(groups) if len(rows) >= 2]
    if len(cand) > max_frames:
        cand = [cand[int(k)] for k in np.linspace(0, len(cand) - 1, max_frames).round()]
    out = {}
    if verbose:
        from tqdm import tqdm

        cand = tqdm(cand, desc=f"global localization (mirrored={cam.mirrored})", leave=False)
    for i in cand:
        rows = groups[i]
        rays = cam.unproject(uv[rows], theta[rows])
        res = gl.localize(rays, sigma_px, sigma_theta)
        if res.status == "ok" and res.best.n_inliers >= 2:
            out[i] = (res.best.pose, rows, res.best.assignment)
    return out


def mount_theta_from_fixes(fixes: dict, odo, max_turn: float = 0.01, min_move: float = 0.03):
    """Image +u direction in the robot frame from straight driving, or None without any.

    Between two fixed frames with no turn, the camera's displacement seen in its own frame is
    the odometry's displacement in the robot frame rotated by -mount.theta.
    """
    frames = sorted(fixes)
    s = 0j
    for i, j in zip(frames[:-1], frames[1:]):
        d = relative_motion(odo[i], odo[j])
        if abs(d[2]) > max_turn or np.hypot(d[0], d[1]) < min_move:
            continue
        ci, cj = fixes[i][0], fixes[j][0]
        dc = se2.inverse_transform_points(ci, cj[:2][None])[0]
        ang = np.arctan2(d[1], d[0]) - np.arctan2(dc[1], dc[0])
        s += np.hypot(d[0], d[1]) * np.exp(1j * ang)
    return None if abs(s) == 0 else float(np.angle(s))


def initial_poses(fixes: dict, odo, mount_theta: float) -> np.ndarray:
    """Robot poses (N, 3): fixed frames from their camera pose, the rest by odometry from the
    nearest fixed frame (the mount offset is taken as zero)."""
    n = len(odo)
    frames = np.array(sorted(fixes))
    robot = {i: np.array([fixes[i][0][0], fixes[i][0][1], wrap_pi(fixes[i][0][2] - mount_theta)])
             for i in frames}
    nearest = frames[np.abs(np.arange(n)[:, None] - frames[None]).argmin(1)]
    ref = np.array([robot[i] for i in nearest])
    return se2.compose(ref, se2.between(odo[nearest], odo))


def associate_by_projection(cam: Camera, poses, map_xyt, map_z, uv, theta, groups,
                            gate_px: float, gate_theta: float) -> np.ndarray:
    """Map index per detection (K,), -1 when no projected cross is within the gates."""
    depth = cam.depth_of(np.asarray(map_z, float))
    out = np.full(len(uv), -1)
    tree = cKDTree(map_xyt[:, :2])
    w, h = cam.image_size
    reach = _reach(cam, float(depth.max()))
    for i, rows in enumerate(groups):
        if len(rows) == 0:
            continue
        near = np.array(tree.query_ball_point(poses[i, :2], reach), int)
        if len(near) == 0:
            continue
        q, th = cam.project(poses[i][None], map_xyt[near], depth[near])
        d = np.linalg.norm(uv[rows][:, None] - q[None], axis=-1)  # (R, M)
        ok_t = np.abs(quarter_diff(theta[rows][:, None], th[None])) < gate_theta
        d = np.where(ok_t, d, np.inf)
        j = d.argmin(1)
        best = d[np.arange(len(rows)), j]
        assign = np.where(best < gate_px, near[j], -1)
        for m in np.unique(assign[assign >= 0]):  # one detection per cross: the closest
            k = np.flatnonzero(assign == m)
            if len(k) > 1:
                assign[k[k != k[np.argmin(best[k])]]] = -1
        out[rows] = assign
    return out


def _reach(cam: Camera, depth: float) -> float:
    w, h = cam.image_size
    corners = np.array([[0, 0], [w - 1, 0], [0, h - 1], [w - 1, h - 1]], float)
    p = cam.ceiling_points(cam.unproject(corners, np.zeros(4)), depth)
    return float(np.linalg.norm(p, axis=1).max() * 1.2 + 0.2)
