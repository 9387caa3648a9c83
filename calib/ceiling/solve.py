"""The joint solve: camera parameters and every frame's robot pose, by robust sparse least squares.

Unknowns ``x = [T_world_robot_0 .. T_world_robot_{N-1} (3N), calibration parameters (P)]``.
Residuals, each whitened by its noise:

- every associated detection (frame i, map cross j), through the one measurement model:
  ``[(q(T_i, m_j; camera) - q_obs) / sigma_px,  quarter_diff(theta_i(T_i, m_j), theta_obs) /
  sigma_theta]`` (3,). Pixel gradients with respect to the pose are ``Camera.project``'s
  analytic ones; the angle's and the calibration parameters' are central finite differences.
- every odometry increment between frames i and i+1 (the noise model of ceilnav.model.odometry):
  ``L_i [R(theta_i)^T (t_{i+1} - t_i) - s d_xy,  wrap(theta_{i+1} - theta_i - d_theta)]`` (3,)
  with ``L_i^T L_i = Q_i^-1`` and ``s`` the odometry scale.

Robust loss: Huber on the Mahalanobis length ``m`` of each detection's residual (quadratic up to
``huber`` sigmas), by iteratively reweighted least squares inside Levenberg-Marquardt (Marquardt
scaling ``diag(J^T J)``): the estimation core's driver (ceilnav.estimation.lm), damped from
``lambda = 1e-4``, tenfold up on a failed step, tenfold down (to 1e-9 at least) on a kept one.
The cost it minimises is ``F = sum rho(m) + 1/2 sum |r_odo|^2`` (ceilnav.estimation.robust);
``Solution.cost`` reports ``2 F`` (``sum m^2`` inside the threshold). The sparse normal
equations are solved by their structure (ceilnav.estimation.banded_schur: banded Cholesky of
the pose block, Schur complement for the calibration). The odometry factor and its
square-root information are ceilnav.estimation.residuals'.

Example (see tests/test_calib_ceiling.py for whole drives):
    prob = Problem(base_cam, mirrored, xyt, z, frame, landmark, uv, theta, sigma_px, sigma_theta,
                   odo_delta, odo_sqrt_info)
    sol = solve(prob, poses0, params0, free=["h_m", "mount.x", "mount.y", "mount.theta"])
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ceilnav.estimation import lm
from ceilnav.estimation.banded_schur import BlockSolver, DampedBlock
from ceilnav.estimation.residuals import odometry_residual
from ceilnav.estimation.robust import huber_rho, huber_weight
from ceilnav.model.angles import quarter_diff, wrap_pi
from ceilnav.model.camera import Camera

from calib.ceiling.params import CAMERA_NAMES, camera_from_params, step_of, wrap_mount_theta


@dataclass
class Problem:
    """Fixed data of a solve. Detection arrays (K,) / (K, 2) hold associated detections only."""

    base: Camera  # lens and image size; the parameters replace the rest
    mirrored: bool
    map_xyt: np.ndarray  # (M, 3)
    map_z: np.ndarray  # (M,) NaN: reference ceiling
    frame: np.ndarray  # (K,) frame index
    landmark: np.ndarray  # (K,) map index
    uv: np.ndarray  # (K, 2)
    theta: np.ndarray  # (K,)
    sigma_px: np.ndarray  # (K,)
    sigma_theta: float
    odo_delta: np.ndarray  # (N-1, 3) odometry increments, robot frame
    odo_L: np.ndarray  # (N-1, 3, 3) square-root information of the increments
    n_frames: int
    huber: float = 3.0

    def camera(self, params: dict) -> Camera:
        return camera_from_params(self.base, self.mirrored, params)


@dataclass
class Solution:
    poses: np.ndarray  # (N, 3)
    params: dict
    free: list
    cost: float  # 2 F: sum of rho-scaled squares over detections and odometry (whitened)
    J: sp.csr_matrix  # whitened, robust-weighted Jacobian at the solution
    r: np.ndarray  # the matching residual vector
    det_residual: np.ndarray  # (K, 3) unweighted whitened detection residuals (u, v, theta)
    pixel_residual: np.ndarray  # (K, 2) pixels
    weights: np.ndarray  # (K,) Huber weights
    iterations: int
    stop_reason: str = lm.REL_TOL  # ceilnav.estimation.lm's


def detection_residuals(prob: Problem, cam: Camera, poses):
    """Whitened residuals (K, 3) of the associated detections from robot poses (N, 3)."""
    P = poses[prob.frame]
    lm = prob.map_xyt[prob.landmark]
    depth = cam.depth_of(prob.map_z[prob.landmark])
    q, th = cam.project(P, lm, depth)
    r = np.empty((len(P), 3))
    r[:, :2] = (q - prob.uv) / prob.sigma_px[:, None]
    r[:, 2] = quarter_diff(th, prob.theta) / prob.sigma_theta
    return r


def _detection_jacobians(prob: Problem, cam: Camera, poses):
    """Residuals (K, 3), pixels (K, 2) and pose Jacobians (K, 3, 3) of the detections."""
    P = poses[prob.frame]
    lm = prob.map_xyt[prob.landmark]
    depth = cam.depth_of(prob.map_z[prob.landmark])
    q, th, dq_dpose, _ = cam.project(P, lm, depth, get_gradients=True)
    k = len(P)
    r = np.empty((k, 3))
    r[:, :2] = (q - prob.uv) / prob.sigma_px[:, None]
    r[:, 2] = quarter_diff(th, prob.theta) / prob.sigma_theta
    J = np.empty((k, 3, 3))
    J[:, :2, :] = dq_dpose / prob.sigma_px[:, None, None]
    for c, h in enumerate((1e-6, 1e-6, 1e-7)):  # the angle: central differences per pose axis
        e = np.zeros(3)
        e[c] = h
        _, tp = cam.project(P + e, lm, depth)
        _, tm = cam.project(P - e, lm, depth)
        J[:, 2, c] = quarter_diff(tp, tm) / (2 * h) / prob.sigma_theta
    return r, q - prob.uv, J


def odometry_residuals(prob: Problem, poses, scale: float):
    """Whitened odometry residuals (N-1, 3) and Jacobians wrt pose i, pose i+1 and the scale."""
    i = np.arange(prob.n_frames - 1)
    return odometry_residual(poses, i, i + 1, prob.odo_delta, prob.odo_L, scale=scale)


def linearize(prob: Problem, poses, params: dict, free: list):
    """F (the robust cost), weighted residual vector and sparse Jacobian, plus the detection
    parts."""
    cam = prob.camera(params)
    n, k = prob.n_frames, len(prob.frame)
    cam_free = [f for f in free if f in CAMERA_NAMES]
    col = {name: 3 * n + i for i, name in enumerate(free)}
    r_det, r_px, J_det = _detection_jacobians(prob, cam, poses)
    m = np.linalg.norm(r_det, axis=1)
    w, rho = huber_weight(m, prob.huber), huber_rho(m, prob.huber)
    sw = np.sqrt(w)
    # finite differences of the detection residuals for the camera parameters
    J_cal = np.zeros((k, 3, len(cam_free)))
    for i, name in enumerate(cam_free):
        h = step_of(name, params[name])
        pp, pm = dict(params), dict(params)
        pp[name] += h
        pm[name] -= h
        rp = detection_residuals(prob, prob.camera(pp), poses)
        rm = detection_residuals(prob, prob.camera(pm), poses)
        d = (rp - rm) / (2 * h)
        d[:, 2] = quarter_diff(rp[:, 2] * prob.sigma_theta, rm[:, 2] * prob.sigma_theta) / (
            2 * h) / prob.sigma_theta
        J_cal[:, :, i] = d
    rows, cols, vals = [], [], []
    det_rows = np.arange(3 * k).reshape(k, 3)
    f3 = 3 * prob.frame
    for a in range(3):
        for c in range(3):
            rows.append(det_rows[:, a])
            cols.append(f3 + c)
            vals.append(sw * J_det[:, a, c])
        for i, name in enumerate(cam_free):
            rows.append(det_rows[:, a])
            cols.append(np.full(k, col[name]))
            vals.append(sw * J_cal[:, a, i])
    r_parts = [(sw[:, None] * r_det).ravel()]
    cost = float(rho.sum())
    scale = params.get("odometry_scale", 1.0)
    if n > 1:
        r_o, Ja, Jb, Js = odometry_residuals(prob, poses, scale)
        base = 3 * k
        o_rows = base + np.arange(3 * (n - 1)).reshape(n - 1, 3)
        i3 = 3 * np.arange(n - 1)
        for a in range(3):
            for c in range(3):
                rows += [o_rows[:, a], o_rows[:, a]]
                cols += [i3 + c, i3 + 3 + c]
                vals += [Ja[:, a, c], Jb[:, a, c]]
            if "odometry_scale" in col:
                rows.append(o_rows[:, a])
                cols.append(np.full(n - 1, col["odometry_scale"]))
                vals.append(Js[:, a])
        r_parts.append(r_o.ravel())
        cost += 0.5 * float(np.sum(r_o ** 2))
    r = np.concatenate(r_parts)
    J = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(len(r), 3 * n + len(free)))
    return cost, r, J, r_det, r_px, w


def robust_cost(prob: Problem, poses, params: dict) -> float:
    """F at poses (N, 3) and params: ``sum rho(m) + 1/2 sum |r_odo|^2``."""
    cam = prob.camera(params)
    m = np.linalg.norm(detection_residuals(prob, cam, poses), axis=1)
    cost = float(huber_rho(m, prob.huber).sum())
    if prob.n_frames > 1:
        cost += 0.5 * float(np.sum(
            odometry_residuals(prob, poses, params.get("odometry_scale", 1.0))[0] ** 2))
    return cost


def _apply(poses, params, free, dx, n):
    new_poses = poses + dx[:3 * n].reshape(n, 3)
    new_poses[:, 2] = wrap_pi(new_poses[:, 2])
    new_params = dict(params)
    for i, name in enumerate(free):
        new_params[name] = params[name] + float(dx[3 * n + i])
    return new_poses, wrap_mount_theta(new_params)


DAMPING = lm.Damping(initial=1e-4, floor=1e-9)


def solve(prob: Problem, poses0, params0: dict, free: list, max_iterations: int = 40,
          tol: float = 1e-9) -> Solution:
    """Levenberg-Marquardt with Huber IRLS from poses0 (N, 3) and params0 (all parameter values).

    Stops when a kept step lowers the cost by less than ``tol`` (relative), when no damped step
    lowers it, or after ``max_iterations`` (``Solution.stop_reason``).
    """
    n = prob.n_frames
    last = {}  # the latest linearisation: its point and linearize's parts

    def normal_equations(x):
        parts = linearize(prob, *x, free)
        last.update(x=x, parts=parts)
        F, r, J = parts[:3]
        return lm.NormalEquations((J.T @ J).tocsc(), J.T @ r, F)

    def cost(x):
        try:
            return robust_cost(prob, *x)
        except ValueError:  # e.g. a depth gone negative
            return np.inf

    res = lm.minimize((np.array(poses0, float), dict(params0)), cost, normal_equations,
                      DampedBlock(3 * n), lambda x, dx: _apply(*x, free, dx, n), DAMPING,
                      max_iterations, tol)
    poses, params = res.x
    if last.get("x") is not res.x:  # the Jacobian and residuals at the solution
        normal_equations(res.x)
    F, r, J, r_det, r_px, w = last["parts"]
    return Solution(poses, params, list(free), 2.0 * F, J, r, r_det, r_px, w, res.iterations,
                    res.stop_reason)


def noise_factors(sol: Solution, n_det: int, max_rows: int = 900, seed: int = 0):
    """Ratios (pixel, angle) of the actual detection noise to the assumed one, from redundancy.

    Variance component estimation: for the residual rows of a group, ``sum(r^2) / sum(1 - h_ii)``
    with ``h_ii`` the diagonal of the hat matrix ``J (J^T J)^-1 J^T`` (its complement is each
    row's redundancy: a frame's pose soaks up 3 of its detections' residuals). The redundancy
    is averaged over at most ``max_rows`` detections (a fixed random subset) and scaled up. A
    tiny ridge keeps J^T J invertible while a parameter is still undetermined.
    """
    J = sol.J
    H = (J.T @ J).tocsc()
    H = H + sp.diags(1e-9 * np.maximum(H.diagonal(), 1e-12))
    pick = np.arange(n_det)
    if n_det > max_rows:
        pick = np.sort(np.random.default_rng(seed).choice(n_det, max_rows, replace=False))
    rows = J[(3 * pick[:, None] + np.arange(3)).ravel()]
    X = BlockSolver(H, 3 * sol.poses.shape[0]).solve(rows.T.toarray())
    h = np.asarray((rows.multiply(X.T)).sum(1)).ravel().reshape(-1, 3)
    red = (1.0 - h).mean(0) * n_det  # (3,) redundancy of the u, v and angle rows
    r2 = (sol.r[:3 * n_det] ** 2).reshape(-1, 3).sum(0)
    f_px = np.sqrt(r2[:2].sum() / max(red[:2].sum(), 1.0))
    f_t = np.sqrt(r2[2] / max(red[2], 1.0))
    return float(f_px), float(f_t)
