"""The seed's idealised planar model: formulas 1.1 to 1.4, the starting point of the localization.

Camera looking straight up at the robot's centre, no lens distortion, image axes along the robot's
axes, scale ``k = f / h`` (pixels per metre on the ceiling). An observation is ``(x_i, y_i,
theta_i)``: the cross centre in image coordinates relative to the principal point and the image
angle of one arm (in this conformal image both arms give the same angle modulo pi/2). A marker is
``(x_m, y_m, theta_m)``; a robot pose is ``(x_r, y_r, theta)``. The numbering 1.1 to 1.4 is the
one docs/localization.md and docs/conventions.md use; this docstring is their definition.

    1.1  m = R(theta) (1/k) i + r,           theta_m = theta_i + theta
    1.2  i = k R(theta)^T (m - r),           theta_i = theta_m - theta
    1.3  theta = theta_m - theta_i (mod pi/2): four poses explain one cross
    1.4  two crosses: [[dx_i, -dy_i], [dy_i, dx_i]] [cos, sin]^T = k dm  gives theta uniquely

The general camera (ceilnav.model.camera) turns a pixel detection into a point on the ceiling in the
robot frame, in metres; these formulas with ``k = 1`` then hold for it too.

Example:
    >>> import numpy as np
    >>> pose, marker = np.array([1.0, 2.0, 0.3]), np.array([2.0, 2.5, 0.7])
    >>> obs = image_from_world(pose, marker, k=400.0)
    >>> np.allclose(world_from_image(pose, obs, k=400.0), marker)
    True
"""

from __future__ import annotations

import numpy as np

from ceilnav.model.angles import QUARTER, quarter_diff, wrap_pi, wrap_quarter


def world_from_image(pose, obs, k):
    """1.1: marker (..., 3) seen as obs (..., 3) from pose (..., 3). Angles unwrapped."""
    pose, obs = np.asarray(pose, float), np.asarray(obs, float)
    c, s = np.cos(pose[..., 2]), np.sin(pose[..., 2])
    xi, yi = obs[..., 0] / k, obs[..., 1] / k
    return np.stack([xi * c - yi * s + pose[..., 0],
                     xi * s + yi * c + pose[..., 1],
                     obs[..., 2] + pose[..., 2]], -1)


def image_from_world(pose, marker, k):
    """1.2: observation (..., 3) of marker (..., 3) from pose (..., 3). Angles unwrapped."""
    pose, marker = np.asarray(pose, float), np.asarray(marker, float)
    c, s = np.cos(pose[..., 2]), np.sin(pose[..., 2])
    xm, ym, xr, yr = marker[..., 0], marker[..., 1], pose[..., 0], pose[..., 1]
    return np.stack([k * (xm * c + ym * s) - k * (xr * c + yr * s),
                     k * (-xm * s + ym * c) - k * (-xr * s + yr * c),
                     marker[..., 2] - pose[..., 2]], -1)


def poses_from_one_cross(marker, obs, k):
    """1.3: the four poses (4, 3) that see marker (3,) as obs (3,), headings in [-pi, pi)."""
    marker, obs = np.asarray(marker, float), np.asarray(obs, float)
    theta = wrap_pi(wrap_quarter(marker[2] - obs[2]) + QUARTER * np.arange(4))
    c, s = np.cos(theta), np.sin(theta)
    xi, yi = obs[0] / k, obs[1] / k
    return np.stack([marker[0] - (xi * c - yi * s),
                     marker[1] - (xi * s + yi * c), theta], -1)


def heading_from_two_crosses(markers, obs, k):
    """1.4: the heading that maps obs[0]->markers[0] and obs[1]->markers[1], unique mod 2 pi.

    markers, obs: (2, 3). Returns ``(theta, scale_ratio)`` where ``scale_ratio`` is
    ``|delta image| / (k |delta map|)``: 1 for a consistent pairing, the scale check of 1.4.
    The 2x2 solution is normalised, since noise makes (cos, sin) slightly non-unit.
    """
    markers, obs = np.asarray(markers, float), np.asarray(obs, float)
    dxi, dyi = obs[0, 0] - obs[1, 0], obs[0, 1] - obs[1, 1]
    dxm, dym = markers[0, 0] - markers[1, 0], markers[0, 1] - markers[1, 1]
    n2 = dxi * dxi + dyi * dyi
    cos_t = k * (dxi * dxm + dyi * dym) / n2
    sin_t = k * (-dyi * dxm + dxi * dym) / n2
    ratio = np.sqrt(n2) / (k * np.hypot(dxm, dym))
    return float(np.arctan2(sin_t, cos_t)), float(ratio)


def pose_from_two_crosses(markers, obs, k):
    """1.4 then 1.3 (1, 2): the robot pose (3,) from two crosses with known association."""
    theta, _ = heading_from_two_crosses(markers, obs, k)
    markers, obs = np.asarray(markers, float), np.asarray(obs, float)
    c, s = np.cos(theta), np.sin(theta)
    xi, yi = obs[:, 0] / k, obs[:, 1] / k
    # average the position given by each cross (1.3 eqs 1 and 2)
    x = np.mean(markers[:, 0] - (xi * c - yi * s))
    y = np.mean(markers[:, 1] - (xi * s + yi * c))
    return np.array([x, y, theta])


def identify_by_relative_angle(markers, obs, sigma_theta, n_sigma=3.0):
    """The seed's identification of two crosses by their relative angle alone.

    ``theta_i,1 - theta_i,2 = theta_m,1 - theta_m,2`` (mod pi/2). Returns the list of
    assignments that fit within ``n_sigma`` of the relative angle's noise: ``[(0, 1)]`` means
    obs[0] is markers[0]; ``[(1, 0)]`` the swap. Both are returned, meaning ambiguous, when the
    map's relative angle is near a multiple of pi/4 (then the swapped relative angle is the
    same modulo pi/2). ``ceilnav.localize.pose_from_crosses`` goes further and also uses the
    heading.
    """
    markers, obs = np.asarray(markers, float), np.asarray(obs, float)
    tol = n_sigma * np.sqrt(2.0) * sigma_theta
    d_obs = obs[0, 2] - obs[1, 2]
    d_map = markers[0, 2] - markers[1, 2]
    fits = []
    if abs(quarter_diff(d_obs, d_map)) <= tol:
        fits.append((0, 1))
    if abs(quarter_diff(d_obs, -d_map)) <= tol:
        fits.append((1, 0))
    return fits
