"""The odometry (between-poses) factor: its whitened residual with Jacobians, and its factors.

Robot poses ``a = T_world_robot[i]``, ``b = T_world_robot[j]`` and the odometry's motion
``d = relative_motion(odo_i, odo_j)`` (ceilnav.model.odometry), optionally scaled by an
odometry scale ``s`` (the wheels' calibration):

    e = [R(theta_a)^T (t_b - t_a) - s d_xy,  wrap_pi(theta_b - theta_a - d_theta)]     (3,)
    r = S e,    S^T S = Q(d)^-1     (S: square-root information, ``sqrt_information``)

Jacobians (ceilnav.model.factors.planar_between, the planar algebra the cross factor shares):
``de/da = [[-c, -s, e'_y], [s, -c, -e'_x], [0, 0, -1]]`` with ``e' = R^T (t_b - t_a)``,
``de/db = [[c, s, 0], [-s, c, 0], [0, 0, 1]]``, ``de/ds = [-d_x, -d_y, 0]``; the whitened ones
are ``S`` times these. The cost of a factor is ``|r|^2 / 2`` (ceilnav.estimation.robust).

Used by the survey's factor graph (survey.solve.graph, survey.solve.ba) and by `calib ceiling`'s
joint solve (calib.ceiling.solve, with the scale as a parameter).

Example:
    >>> import numpy as np
    >>> from ceilnav.model.odometry import OdometryNoise
    >>> odo = np.array([[0.0, 0.0, 0.0], [0.5, 0.0, 0.1], [1.0, 0.1, 0.2]])
    >>> i, j, delta, S = odometry_factors(odo, OdometryNoise())
    >>> r = odometry_residual(odo, i, j, delta, S, jacobians=False)
    >>> r.shape, bool(np.abs(r).max() < 1e-9)
    ((2, 3), True)
"""

from __future__ import annotations

import numpy as np

from ceilnav.model.angles import wrap_pi
from ceilnav.model.factors import planar_between
from ceilnav.model.odometry import OdometryNoise, relative_motion


def odometry_residual(poses, i, j, delta, sqrt_info, jacobians: bool = True, scale=None):
    """Whitened odometry residuals r (E, 3); with ``jacobians`` also dr/d pose i, dr/d pose j
    (E, 3, 3) and, when ``scale`` is given, dr/d scale (E, 3).

    poses (N, 3); i, j (E,) pose indices; delta (E, 3) the odometry motion in pose i's frame;
    sqrt_info (E, 3, 3); scale: the odometry scale s (None: no scale, s = 1 and no column).
    """
    a, b = poses[i], poses[j]
    px, py, Ji, Jj = planar_between(a, b, jacobians)
    d_xy = delta[:, :2] if scale is None else scale * delta[:, :2]
    e = np.stack([px - d_xy[:, 0], py - d_xy[:, 1],
                  wrap_pi(b[:, 2] - a[:, 2] - delta[:, 2])], -1)
    r = np.einsum("nij,nj->ni", sqrt_info, e)
    if not jacobians:
        return r
    out = (r, sqrt_info @ Ji, sqrt_info @ Jj)
    if scale is None:
        return out
    Js = np.stack([-delta[:, 0], -delta[:, 1], np.zeros(len(a))], -1)
    return out + (np.einsum("nij,nj->ni", sqrt_info, Js),)


def sqrt_information(cov) -> np.ndarray:
    """(E, 3, 3) S with S^T S = cov^-1 (upper triangular: the transposed Cholesky of cov^-1)."""
    info = np.linalg.inv(cov)
    info = 0.5 * (info + np.swapaxes(info, 1, 2))
    return np.swapaxes(np.linalg.cholesky(info), 1, 2)


def odometry_factors(odo, noise: OdometryNoise = OdometryNoise(), inflate: float = 1.0,
                     pairs=None):
    """Odometry factors between consecutive frames from odometry poses ``odo`` (N, 3).

    Returns (i (E,), j (E,), delta (E, 3), sqrt_info (E, 3, 3)); the covariance of each motion is
    the noise model's ``Q(delta)`` times ``inflate``. ``pairs`` (i, j): other pairs of frames.
    """
    odo = np.asarray(odo, float)
    if pairs is None:
        i = np.arange(len(odo) - 1)
        j = i + 1
    else:
        i, j = np.asarray(pairs[0], int), np.asarray(pairs[1], int)
    delta = np.array([relative_motion(odo[a], odo[b]) for a, b in zip(i, j)]).reshape(-1, 3)
    cov = np.array([noise.covariance(d) for d in delta]).reshape(-1, 3, 3) * inflate
    return i, j, delta, sqrt_information(cov) if len(delta) else np.zeros((0, 3, 3))
