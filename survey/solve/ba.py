"""Sparse robust Levenberg-Marquardt bundle adjustment over all robot poses and crosses.

Cost (survey.solve.graph):  F(x) = sum_k rho(|r_k|) + 1/2 sum_e |S_e e_e|^2 + 1/2 sum_p |S_p e_p|^2
+ sum_j rho_z((d_j - d0_j) / sigma_z) with Huber's rho on the detections (and on the depth prior
of the crosses whose depth is a variable; the depth columns come from the model's dq/d depth). Each iteration linearises every factor at once (vectorised,
Camera.project's analytic pixel Jacobians), builds the sparse Jacobian J (rows: 3 per factor,
columns: the free parameters) in one ``scipy.sparse`` call, reweights the robust rows (IRLS,
``w = rho'(|r|)/|r|``, whose gradient ``J^T W r`` is the true gradient of F), and solves the damped
normal equations ``(J^T W J + lambda diag(J^T W J)) dx = -J^T W r`` with a sparse LU factorisation
(SuperLU, minimum-degree ordering on A^T + A, symmetric mode without pivoting; CHOLMOD is
not available). A step is kept when F
decreases (lambda / 10), else lambda * 10. Angles are updated additively and wrapped.

Example (see tests/test_survey_solve.py for a whole drive):

    res = solve_graph(camera, graph, poses0, lms0)
    res.poses, res.landmarks, res.cost, res.iterations
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu

from ceilnav.angles import wrap_pi, wrap_quarter
from ceilnav.camera import Camera
from survey.solve.graph import Graph
from survey.solve.residuals import (detection_residuals, huber_rho, huber_weight,
                                    odometry_residuals, prior_residuals)


@dataclass
class BAResult:
    poses: np.ndarray  # (N, 3)
    landmarks: np.ndarray  # (M, 3)
    cost: float
    iterations: int
    converged: bool
    det_residuals: np.ndarray  # (K, 3) whitened, at the solution
    history: list  # cost per iteration
    depth: np.ndarray | None = None  # (M,) ceiling depths at the solution (None: h_m throughout)


def _depths(camera: Camera, g: Graph, depth=None):
    """(M,) the crosses' current depths, or None when all sit at h_m and none is a variable."""
    if depth is not None:
        return np.asarray(depth, float)
    if g.depth is not None:
        return np.asarray(g.depth, float)
    if g.n_depths:
        return np.full(g.n_landmarks, float(camera.h_m))
    return None


def depth_prior_residuals(g: Graph, depth) -> np.ndarray:
    """(D,) whitened depth prior residuals of the crosses whose depth is a variable."""
    j = g.depth_crosses
    return (depth[j] - g.depth_prior[j]) / g.depth_prior_sigma


def total_cost(camera: Camera, g: Graph, poses, lms, depth=None) -> float:
    """F(x): the robust cost of the graph at poses (N, 3), crosses (M, 3), depths (M,)."""
    depth = _depths(camera, g, depth)
    r = detection_residuals(camera, poses, lms, g.det_pose, g.det_lm, g.det_uv, g.det_theta,
                            g.det_sigma_px, g.det_sigma_theta, depth, jacobians=False)
    f = float(huber_rho(np.linalg.norm(r, axis=1), g.huber_k).sum())
    if len(g.odo_i):
        e = odometry_residuals(poses, g.odo_i, g.odo_j, g.odo_delta, g.odo_sqrt_info, False)
        f += 0.5 * float(np.sum(e * e))
    if len(g.prior_lm):
        e = prior_residuals(lms, g.prior_lm, g.prior_mean, g.prior_sqrt_info)
        f += 0.5 * float(np.sum(e * e))
    if g.n_depths:
        f += float(huber_rho(depth_prior_residuals(g, depth), g.depth_prior_k).sum())
    return f


