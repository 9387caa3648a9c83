"""Whitened residuals and Jacobians of the survey's factors, vectorised (see survey.solve.graph).

Detections go through ``Camera.project``: the pixel Jacobians are its analytic
``dq/dpose`` and ``dq/dlandmark``. The image angle's Jacobian is not provided by the model; it is
taken by forward differences through the same ``Camera.project`` (step 1e-7): with respect to the
cross's theta (exactly -+1 for a conformal image), the pose's theta, and the cross's x, y (non-zero
only with distortion or tilt; the pose's x, y enter as minus the cross's, since only m - r counts).
With a cross's ceiling depth as a variable (``depth_jacobian``), the pixel part of ``dr/d depth`` is
the model's ``dq/d depth`` (``Camera.project(get_depth_gradient=True)``), the angle part again a
forward difference (the arms' image directions change with depth only through distortion/tilt).

Odometry ``e = [R(th_i)^T (t_j - t_i) - d_xy, wrap_pi(th_j - th_i - d_th)]``:
``de/dt_i = -R^T``, ``de/dt_j = R^T``, ``de_xy/dth_i = (e'_y, -e'_x)`` with ``e' = R^T (t_j - t_i)``,
``de_th/dth_i = -1``, ``de_th/dth_j = 1``.
"""

from __future__ import annotations

import numpy as np

from ceilnav.angles import quarter_diff, wrap_pi
from ceilnav.camera import Camera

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
    # one call for the point and the four angle perturbations (cross x, y, theta; pose theta)
    nb = 6 if depth_jacobian else 5  # (and a sixth for the depth)
    Ps = np.concatenate([P] * nb)
    Ls = np.concatenate([L] * nb)
    for b, col in enumerate((0, 1, 2)):
        Ls[(b + 1) * k:(b + 2) * k, col] += FD_STEP
    Ps[4 * k:5 * k, 2] += FD_STEP
    ds = None if d is None else np.concatenate([d] * nb)
    if depth_jacobian:
        if d is None:
            raise ValueError("depth_jacobian needs the crosses' depths")
        ds[5 * k:] += FD_STEP
        q, th_all, dq_dpose, dq_dlm, dq_dd = camera.project(Ps, Ls, ds, get_gradients=True,
                                                            get_depth_gradient=True)
    else:
        q, th_all, dq_dpose, dq_dlm = camera.project(Ps, Ls, ds, get_gradients=True)
    q, th, dq_dpose, dq_dlm = q[:k], th_all[:k], dq_dpose[:k], dq_dlm[:k]
    r[:, :2] = (q - uv) / sigma_px[:, None]
    r[:, 2] = quarter_diff(th, theta) / sigma_theta
    J_pose = np.zeros((k, 3, 3))
    J_lm = np.zeros((k, 3, 3))
    J_pose[:, :2, :] = dq_dpose / sigma_px[:, None, None]
    J_lm[:, :2, :2] = dq_dlm / sigma_px[:, None, None]
    for b in range(3):  # d theta_i / d (x_m, y_m, theta_m)
        J_lm[:, 2, b] = quarter_diff(th_all[(b + 1) * k:(b + 2) * k], th) / FD_STEP
    J_pose[:, 2, 2] = quarter_diff(th_all[4 * k:5 * k], th) / FD_STEP
    J_pose[:, 2, :2] = -J_lm[:, 2, :2]
    J_pose[:, 2, :] /= sigma_theta[:, None]
    J_lm[:, 2, :] /= sigma_theta[:, None]
    if not depth_jacobian:
        return r, J_pose, J_lm
    J_d = np.empty((k, 3))
    J_d[:, :2] = dq_dd[:k] / sigma_px[:, None]
    J_d[:, 2] = quarter_diff(th_all[5 * k:], th) / FD_STEP / sigma_theta
    return r, J_pose, J_lm, J_d


def odometry_residuals(poses, i, j, delta, sqrt_info, jacobians: bool = True):
    """Whitened odometry residuals (E, 3) and Jacobians wrt pose i and pose j (E, 3, 3)."""
    a, b = poses[i], poses[j]
    c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
    dx, dy = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    px, py = c * dx + s * dy, -s * dx + c * dy
    e = np.stack([px - delta[:, 0], py - delta[:, 1],
                  wrap_pi(b[:, 2] - a[:, 2] - delta[:, 2])], -1)
    r = np.einsum("nij,nj->ni", sqrt_info, e)
    if not jacobians:
        return r
    n = len(a)
    Ji = np.zeros((n, 3, 3))
    Ji[:, 0, 0], Ji[:, 0, 1], Ji[:, 0, 2] = -c, -s, py
    Ji[:, 1, 0], Ji[:, 1, 1], Ji[:, 1, 2] = s, -c, -px
    Ji[:, 2, 2] = -1.0
    Jj = np.zeros((n, 3, 3))
    Jj[:, 0, 0], Jj[:, 0, 1] = c, s
    Jj[:, 1, 0], Jj[:, 1, 1] = -s, c
    Jj[:, 2, 2] = 1.0
    return r, sqrt_info @ Ji, sqrt_info @ Jj


def prior_residuals(lms, idx, mean, sqrt_info):
    """Whitened prior residuals (P, 3) on crosses; the Jacobian is sqrt_info itself."""
    e = lms[idx] - mean
    e[:, 2] = quarter_diff(lms[idx, 2], mean[:, 2])
    return np.einsum("nij,nj->ni", sqrt_info, e)


def huber_rho(x, k):
    """Huber loss of residual norms x: x^2/2 inside k, k|x| - k^2/2 outside (GTSAM's form)."""
    x = np.abs(x)
    return np.where(x <= k, 0.5 * x * x, k * x - 0.5 * k * k)


def huber_weight(x, k):
    """IRLS weight rho'(x)/x of the Huber loss."""
    x = np.abs(x)
    return np.where(x <= k, 1.0, k / np.maximum(x, 1e-300))
