"""Sparse robust Levenberg-Marquardt bundle adjustment over all robot poses and crosses.

Cost (survey.solve.graph):  F(x) = sum_k rho(|r_k|) + 1/2 sum_e |S_e e_e|^2 + 1/2 sum_p |S_p e_p|^2
+ sum_j rho_z((d_j - d0_j) / sigma_z) with Huber's rho on the detections (and on the depth prior
of the crosses whose depth is a variable; the depth columns come from the model's dq/d depth).

Each iteration linearises every factor at once (vectorised, Camera.project's analytic pixel
Jacobians), reweights the robust rows (IRLS, ``w = rho'(|r|)/|r|``, whose gradient ``J^T W r``
is the true gradient of F), and scatters each factor's block ``J_f^T W_f J_f`` straight into
the upper triangle of ``H = J^T W J``, on a pattern computed once per graph
(ceilnav.estimation.normal; J itself is not formed). The Levenberg-Marquardt driver is the
estimation core's (ceilnav.estimation.lm); its step solves ``(H + lambda diag(H)) dx = -J^T W r``
by a sparse LDL^T (ceilnav.estimation.sparse_ldl: QDLDL, AMD ordering and symbolic analysis once
per solve, a numeric refactorisation per try). Damping: none first (Gauss-Newton); a step that
does not lower F is retried with lambda = 1e-6, then tenfold; each success divides lambda by
ten, back to none below 1e-6. Angles are updated additively and wrapped. The odometry factor
and the Huber loss are ceilnav.estimation.residuals and ceilnav.estimation.robust.

Example (see tests/test_survey_solve.py for a whole drive):

    res = solve_graph(camera, graph, poses0, lms0)
    res.poses, res.landmarks, res.cost, res.iterations, res.converged, res.stop_reason
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import scipy.sparse as sp

from ceilnav.estimation import lm
from ceilnav.estimation.normal import NormalPattern, symmetric_from_upper
from ceilnav.estimation.residuals import odometry_residual
from ceilnav.estimation.robust import huber_rho, huber_weight
from ceilnav.estimation.sparse_ldl import DampedLDL
from ceilnav.model.angles import wrap_pi, wrap_quarter
from ceilnav.model.camera import Camera
from survey.solve.graph import Graph
from survey.solve.residuals import detection_residuals, prior_residuals


@dataclass
class BAResult:
    poses: np.ndarray  # (N, 3)
    landmarks: np.ndarray  # (M, 3)
    cost: float
    iterations: int
    converged: bool  # a tolerance was met (not: the damping gave up, or max_iterations came)
    det_residuals: np.ndarray  # (K, 3) whitened, at the solution
    history: list  # cost at the start and after each kept step
    depth: np.ndarray | None = None  # (M,) ceiling depths at the solution (None: h_m throughout)
    stop_reason: str = lm.REL_TOL  # ceilnav.estimation.lm: rel_tol, step_tol, damping_gave_up,
    # max_iterations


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
        e = odometry_residual(poses, g.odo_i, g.odo_j, g.odo_delta, g.odo_sqrt_info, False)
        f += 0.5 * float(np.sum(e * e))
    if len(g.prior_lm):
        e = prior_residuals(lms, g.prior_lm, g.prior_mean, g.prior_sqrt_info)
        f += 0.5 * float(np.sum(e * e))
    if g.n_depths:
        f += float(huber_rho(depth_prior_residuals(g, depth), g.depth_prior_k).sum())
    return f


class _Linearizer:
    """The graph's factors as column blocks (built once); their values refreshed per iteration.

    Groups, in row order: detections (3 rows; columns: pose, cross, and its depth when depths
    are variables), odometry (3 rows; poses i and j), priors on crosses (3 rows), depth priors
    (1 row). Held parameters have column -1.
    """

    def __init__(self, g: Graph):
        self.g = g
        n3 = 3 * g.n_poses
        K, E, P, D = g.n_detections, len(g.odo_i), len(g.prior_lm), g.n_depths
        r3 = np.arange(3)
        det = np.concatenate([3 * g.det_pose[:, None] + r3, n3 + 3 * g.det_lm[:, None] + r3], 1)
        if D:  # the depth column of a detection's cross, -1 when its depth is not a variable
            det = np.concatenate([det, g.depth_param()[g.det_lm][:, None]], 1)
        odo = np.concatenate([3 * g.odo_i[:, None] + r3, 3 * g.odo_j[:, None] + r3], 1)
        prior = n3 + 3 * g.prior_lm[:, None] + r3
        dprior = 3 * (g.n_poses + g.n_landmarks) + np.arange(D)[:, None]
        self.free = g.free_params()
        col_map = np.full(g.n_params + 1, -1)  # the last entry: -1 stays -1
        col_map[self.free] = np.arange(len(self.free))
        cols = [det.reshape(K, -1), odo.reshape(E, 6), prior.reshape(P, 3), dprior.reshape(D, 1)]
        self.cols = [col_map[c] for c in cols]  # (F_g, c_g) free-parameter columns, -1 held
        self.n_rows = 3 * (K + E + P) + D
        self._pattern = None

    def blocks(self, camera, poses, lms, depth=None):
        """Per group (r (F, n_r), J (F, n_r, c), w (F, n_r)), and the detections' norms (K,)."""
        g = self.g
        depth = _depths(camera, g, depth)
        D = g.n_depths
        out = detection_residuals(camera, poses, lms, g.det_pose, g.det_lm, g.det_uv,
                                  g.det_theta, g.det_sigma_px, g.det_sigma_theta, depth,
                                  depth_jacobian=bool(D))
        rd, Jp, Jl = out[:3]
        Jd = [Jp, Jl] + ([out[3][:, :, None]] if D else [])
        norms = np.linalg.norm(rd, axis=1)
        wd = np.repeat(huber_weight(norms, g.huber_k)[:, None], 3, 1)
        groups = [(rd, np.concatenate(Jd, 2), wd)]
        E = len(g.odo_i)
        if E:
            ro, Ji, Jj = odometry_residual(poses, g.odo_i, g.odo_j, g.odo_delta, g.odo_sqrt_info)
            groups.append((ro, np.concatenate([Ji, Jj], 2), np.ones((E, 3))))
        else:
            groups.append((np.zeros((0, 3)), np.zeros((0, 3, 6)), np.ones((0, 3))))
        P = len(g.prior_lm)
        rp = prior_residuals(lms, g.prior_lm, g.prior_mean, g.prior_sqrt_info).reshape(P, 3)
        groups.append((rp, np.asarray(g.prior_sqrt_info, float).reshape(P, 3, 3),
                       np.ones((P, 3))))
        if D:
            rz = depth_prior_residuals(g, depth)
            groups.append((rz[:, None], np.full((D, 1, 1), 1.0 / g.depth_prior_sigma),
                           huber_weight(rz, g.depth_prior_k)[:, None]))
        else:
            groups.append((np.zeros((0, 1)), np.zeros((0, 1, 1)), np.ones((0, 1))))
        return groups, norms

    def linearize(self, camera, poses, lms, depth=None):
        """(r (R,), J (R, F) csr, det_norms (K,), weights per row (R,)): rows 3 per detection
        first, then odometry, priors, depth priors."""
        groups, norms = self.blocks(camera, poses, lms, depth)
        rows, cols, vals, base = [], [], [], 0
        for (r, J, _), c in zip(groups, self.cols):
            F, nr, nc = J.shape
            rr = base + nr * np.arange(F)[:, None, None] + np.arange(nr)[None, :, None]
            cc = np.broadcast_to(c[:, None, :], J.shape)
            keep = cc >= 0
            rows.append(np.broadcast_to(rr, J.shape)[keep])
            cols.append(cc[keep])
            vals.append(J[keep])
            base += F * nr
        J = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                          shape=(self.n_rows, len(self.free)))
        r = np.concatenate([grp[0].ravel() for grp in groups])
        w = np.concatenate([grp[2].ravel() for grp in groups])
        return r, J, norms, w

    @property
    def pattern(self) -> NormalPattern:
        """The pattern of ``normal``'s H (computed on first use)."""
        if self._pattern is None:
            self._pattern = NormalPattern(len(self.free), self.cols)
        return self._pattern

    def normal(self, camera, poses, lms, depth=None):
        """(H: the upper triangle of J^T W J (csc, a pattern fixed for the graph), g = J^T W r,
        det_norms (K,)), without forming J (ceilnav.estimation.normal)."""
        groups, norms = self.blocks(camera, poses, lms, depth)
        H, grad = self.pattern.assemble([x[1] for x in groups], [x[2] for x in groups],
                                        [x[0] for x in groups])
        return H, grad, norms

    @property
    def diag_index(self) -> np.ndarray:
        """(F,) positions of the diagonal in the data of ``normal``'s H."""
        return self.pattern.diag_index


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