class _Linearizer:
    """Sparse structure of J, built once; values refreshed per iteration."""

    def __init__(self, g: Graph):
        self.g = g
        n3 = 3 * g.n_poses
        K, E, P = g.n_detections, len(g.odo_i), len(g.prior_lm)
        self.n_rows = 3 * (K + E + P)
        rows, cols = [], []
        # detections: 3 rows x (3 pose + 3 landmark) columns
        base = 3 * np.arange(K)
        pc = 3 * g.det_pose
        lc = n3 + 3 * g.det_lm
        rr = base[:, None, None] + np.arange(3)[None, :, None]  # (K, 3, 1)
        cc = np.concatenate([pc[:, None] + np.arange(3), lc[:, None] + np.arange(3)], 1)  # (K, 6)
        rows.append(np.broadcast_to(rr, (K, 3, 6)).ravel())
        cols.append(np.broadcast_to(cc[:, None, :], (K, 3, 6)).ravel())
        base = 3 * K + 3 * np.arange(E)
        rr = base[:, None, None] + np.arange(3)[None, :, None]
        cc = np.concatenate([3 * g.odo_i[:, None] + np.arange(3),
                             3 * g.odo_j[:, None] + np.arange(3)], 1)
        rows.append(np.broadcast_to(rr, (E, 3, 6)).ravel())
        cols.append(np.broadcast_to(cc[:, None, :], (E, 3, 6)).ravel())
        base = 3 * (K + E) + 3 * np.arange(P)
        rr = base[:, None, None] + np.arange(3)[None, :, None]
        cc = n3 + 3 * g.prior_lm[:, None] + np.arange(3)
        rows.append(np.broadcast_to(rr, (P, 3, 3)).ravel())
        cols.append(np.broadcast_to(cc[:, None, :], (P, 3, 3)).ravel())
        D = g.n_depths
        if D:  # the depth columns of the detection rows, then one prior row per depth
            dp = g.depth_param()[g.det_lm]  # (K,) -1: the cross's depth is not a variable
            self.det_has_d = dp >= 0
            kd = np.flatnonzero(self.det_has_d)
            rows.append((3 * kd[:, None] + np.arange(3)).ravel())
            cols.append(np.repeat(dp[kd], 3))
            rows.append(3 * (K + E + P) + np.arange(D))
            cols.append(3 * (g.n_poses + g.n_landmarks) + np.arange(D))
            self.n_rows += D
        rows, cols = np.concatenate(rows), np.concatenate(cols)
        self.free = g.free_params()
        col_map = np.full(g.n_params, -1)
        col_map[self.free] = np.arange(len(self.free))
        cols = col_map[cols]
        self.keep = cols >= 0
        self.rows, self.cols = rows[self.keep], cols[self.keep]

    def linearize(self, camera, poses, lms, depth=None):
        """(r (R,), J (R, F) csr, det_norms (K,), weights per row (R,))."""
        g = self.g
        depth = _depths(camera, g, depth)
        D = g.n_depths
        out = detection_residuals(camera, poses, lms, g.det_pose, g.det_lm, g.det_uv,
                                  g.det_theta, g.det_sigma_px, g.det_sigma_theta, depth,
                                  depth_jacobian=bool(D))
        rd, Jp, Jl = out[:3]
        vals = [np.concatenate([Jp, Jl], 2).ravel()]
        res = [rd.ravel()]
        if len(g.odo_i):
            ro, Ji, Jj = odometry_residuals(poses, g.odo_i, g.odo_j, g.odo_delta, g.odo_sqrt_info)
            vals.append(np.concatenate([Ji, Jj], 2).ravel())
            res.append(ro.ravel())
        if len(g.prior_lm):
            res.append(prior_residuals(lms, g.prior_lm, g.prior_mean, g.prior_sqrt_info).ravel())
            vals.append(g.prior_sqrt_info.ravel())
        if D:
            vals.append(out[3][self.det_has_d].ravel())
            rz = depth_prior_residuals(g, depth)
            res.append(rz)
            vals.append(np.full(D, 1.0 / g.depth_prior_sigma))
        data = np.concatenate(vals)[self.keep]
        J = sp.csr_matrix((data, (self.rows, self.cols)), shape=(self.n_rows, len(self.free)))
        norms = np.linalg.norm(rd, axis=1)
        w = np.ones(self.n_rows)
        w[:3 * g.n_detections] = np.repeat(huber_weight(norms, g.huber_k), 3)
        if D:
            w[-D:] = huber_weight(rz, g.depth_prior_k)
        return np.concatenate(res), J, norms, w


