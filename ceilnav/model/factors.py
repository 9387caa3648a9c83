"""The planar cross factor, and the planar relative-pose algebra every planar residual shares.

A pose ``a = (x, y, theta)`` sees a point ``b_xy`` in its own frame at

    p = R(theta)^T (b_xy - a_xy)                                   (planar_between)

and a residual ``[p - p_obs, angle(theta_b - theta) - angle_obs]`` has the Jacobians

    d/d a = [[-c, -s,  p_y],       d/d b = [[ c, s, 0],
             [ s, -c, -p_x],                [-s, c, 0],
             [ 0,  0,  -1 ]]                [ 0, 0, 1]]      (c, s = cos, sin theta)

This is the cross factor below (b a cross, the angle difference modulo pi/2) and the odometry
factor between two robot poses (b a pose, modulo 2 pi; ceilnav.estimation.residuals).

The cross factor: a robot at pose ``x`` sees a cross ``m = (x_m, y_m, theta_m)`` at ``(p, phi)``
in its frame (ceilnav.model.observations). The predicted observation is the seed's 1.2 with
``k = 1``:

    p_hat   = R(theta)^T (m_xy - x_xy)
    phi_hat = theta_m - theta            (modulo pi/2)

and the residual is ``r = [p_hat - p, quarter_diff(phi_hat, phi)]`` (3,). The orientation
residual is wrapped modulo pi/2: the cross's symmetry is resolved against the current estimate.

Example:
    >>> import numpy as np
    >>> r, J, Jm = cross_residual(np.zeros(3), np.array([[1.0, 2.0, 0.1]]),
    ...                           np.array([[1.0, 2.0]]), np.array([0.1]))
    >>> bool(np.abs(r).max() < 1e-15), J[0, 0, 2].item(), J[0, 1, 2].item()
    (True, 2.0, -1.0)
"""

from __future__ import annotations

import numpy as np

from ceilnav.model.angles import quarter_diff


def planar_between(pose, point, point_jacobian: bool = True):
    """(p_x (N,), p_y (N,), J_pose (N, 3, 3), J_point (N, 3, 3) or None) of p = R^T (b - a).

    pose (3,) or (N, 3): a; point (N, 2+): b's x, y in the first two columns. The Jacobians
    include the angle row (-1 for the pose's theta, +1 for the point's); see the module doc.
    """
    pose = np.asarray(pose, float)
    c, s = np.cos(pose[..., 2]), np.sin(pose[..., 2])
    dx, dy = point[:, 0] - pose[..., 0], point[:, 1] - pose[..., 1]
    px, py = c * dx + s * dy, -s * dx + c * dy
    n = len(point)
    J_pose = np.zeros((n, 3, 3))
    J_pose[:, 0, 0], J_pose[:, 0, 1], J_pose[:, 0, 2] = -c, -s, py
    J_pose[:, 1, 0], J_pose[:, 1, 1], J_pose[:, 1, 2] = s, -c, -px
    J_pose[:, 2, 2] = -1.0
    if not point_jacobian:
        return px, py, J_pose, None
    J_point = np.zeros((n, 3, 3))
    J_point[:, 0, 0], J_point[:, 0, 1] = c, s
    J_point[:, 1, 0], J_point[:, 1, 1] = -s, c
    J_point[:, 2, 2] = 1.0
    return px, py, J_pose, J_point


def cross_residual(pose, marker, p, phi, marker_jacobian: bool = True):
    """Residuals (N, 3) and Jacobians wrt the pose (N, 3, 3) and the marker (N, 3, 3).

    pose (3,) or (N, 3), marker (N, 3), p (N, 2), phi (N,). With ``marker_jacobian=False`` the
    third result is None (the hot path of the localizer needs only the pose Jacobian).
    """
    pose = np.asarray(pose, float)
    px, py, J_pose, J_marker = planar_between(pose, marker, marker_jacobian)
    r = np.empty((len(marker), 3))
    r[:, 0], r[:, 1] = px - p[:, 0], py - p[:, 1]
    r[:, 2] = quarter_diff(marker[:, 2] - pose[..., 2], phi)
    return r, J_pose, J_marker


def observation_information(cov_p, sigma_phi):
    """(N, 3, 3) information (inverse covariance) of the residuals of ``cross_residual``."""
    n = len(sigma_phi)
    W = np.zeros((n, 3, 3))
    W[:, :2, :2] = np.linalg.inv(cov_p)
    W[:, 2, 2] = 1.0 / np.asarray(sigma_phi) ** 2
    return W