LAM_FIRST = 1e-6  # the damping tried first when a Gauss-Newton step fails (x diag(H))
DAMPING = lm.Damping.gauss_newton_first(LAM_FIRST)


def solve_graph(camera: Camera, g: Graph, poses0, lms0, max_iterations: int = 50,
                rel_tol: float = 1e-10, step_tol: float = 1e-9, lam0: float = 0.0,
                progress=None) -> BAResult:
    """Minimise the graph's robust cost from poses0 (N, 3), lms0 (M, 3) (see the module doc).

    Stops when the relative cost decrease falls below rel_tol or the largest step below step_tol
    (metres / radians): ``converged``; or when no damped step lowers the cost, or after
    max_iterations: not converged (``stop_reason`` says which). ``progress(it, cost)`` is called
    per iteration.

    The driver is ceilnav.estimation.lm, its linear-solver part QDLDL on the graph's fixed
    pattern (ceilnav.estimation.sparse_ldl.DampedLDL: ordering and symbolic analysis once per
    call). Damping: Gauss-Newton first (``lam0`` = 0; the front end's initial values are close),
    and Marquardt's ``lam diag(H)`` only while a step fails to lower the cost (from LAM_FIRST,
    tenfold each time; divided by ten after each success, back to none below LAM_FIRST). Even a
    small damping slows the weakly determined directions of a long drive (the far end of a
    10,000-frame chain held only by the first pose): at 10,000 frames with squared loss
    ``lam = 1e-8`` throughout took 6 iterations where Gauss-Newton takes 4, to the same optimum.
    A step must be a descent direction (an undamped H may be singular or indefinite) and keep
    every variable depth positive (a cross above the camera's optical centre).
    """
    poses, lms = np.array(poses0, float), np.array(lms0, float)
    depth = _depths(camera, g)
    depth = None if depth is None else depth.copy()
    lin = _Linearizer(g)
    free = lin.free

    def linearize(x):
        U, grad, _ = lin.normal(camera, *x)
        return lm.NormalEquations(U, grad)

    res = lm.minimize(
        (poses, lms, depth), lambda x: total_cost(camera, g, *x), linearize,
        DampedLDL(lin.pattern.diag_index), lambda x, dx: apply_step(g, *x[:2], dx, free, x[2]),
        replace(DAMPING, initial=lam0), max_iterations, rel_tol, step_tol,
        accept=lambda x: x[2] is None or not np.any(x[2] <= 0), descent=True, progress=progress)
    poses, lms, depth = res.x
    rd = detection_residuals(camera, poses, lms, g.det_pose, g.det_lm, g.det_uv, g.det_theta,
                             g.det_sigma_px, g.det_sigma_theta, depth, jacobians=False)
    return BAResult(poses, lms, res.cost, res.iterations, res.converged, rd, res.history, depth,
                    res.stop_reason)


def information_matrix(camera: Camera, g: Graph, poses, lms, depth=None):
    """The Gauss-Newton information J^T W J (csc) over the free parameters, and their indices.

    W holds the robust weights at the solution, so down-weighted detections count as such (and
    the depth prior's, so a cross pulled off its nominal depth is judged by its detections).
    depth (M,): the crosses' depths (default the graph's).
    """
    lin = _Linearizer(g)
    U, _, _ = lin.normal(camera, poses, lms, depth)
    return symmetric_from_upper(U), lin.free