def factorize(A):
    """Sparse LU of a symmetric positive definite matrix: minimum degree on A^T + A, symmetric
    mode, no pivoting (SPD needs none; 3x less fill than partial pivoting)."""
    return splu(A.tocsc(), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                options=dict(SymmetricMode=True))


def normal_equations(J, w):
    """H = J^T W J (csc) for row weights w."""
    Jw = sp.diags(w) @ J
    return (J.T @ Jw).tocsc()


def apply_step(g: Graph, poses, lms, dx_free, free, depth=None):
    """(poses, crosses, depths) moved by the step dx_free over the free parameters."""
    dx = np.zeros(g.n_params)
    dx[free] = dx_free
    n3, nm = 3 * g.n_poses, 3 * (g.n_poses + g.n_landmarks)
    p = poses + dx[:n3].reshape(-1, 3)
    m = lms + dx[n3:nm].reshape(-1, 3)
    p[:, 2] = wrap_pi(p[:, 2])
    m[:, 2] = wrap_quarter(m[:, 2])
    if g.n_depths:
        depth = depth.copy()
        depth[g.depth_crosses] += dx[nm:]
    return p, m, depth


def solve_graph(camera: Camera, g: Graph, poses0, lms0, max_iterations: int = 50,
                rel_tol: float = 1e-10, step_tol: float = 1e-9, lam0: float = 1e-8,
                progress=None) -> BAResult:
    """Minimise the graph's robust cost from poses0 (N, 3), lms0 (M, 3) (see the module doc).

    Stops when the relative cost decrease falls below rel_tol or the largest step below step_tol
    (metres / radians). ``progress(it, cost)`` is called per iteration. The damping starts
    small (``lam0`` = 1e-8 of the diagonal: nearly Gauss-Newton, since the front end's initial
    values are close) and grows tenfold while a step fails to lower the cost: at 10,000 frames
    this takes 6 iterations where 1e-5 took 9 (the same optimum to 1e-11).
    """
    poses, lms = np.array(poses0, float), np.array(lms0, float)
    depth = _depths(camera, g)
    depth = None if depth is None else depth.copy()
    lin = _Linearizer(g)
    free = lin.free
    lam = lam0
    cost = total_cost(camera, g, poses, lms, depth)
    history = [cost]
    converged = False
    it = 0
    for it in range(1, max_iterations + 1):
        r, J, _, w = lin.linearize(camera, poses, lms, depth)
        H = normal_equations(J, w)
        grad = J.T @ (w * r)
        d = H.diagonal().copy()
        d = np.maximum(d, 1e-12 * max(d.max(), 1.0))
        improved = False
        for _ in range(12):
            A = (H + sp.diags(lam * d)).tocsc()
            step = -factorize(A).solve(grad)
            p_new, m_new, d_new = apply_step(g, poses, lms, step, free, depth)
            if d_new is not None and np.any(d_new <= 0):
                lam *= 10.0  # a cross above the camera's optical centre: not a step to take
                continue
            c_new = total_cost(camera, g, p_new, m_new, d_new)
            if c_new < cost:
                improved = True
                break
            lam *= 10.0
        if not improved:
            converged = True  # no descent possible at machine precision
            break
        rel = (cost - c_new) / max(cost, 1e-300)
        poses, lms, depth, cost = p_new, m_new, d_new, c_new
        history.append(cost)
        lam = max(lam / 10.0, 1e-12)
        if progress:
            progress(it, cost)
        if rel < rel_tol or np.abs(step).max() < step_tol:
            converged = True
            break
    rd = detection_residuals(camera, poses, lms, g.det_pose, g.det_lm, g.det_uv, g.det_theta,
                             g.det_sigma_px, g.det_sigma_theta, depth, jacobians=False)
    return BAResult(poses, lms, cost, it, converged, rd, history, depth)


def information_matrix(camera: Camera, g: Graph, poses, lms, depth=None):
    """The Gauss-Newton information J^T W J (csc) over the free parameters, and their indices.

    W holds the robust weights at the solution, so down-weighted detections count as such (and
    the depth prior's, so a cross pulled off its nominal depth is judged by its detections).
    depth (M,): the crosses' depths (default the graph's).
    """
    lin = _Linearizer(g)
    r, J, _, w = lin.linearize(camera, poses, lms, depth)
    return normal_equations(J, w), lin.free
