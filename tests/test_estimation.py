"""The estimation core (ceilnav.estimation): each residual's Jacobian against central finite
differences, the Huber loss's weight against its derivative, the linear-solver parts against a
dense solve, and the Levenberg-Marquardt driver on problems with a known optimum, with each of
its stop reasons; the survey's bundle adjustment reports them honestly on a simulated drive."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import scipy.sparse as sp

from ceilnav.estimation import lm
from ceilnav.estimation.banded_schur import BlockSolver, DampedBlock
from ceilnav.estimation.residuals import odometry_factors, odometry_residual
from ceilnav.estimation.robust import huber_rho, huber_weight
from ceilnav.estimation.sparse_ldl import DampedLDL
from ceilnav.estimation.sparse_schur import DampedSchur, SchurSystem
from ceilnav.model.angles import quarter_diff, wrap_pi
from ceilnav.model.camera import Camera, Mount
from ceilnav.model.factors import cross_residual, planar_between
from ceilnav.model.odometry import OdometryNoise
from ceilnav.sim.detections import simulate_detections
from ceilnav.sim.odometry import simulate_odometry
from ceilnav.sim.trajectory import lawnmower
from ceilnav.sim.world import jittered_grid
from survey.solve.ba import solve_graph
from survey.solve.graph import Graph

H_FD = 1e-6


def central_differences(f, x, wrap=None):
    """(m, n) d f / d x by central differences; ``wrap`` (m,) bool: rows to difference as angles
    modulo 2 pi."""
    x = np.asarray(x, float)
    cols = []
    for k in range(x.size):
        e = np.zeros_like(x)
        e.flat[k] = H_FD
        d = f(x + e) - f(x - e)
        if wrap is not None:
            d[wrap] = wrap_pi(d[wrap])
        cols.append(d / (2 * H_FD))
    return np.stack(cols, -1)


@pytest.fixture
def rng():
    return np.random.default_rng(7)


def test_planar_between_jacobians(rng):
    pose = rng.uniform([-2, -2, -np.pi], [2, 2, np.pi])
    pts = rng.uniform(-3, 3, (4, 3))
    _, _, Ja, Jb = planar_between(pose, pts)

    def stacked(pose, pts):  # [p_x, p_y, theta_b - theta_a] per point
        px, py, _, _ = planar_between(pose, pts)
        return np.stack([px, py, pts[:, 2] - pose[2]], -1)

    for n in range(len(pts)):
        fd_a = central_differences(lambda a: stacked(a, pts)[n], pose)
        fd_b = central_differences(lambda b: stacked(pose, np.r_[pts[:n], [b], pts[n + 1:]])[n],
                                   pts[n])
        assert np.abs(Ja[n] - fd_a).max() < 1e-8
        assert np.abs(Jb[n] - fd_b).max() < 1e-8


def test_cross_residual_jacobians(rng):
    pose = np.array([1.0, -0.5, 0.7])
    markers = rng.uniform([-2, -2, 0.1], [2, 2, 1.4], (5, 3))
    r0, _, _ = cross_residual(pose, markers, np.zeros((5, 2)), np.zeros(5))
    p_obs = r0[:, :2] + rng.normal(0, 0.01, (5, 2))
    phi = wrap_pi(markers[:, 2] - pose[2] + rng.normal(0, 0.01, 5))
    r, Jp, Jm = cross_residual(pose, markers, p_obs, phi)
    assert np.abs(r[:, 2]).max() < 0.1  # away from the modulo-pi/2 wrap
    for n in range(5):
        fd_p = central_differences(
            lambda x: cross_residual(x, markers[n:n + 1], p_obs[n:n + 1], phi[n:n + 1])[0][0],
            pose)
        fd_m = central_differences(
            lambda m: cross_residual(pose, m[None], p_obs[n:n + 1], phi[n:n + 1])[0][0],
            markers[n])
        assert np.abs(Jp[n] - fd_p).max() < 1e-8
        assert np.abs(Jm[n] - fd_m).max() < 1e-8
    _, Jp2, none = cross_residual(pose, markers, p_obs, phi, marker_jacobian=False)
    assert none is None and np.array_equal(Jp2, Jp)


def test_odometry_residual_jacobians(rng):
    truth = np.cumsum(rng.uniform([0.05, -0.02, -0.2], [0.3, 0.02, 0.2], (6, 3)), 0)
    odo = simulate_odometry(truth, rng, OdometryNoise(), scale_error=0.01)
    i, j, delta, S = odometry_factors(odo, OdometryNoise())
    assert np.allclose(np.swapaxes(S, 1, 2) @ S,
                       np.linalg.inv([OdometryNoise().covariance(d) for d in delta]), rtol=1e-9)
    poses = truth + rng.normal(0, 0.01, truth.shape)
    scale = 1.02
    r, Ji, Jj, Js = odometry_residual(poses, i, j, delta, S, scale=scale)
    assert np.array_equal(odometry_residual(poses, i, j, delta, S, False, scale), r)
    for e in range(len(i)):
        def at(pa, pb, s=scale):
            P = poses.copy()
            P[i[e]], P[j[e]] = pa, pb
            return odometry_residual(P, i[e:e + 1], j[e:e + 1], delta[e:e + 1], S[e:e + 1],
                                     False, s)[0]
        fd_i = central_differences(lambda x: at(x, poses[j[e]]), poses[i[e]])
        fd_j = central_differences(lambda x: at(poses[i[e]], x), poses[j[e]])
        fd_s = central_differences(lambda s: at(poses[i[e]], poses[j[e]], s[0]), np.array([scale]))
        tol = 1e-7 * np.abs(S[e]).max()
        assert np.abs(Ji[e] - fd_i).max() < tol
        assert np.abs(Jj[e] - fd_j).max() < tol
        assert np.abs(Js[e] - fd_s[:, 0]).max() < tol
    # without a scale: s = 1 exactly, no scale column
    r1, Ji1, Jj1 = odometry_residual(poses, i, j, delta, S)
    assert np.array_equal(r1, odometry_residual(poses, i, j, delta, S, False, 1.0))
    assert np.array_equal(Ji1, Ji) and np.array_equal(Jj1, Jj)


def test_huber_weight_is_its_derivative_over_x():
    k = 3.0
    x = np.array([0.1, 1.0, 2.9, 3.1, 5.0, 40.0])
    d = (huber_rho(x + H_FD, k) - huber_rho(x - H_FD, k)) / (2 * H_FD)
    assert np.allclose(d, huber_weight(x, k) * x, rtol=1e-8)
    assert np.allclose(huber_rho(x[:3], k), 0.5 * x[:3] ** 2)  # quadratic inside, x^2 / 2
    assert huber_rho(np.array([k]), k)[0] == pytest.approx(0.5 * k * k)  # continuous at k


def random_spd(rng, n):
    A = rng.normal(size=(n + 3, n))
    return A.T @ A + 0.1 * np.eye(n)


def damped_dense(H, g, lam, D):
    return -np.linalg.solve(H + lam * np.diag(D), g)


@pytest.mark.parametrize("lam", [0.0, 1e-3, 1.0])
def test_linear_solver_parts_solve_the_damped_system(rng, lam):
    n_pose, P = 12, 3
    # a banded pose block (half-bandwidth 5) with dense calibration columns
    H = random_spd(rng, n_pose + P)
    band = np.abs(np.subtract.outer(np.arange(n_pose), np.arange(n_pose))) > 5
    H[:n_pose, :n_pose][band] = 0.0
    H += 10.0 * np.eye(n_pose + P)  # still positive definite after the cut
    g = rng.normal(size=n_pose + P)
    D = np.diag(H)
    want = damped_dense(H, g, lam, D)
    got = DampedBlock(n_pose).prepare(sp.csc_matrix(H))(lam, g)
    assert np.allclose(got, want, rtol=1e-10, atol=1e-12)
    got = DampedSchur().prepare(SchurSystem(sp.csc_matrix(H[:n_pose, :n_pose]),
                                            H[:n_pose, n_pose:], H[n_pose:, n_pose:]))(lam, g)
    assert np.allclose(got, want, rtol=1e-10, atol=1e-12)
    # QDLDL on H's upper triangle (csc, rows sorted: the diagonal ends each column)
    U = sp.triu(sp.csc_matrix(H), format="csc")
    U.sort_indices()
    part = DampedLDL(U.indptr[1:] - 1)
    assert np.allclose(part.prepare(U)(lam, g), want, rtol=1e-10, atol=1e-12)
    assert np.allclose(part.prepare(U)(2 * lam, g), damped_dense(H, g, 2 * lam, D), rtol=1e-10)
    S = BlockSolver(sp.csr_matrix(H), n_pose).S
    Hpp_inv = np.linalg.inv(H[:n_pose, :n_pose])
    S_dense = H[n_pose:, n_pose:] - H[n_pose:, :n_pose] @ Hpp_inv @ H[:n_pose, n_pose:]
    assert np.allclose(S, S_dense, rtol=1e-10)
    assert np.allclose(SchurSystem(sp.csc_matrix(H[:n_pose, :n_pose]), H[:n_pose, n_pose:],
                                   H[n_pose:, n_pose:]).marginal_information(), S_dense,
                       rtol=1e-10)


def test_linear_solver_parts_report_an_indefinite_matrix():
    H = np.array([[1.0, 2.0], [2.0, 1.0]])  # eigenvalues 3 and -1
    for solve in (lm.DenseSolver().prepare(H), DampedBlock(2, band=1).prepare(sp.csc_matrix(H))):
        with pytest.raises(lm.SolveFailed):
            solve(0.0, np.ones(2))


# Rosenbrock as least squares, r = [10 (x2 - x1^2), 1 - x1, c]: the optimum is (1, 1) whatever
# the constant c; with c = 0 the cost there is exactly zero.
def rosenbrock(c):
    def res(x):
        return np.array([10.0 * (x[1] - x[0] ** 2), 1.0 - x[0], c])

    def jac(x):
        return np.array([[-20.0 * x[0], 10.0], [-1.0, 0.0], [0.0, 0.0]])

    def cost(x):
        return 0.5 * float(np.sum(res(x) ** 2))

    def linearize(x):
        J = jac(x)
        return lm.NormalEquations(J.T @ J, J.T @ res(x))

    return cost, linearize


def run(c=0.5, x0=(-1.2, 1.0), damping=lm.Damping(initial=1e-4, floor=1e-9), **kw):
    cost, linearize = rosenbrock(c)
    return lm.minimize(np.array(x0), cost, linearize, lm.DenseSolver(), lambda x, dx: x + dx,
                       damping, **kw)


@pytest.mark.parametrize("damping", [lm.Damping(initial=1e-4, floor=1e-9),
                                     lm.Damping.gauss_newton_first(1e-6)])
def test_lm_reaches_the_known_optimum_and_stops_by_tolerance(damping):
    calls = []
    res = run(damping=damping, max_iterations=100, rel_tol=1e-12,
              progress=lambda it, c: calls.append((it, c)))
    assert res.stop_reason == lm.REL_TOL and res.converged
    assert np.abs(res.x - 1.0).max() < 1e-6
    assert res.cost == pytest.approx(0.125, rel=1e-12)  # c^2 / 2
    assert np.all(np.diff(res.history) < 0)  # every kept step lowers the cost
    assert len(res.history) == res.accepted + 1 and res.accepted <= res.iterations
    assert [c for _, c in calls] == res.history[1:]


def test_lm_stop_reasons():
    # zero cost at the optimum: no relative decrease is ever small; once at the optimum no
    # damped step lowers the cost any more: the damping gives up, honestly not converged
    res = run(c=0.0, max_iterations=200, rel_tol=1e-12)
    assert res.stop_reason == lm.DAMPING_GAVE_UP and not res.converged
    assert np.abs(res.x - 1.0).max() < 1e-8 and res.cost < 1e-20
    assert res.iterations == res.accepted + 1  # the last linearisation found no better step
    res = run(max_iterations=3, rel_tol=1e-12)
    assert res.stop_reason == lm.MAX_ITERATIONS and not res.converged and res.iterations == 3
    res = run(max_iterations=200, rel_tol=0.0, step_tol=1e-4)
    assert res.stop_reason == lm.STEP_TOL and res.converged
    assert np.abs(res.x - 1.0).max() < 1e-3


def test_lm_accept_hook_rejects_steps():
    seen = []

    def accept(x):
        seen.append(x.copy())
        return x[0] <= 0.5  # a wall at x1 = 0.5, short of the optimum

    res = run(max_iterations=200, rel_tol=1e-12, accept=accept)
    assert res.x[0] <= 0.5 and any(x[0] > 0.5 for x in seen)  # some tries were refused
    assert np.all(np.diff(res.history) < 0)


def test_damping_schedules():
    gn = lm.Damping.gauss_newton_first(1e-6)
    assert gn.initial == 0.0 and gn.more(0.0) == 1e-6 and gn.more(1e-6) == pytest.approx(1e-5)
    assert gn.less(gn.more(1e-6)) == pytest.approx(1e-6) and gn.less(1e-6) == 0.0
    calib = lm.Damping(initial=1e-4, floor=1e-9)
    assert calib.more(1e-4) == pytest.approx(1e-3) and calib.less(1e-9) == 1e-9
    assert calib.more(0.0) == 0.0  # a damped-throughout schedule never starts at zero


CAM = Camera("LENSMODEL_OPENCV5", [600.0, 600.0, 320.0, 240.0, -0.2, 0.05, 0.0, 0.0, 0.0],
             (640, 480), mount=Mount(0.1, 0.02, 0.3), h_m=2.5)


@pytest.fixture(scope="module")
def small_graph():
    """A 4 x 3 grid of crosses, a lawnmower drive, the true associations; the gauge is the first
    pose. Start values: the truth with centimetre noise."""
    rng = np.random.default_rng(11)
    xyt = jittered_grid(rng, 4, 3, 1.2, 0.2, origin=(1.0, 1.0))
    truth = lawnmower((0.5, 0.5), (4.0, 3.0), 1.2, fps=5)
    odo = simulate_odometry(truth, rng, OdometryNoise())
    det = simulate_detections(CAM, truth, xyt, rng, sigma_px=0.2, sigma_theta=np.radians(0.3))
    keep = det.landmark >= 0
    i, j, delta, S = odometry_factors(odo, OdometryNoise())
    g = Graph.empty(len(truth), len(xyt))
    k = int(keep.sum())
    fixed = np.zeros(len(truth), bool)
    fixed[0] = True
    g = replace(g, det_pose=det.frame[keep], det_lm=det.landmark[keep], det_uv=det.uv[keep],
                det_theta=det.theta[keep], det_sigma_px=np.full(k, 0.2),
                det_sigma_theta=np.full(k, np.radians(0.3)), odo_i=i, odo_j=j, odo_delta=delta,
                odo_sqrt_info=S, fixed_pose=fixed)
    p0 = truth + rng.normal(0, 0.01, truth.shape)
    p0[0] = truth[0]
    l0 = xyt + rng.normal(0, 0.01, xyt.shape)
    return g, truth, xyt, p0, l0


def test_bundle_adjustment_reports_why_it_stopped(small_graph):
    g, truth, xyt, p0, l0 = small_graph
    res = solve_graph(CAM, g, p0, l0)
    assert res.converged and res.stop_reason in (lm.REL_TOL, lm.STEP_TOL)
    assert np.abs(res.landmarks[:, :2] - xyt[:, :2]).max() < 0.01  # metres, against the truth
    assert np.abs(quarter_diff(res.landmarks[:, 2], xyt[:, 2])).max() < np.radians(0.5)
    # no tolerance to meet: it runs until no damped step lowers the cost, and says so
    res0 = solve_graph(CAM, g, p0, l0, rel_tol=0.0, step_tol=0.0)
    assert res0.stop_reason == lm.DAMPING_GAVE_UP and not res0.converged
    assert res0.cost <= res.cost and res0.cost == pytest.approx(res.cost, rel=1e-9)
    short = solve_graph(CAM, g, p0, l0, max_iterations=1)
    assert short.stop_reason == lm.MAX_ITERATIONS and not short.converged
