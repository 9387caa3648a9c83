"""Residuals of the planar cross factor, with their Jacobians, vectorised.

A robot at pose ``x = (x, y, theta)`` sees a cross ``m = (x_m, y_m, theta_m)`` at ``(p, phi)`` in
its frame (ceilnav.model.observations). The predicted observation is the seed's 1.2 with ``k = 1``:

    p_hat   = R(theta)^T (m_xy - x_xy)
    phi_hat = theta_m - theta            (modulo pi/2)

and the residual is ``r = [p_hat - p, quarter_diff(phi_hat, phi)]`` (3,). The orientation
residual is wrapped modulo pi/2: the cross's symmetry is resolved against the current estimate.

Jacobians:  d p_hat / d x_xy = -R^T,   d p_hat / d theta = (p_hat_y, -p_hat_x),
            d p_hat / d m_xy = R^T,    d phi_hat / d theta = -1,  d phi_hat / d theta_m = 1.
"""

from __future__ import annotations

import numpy as np

from ceilnav.model.angles import quarter_diff


def cross_residual(pose, marker, p, phi, marker_jacobian: bool = True):
    """Residuals (N, 3) and Jacobians wrt the pose (N, 3, 3) and the marker (N, 3, 3).

    pose (3,) or (N, 3), marker (N, 3), p (N, 2), phi (N,). With ``marker_jacobian=False`` the
    third result is None (the hot path of the localizer needs only the pose Jacobian).
    """
    pose = np.asarray(pose, float)
    c, s = np.cos(pose[..., 2]), np.sin(pose[..., 2])
    dx, dy = marker[:, 0] - pose[..., 0], marker[:, 1] - pose[..., 1]
    px, py = c * dx + s * dy, -s * dx + c * dy
    n = len(marker)
    r = np.empty((n, 3))
    r[:, 0], r[:, 1] = px - p[:, 0], py - p[:, 1]
    r[:, 2] = quarter_diff(marker[:, 2] - pose[..., 2], phi)
    J_pose = np.zeros((n, 3, 3))
    J_pose[:, 0, 0], J_pose[:, 0, 1], J_pose[:, 0, 2] = -c, -s, py
    J_pose[:, 1, 0], J_pose[:, 1, 1], J_pose[:, 1, 2] = s, -c, -px
    J_pose[:, 2, 2] = -1.0
    if not marker_jacobian:
        return r, J_pose, None
    J_marker = np.zeros((n, 3, 3))
    J_marker[:, 0, 0], J_marker[:, 0, 1] = c, s
    J_marker[:, 1, 0], J_marker[:, 1, 1] = -s, c
    J_marker[:, 2, 2] = 1.0
    return r, J_pose, J_marker


def observation_information(cov_p, sigma_phi):
    """(N, 3, 3) information (inverse covariance) of the residuals of ``cross_residual``."""
    n = len(sigma_phi)
    W = np.zeros((n, 3, 3))
    W[:, :2, :2] = np.linalg.inv(cov_p)
    W[:, 2, 2] = 1.0 / np.asarray(sigma_phi) ** 2
    return W
