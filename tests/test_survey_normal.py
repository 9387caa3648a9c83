"""The bundle adjustment's normal equations and their factorisation (ceilnav.estimation.normal,
ceilnav.estimation.sparse_ldl, ceilnav.estimation._kernels) against the plain forms they replace:
J^T W J from the sparse Jacobian, SuperLU's solve, and the bundle adjustment's optimum."""

from dataclasses import replace

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.sparse.linalg import spsolve

from ceilnav.model.camera import Camera, Mount
from ceilnav.model.odometry import OdometryNoise
from ceilnav.sim.detections import simulate_detections
from ceilnav.sim.odometry import simulate_odometry
from ceilnav.sim.trajectory import lawnmower
from ceilnav.sim.world import jittered_grid
from survey.solve import SurveyOptions, solve_survey
from survey.solve.ba import _Linearizer, solve_graph, total_cost
from ceilnav.estimation.normal import NormalPattern, symmetric_from_upper
from ceilnav.estimation.sparse_ldl import NotPositiveDefinite, SparseLDL

CAM = Camera("LENSMODEL_OPENCV5", [600.0, 600.0, 320.0, 240.0, -0.2, 0.05, 0.0, 0.0, 0.0],
             (640, 480), mount=Mount(0.1, 0.02, 0.3), h_m=2.5)


@pytest.fixture(scope="module")
def solved():
    """A small survey (5 x 4 crosses, lawnmower drive): its graph, initial and final values."""
    rng = np.random.default_rng(3)
    xyt = jittered_grid(rng, 5, 4, 1.2, 0.2, origin=(1.0, 1.0))
    truth = lawnmower((0.5, 0.5), (5.5, 4.5), 1.2, fps=10)
    odo = simulate_odometry(truth, rng, OdometryNoise(), scale_error=0.005)
    det = simulate_detections(CAM, truth, xyt, rng, sigma_px=0.2, sigma_theta=np.radians(0.3))
    res = solve_survey(odo, CAM, det.frame, det.uv, det.theta,
                       options=SurveyOptions(sigma_px=0.2, sigma_theta=np.radians(0.3)))
    return res


def graphs(res):
    """The survey's graph; with every cross's depth a variable (its prior at h_m, the depths
    off it by a few mm); with a prior on two crosses and a held cross."""
    g = res.graph
    M = g.n_landmarks
    dep = CAM.h_m + np.random.default_rng(0).normal(0, 0.003, M)
    g_depth = replace(g, depth=dep, depth_var=np.ones(M, bool), depth_prior=np.full(M, CAM.h_m))
    fixed_lm = np.zeros(M, bool)
    fixed_lm[1] = True
    g_prior = replace(g, prior_lm=np.array([0, 2]), prior_mean=res.initial[1][[0, 2]] + 0.01,
                      prior_sqrt_info=np.repeat(np.diag([100.0, 100.0, 10.0])[None], 2, 0),
                      fixed_lm=fixed_lm)
    return {"plain": g, "depths": g_depth, "prior+held": g_prior}


@pytest.mark.parametrize("name", ["plain", "depths", "prior+held"])
def test_normal_equations_match_sparse_jacobian(solved, name):
    g = graphs(solved)[name]
    poses, lms = solved.initial
    lin = _Linearizer(g)
    r, J, _, w = lin.linearize(CAM, poses, lms)
    H_ref = (J.T @ sp.diags(w) @ J).toarray()
    g_ref = J.T @ (w * r)
    U, grad, _ = lin.normal(CAM, poses, lms)
    H = symmetric_from_upper(U).toarray()
    scale = np.abs(H_ref).max()
    assert np.abs(H - H_ref).max() <= 1e-12 * scale
    assert np.abs(grad - g_ref).max() <= 1e-12 * np.abs(g_ref).max()
    assert sp.triu(U).nnz == U.nnz  # the upper triangle only
    assert np.all(U.diagonal() > 0)
    # the compiled scatter is the numpy form
    groups, _ = lin.blocks(CAM, poses, lms)
    args = ([x[1] for x in groups], [x[2] for x in groups], [x[0] for x in groups])
    Un, gn = lin._pattern.assemble_numpy(*args)
    assert np.abs((Un - U).toarray()).max() <= 1e-12 * scale
    assert np.abs(gn - grad).max() <= 1e-12 * np.abs(g_ref).max()


def test_pattern_keeps_the_diagonal_and_drops_held_columns():
    # factor 0 touches parameters 0 and 2; factor 1 a held column and parameter 1
    pat = NormalPattern(4, [np.array([[0, 2], [-1, 1]])])
    J = np.array([[[1.0, 2.0]], [[5.0, 3.0]]])
    H, g = pat.assemble([J], [np.ones((2, 1))], [np.array([[1.0], [1.0]])])
    dense = H.toarray()
    assert dense.tolist() == [[1.0, 0.0, 2.0, 0.0], [0.0, 9.0, 0.0, 0.0],
                              [0.0, 0.0, 4.0, 0.0], [0.0, 0.0, 0.0, 0.0]]
    assert g.tolist() == [1.0, 3.0, 2.0, 0.0]
    assert sorted(pat.diag_index.tolist()) == sorted(
        [int(np.flatnonzero((pat.indices == i) & (np.repeat(np.arange(4), np.diff(pat.indptr)) == i))[0])
         for i in range(4)])


def test_sparse_ldl_solves_and_refactors(solved):
    lin = _Linearizer(solved.graph)
    U, grad, _ = lin.normal(CAM, *solved.initial)
    H = symmetric_from_upper(U)
    ldl = SparseLDL(U)
    x = ldl.solve(grad)
    x_ref = spsolve(H.tocsc(), grad)
    assert np.abs(H @ x - grad).max() <= 1e-9 * np.abs(grad).max()
    assert np.abs(x - x_ref).max() <= 1e-7 * np.abs(x_ref).max()  # both within the conditioning
    # same pattern, new values: damped
    U2 = U.copy()
    U2.data[lin.diag_index] *= 1.5
    x2 = ldl.update(U2).solve(grad)
    assert np.abs(symmetric_from_upper(U2) @ x2 - grad).max() <= 1e-9 * np.abs(grad).max()
    X = ldl.solve(np.column_stack([grad, 2 * grad]))
    assert np.allclose(X[:, 1], 2 * x2, rtol=0, atol=1e-12 * np.abs(x2).max())
    with pytest.raises(NotPositiveDefinite):
        SparseLDL(sp.csc_matrix(np.array([[1.0, 1.0], [0.0, 1.0]])))  # singular


def test_gauss_newton_first_reaches_the_damped_optimum(solved):
    """Undamped first (the default) and damped throughout reach the same optimum."""
    g = replace(solved.graph, huber_k=1e30)
    p0, l0 = solved.initial
    a = solve_graph(CAM, g, p0, l0)
    b = solve_graph(CAM, g, p0, l0, lam0=1e-5)
    assert a.converged and b.converged
    assert abs(a.cost - b.cost) <= 1e-9 * b.cost
    assert np.abs(a.landmarks[:, :2] - b.landmarks[:, :2]).max() < 1e-6  # metres
    assert a.iterations <= b.iterations
    assert total_cost(CAM, g, a.poses, a.landmarks) == pytest.approx(a.cost, rel=1e-12)
