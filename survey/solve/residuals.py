"""Whitened residuals and Jacobians of the survey's factors, vectorised (see survey.solve.graph).

Detections go through ``Camera.project``: the pixel Jacobians are its analytic
``dq/dpose`` and ``dq/dlandmark``. The image angle's derivative with respect to the cross's
orientation relative to the robot (psi = theta_m - theta_r) is the model's too
(``get_angle_gradient``: exactly -+1 for a conformal image). Its dependence on where the point is
in the image needs the lens's second derivatives, which mrcal does not give, so it is taken by
forward differences through the same ``Camera.project`` (step 1e-7) in the cross's x and y (non-zero
only with distortion, fx != fy or tilt); the pose's x, y enter as minus the cross's, and the pose's
theta as ``-d theta/d psi`` plus the point's turn, ``p = R(theta_r)^T (m - r)``,
``dp/d theta_r = (p_y, -p_x)``, ``d theta/dp = (d theta/dm) R(theta_r)``.
With a cross's ceiling depth as a variable (``depth_jacobian``), the pixel part of ``dr/d depth`` is
the model's ``dq/d depth`` (``Camera.project(get_depth_gradient=True)``), the angle part again a
forward difference (the arms' image directions change with depth only through distortion/tilt).

Priors on crosses: ``S (m_j - mu)`` with the orientation wrapped modulo pi/2; the Jacobian is S.
The odometry factor and the Huber loss are the estimation core's (ceilnav.estimation.residuals,
ceilnav.estimation.robust).

Example (see tests/test_survey_solve.py for the Jacobians against finite differences):
    r, J_pose, J_lm = detection_residuals(camera, poses, lms, g.det_pose, g.det_lm, g.det_uv,
                                          g.det_theta, g.det_sigma_px, g.det_sigma_theta)
"""

from __future__ import annotations

import numpy as np

from ceilnav.model.angles import quarter_diff
from ceilnav.model.camera import Camera

FD_STEP = 1e-7


def detection_residuals(camera: Camera, poses, lms, pose_idx, lm_idx, uv, theta, sigma_px,
                        sigma_theta, depth=None, jacobians: bool = True,
                        depth_jacobian: bool = False):
    """Whitened detection residuals r (K, 3) and Jacobians J_pose (K, 3, 3), J_lm (K, 3, 3).

    poses (N, 3), lms (M, 3); pose_idx, lm_idx (K,); uv (K, 2); theta (K,); sigma_px,
    sigma_theta (K,); depth (M,) or None (h_m). With ``depth_jacobian`` (needs depth) also
    J_depth (K, 3): the residual's derivative with respect to its cross's depth.
    """
    P, L = poses[pose_idx], lms[lm_idx]
    d = None if depth is None else depth[lm_idx]
    k = len(P)
    r = np.empty((k, 3))
    if k == 0:
        if not jacobians:
            return r
        empty = (r, np.zeros((0, 3, 3)), np.zeros((0, 3, 3)))
        return empty + (np.zeros((0, 3)),) if depth_jacobian else empty
    if not jacobians:
        q, th = camera.project(P, L, d)
        r[:, :2] = (q - uv) / sigma_px[:, None]
        r[:, 2] = quarter_diff(th, theta) / sigma_theta
        return r
    # the point with the model's gradients; then only the image angle at the perturbations of
    # the point: the cross's x and y (and its depth); the orientation's derivative is the
    # model's own (get_angle_gradient)
    nb = 3 if depth_jacobian else 2
    Ps = np.concatenate([P] * nb)
    Ls = np.concatenate([L] * nb)
    Ls[:k, 0] += FD_STEP
    Ls[k:2 * k, 1] += FD_STEP
    ds = None if d is None else np.concatenate([d] * nb)
    if depth_jacobian:
        if d is None:
            raise ValueError("depth_jacobian needs the crosses' depths")
        ds[2 * k:] += FD_STEP
        q, th, dq_dpose, dq_dlm, dq_dd, dth_dpsi = camera.project(
            P, L, d, get_gradients=True, get_depth_gradient=True, get_angle_gradient=True)
    else:
        q, th, dq_dpose, dq_dlm, dth_dpsi = camera.project(P, L, d, get_gradients=True,
                                                           get_angle_gradient=True)
    th_fd = camera.project(Ps, Ls, ds)[1]  # (nb k,)
    r[:, :2] = (q - uv) / sigma_px[:, None]
    r[:, 2] = quarter_diff(th, theta) / sigma_theta
    J_pose = np.zeros((k, 3, 3))
    J_lm = np.zeros((k, 3, 3))
    J_pose[:, :2, :] = dq_dpose / sigma_px[:, None, None]
    J_lm[:, :2, :2] = dq_dlm / sigma_px[:, None, None]
    for b in range(2):  # d theta_i / d (x_m, y_m), through the lens (zero for a conformal one)
        J_lm[:, 2, b] = quarter_diff(th_fd[b * k:(b + 1) * k], th) / FD_STEP
    J_lm[:, 2, 2] = dth_dpsi
    # the pose: its x, y enter as minus the cross's; its theta turns psi and moves the point,
    # p = R(theta_r)^T (m - r), dp/dtheta_r = (p_y, -p_x), d theta_i/dp = (d theta_i/dm) R(theta_r)
    c, s_ = np.cos(P[:, 2]), np.sin(P[:, 2])
    dx, dy = L[:, 0] - P[:, 0], L[:, 1] - P[:, 1]
    px, py = c * dx + s_ * dy, -s_ * dx + c * dy
    g0, g1 = J_lm[:, 2, 0], J_lm[:, 2, 1]
    J_pose[:, 2, 2] = -dth_dpsi + (g0 * c + g1 * s_) * py - (-g0 * s_ + g1 * c) * px
    J_pose[:, 2, :2] = -J_lm[:, 2, :2]
    J_pose[:, 2, :] /= sigma_theta[:, None]
    J_lm[:, 2, :] /= sigma_theta[:, None]
    if not depth_jacobian:
        return r, J_pose, J_lm
    J_d = np.empty((k, 3))
    J_d[:, :2] = dq_dd / sigma_px[:, None]
    J_d[:, 2] = quarter_diff(th_fd[2 * k:], th) / FD_STEP / sigma_theta
    return r, J_pose, J_lm, J_d


def prior_residuals(lms, idx, mean, sqrt_info):
    """Whitened prior residuals (P, 3) on crosses; the Jacobian is sqrt_info itself."""
    e = lms[idx] - mean
    e[:, 2] = quarter_diff(lms[idx, 2], mean[:, 2])
    return np.einsum("nij,nj->ni", sqrt_info, e)
