"""Benchmark of survey solve: the bundle adjustment against GTSAM on the same factor graph.

Simulated buildings (crosses at 0.7 per m^2, 1.2 m apart on a jittered grid) and lawnmower
drives of about 1,000, 10,000 and 50,000 frames; detections simulated directly through
``Camera.project`` (5 % false detections). For each size:

1. the whole ``solve_survey`` (association, solve/verify rounds, covariances): its time and the
   map against the simulator's truth (crosses found, crosses mixing two true ones, false
   detections used, RMS position error after a rigid alignment: the first-pose gauge);
2. ceilnav's bundle adjustment (survey.solve.ba.solve_graph) alone on the final graph from the
   front end's initial values: time, LM iterations, peak memory (tracemalloc, in a second run),
   then the landmark covariances (Schur complement);
3. GTSAM's Levenberg-Marquardt against ceilnav's, both with squared loss, on the same graph
   expressed in GTSAM's built-in C++ factors (``gtsam_graph``: Pose2 variables,
   BetweenFactorPose2 for detections and odometry, valid for the undistorted, untilted camera
   used here). GTSAM's between error (Logmap) equals ceilnav's residuals only to first order, so
   each optimum is evaluated under both costs (``compare_gtsam``).

Run:  uv run --group bench python benchmarks/bench_survey.py [--quick] [--json out.json]
      [--gtsam-max-frames 12000] [--exact-max-frames 10000]
ceilnav itself never imports gtsam.
"""

from __future__ import annotations

import argparse
import json
import resource
import time
import tracemalloc
from dataclasses import replace

import numpy as np

from ceilnav.estimation.residuals import odometry_residual
from ceilnav.model import se2
from ceilnav.model.angles import QUARTER, quarter_diff, wrap_pi, wrap_quarter
from ceilnav.model.camera import Camera, Mount
from ceilnav.model.observations import planar_obs
from ceilnav.model.odometry import OdometryNoise
from ceilnav.sim.detections import simulate_detections
from ceilnav.sim.odometry import simulate_odometry
from ceilnav.sim.trajectory import lawnmower
from ceilnav.sim.world import jittered_grid
from scipy.spatial import cKDTree

from survey.solve import SurveyOptions, solve_survey
from survey.solve.align import _procrustes, _transform_xyt
from survey.solve.ba import information_matrix, solve_graph, total_cost
from survey.solve.graph import Graph
from survey.solve.residuals import detection_residuals
from survey.solve.marginals import marginal_blocks

# undistorted and untilted, so that GTSAM's built-in factors express the same graph (gtsam_graph)
CAM = Camera.pinhole(600.0, 320.0, 240.0, (640, 480), mount=Mount(0.1, 0.02, 0.3), h_m=2.5)
SIGMA_PX, SIGMA_TH = 0.2, np.radians(0.3)
NOISE = OdometryNoise()
SIZES = [(1000, 50), (10000, 500), (50000, 2000)]
QUICK = [(1000, 50), (3000, 150)]
EXACT_MAX_FRAMES = 1000  # the same-cost GTSAM run (Python factors: ~15 s at 1,000 frames)


def simulate(n_frames, n_crosses, seed=0):
    rng = np.random.default_rng(seed)
    nx = int(round(np.sqrt(n_crosses * 1.2)))
    ny = int(round(n_crosses / nx))
    xyt = jittered_grid(rng, nx, ny, 1.2, 0.2, origin=(1.0, 1.0))
    w, h = 1.2 * (nx - 1) + 1.0, 1.2 * (ny - 1) + 1.0
    lane = max(0.6, w * h / (n_frames * 0.05) * 1.02)  # path length ~ frames * 5 cm
    truth = lawnmower((0.5, 0.5), (w, h), lane, fps=10)
    while len(truth) < n_frames:  # back over the building until the drive is long enough
        truth = np.vstack([truth, truth[::-1][1:]])
    truth = truth[:n_frames]
    odo = simulate_odometry(truth, rng, NOISE, scale_error=0.005)
    det = simulate_detections(CAM, truth, xyt, rng, sigma_px=SIGMA_PX, sigma_theta=SIGMA_TH,
                              false_rate=0.15)
    return xyt, truth, odo, det


def gtsam_graph(g: Graph, cam: Camera, poses0, lms0):
    """The same factor graph in GTSAM's built-in C++ factors, and its initial Values.

    Requires an undistorted, untilted camera at depth h (``cam``): there the pixel of a cross is
    ``q = c + k A (p_robot - mount)`` with ``k = f / h`` and A a rotation or reflection, so the
    pixel residual is ``k`` times the robot-frame residual ``R(theta_i)^T (m - t_i) - p_k``
    (``p_k`` the detection's ceiling point, ``Camera.unproject``), and ceilnav's detection cost
    is that of a position residual with sigma ``sigma_px / k`` plus the angle residual
    ``theta_m - theta_i - phi_k`` (modulo pi/2, resolved here to the branch nearest the initial
    values, as ceilnav's wrap does at every evaluation).

    Robot poses and crosses are ``Pose2``; detections and odometry are ``BetweenFactorPose2``.
    GTSAM's between error is ``Logmap(d^-1 T_i^-1 T_j)``, not ceilnav's
    ``[R_i^T (t_j - t_i) - d_xy, wrap(theta_j - theta_i - d_theta)]``: the two agree to first
    order (``d^-1 T_i^-1 T_j = (R(d_theta)^T e_xy, e_theta)``; Logmap's ``V(e_theta)^-1`` then
    rotates the translation by ``e_theta / 2`` and scales it by ``1 + O(e_theta^2)``). The noise
    models are chosen so that the whitened errors agree to that order: detections isotropic
    ``(sigma_px / k, sigma_px / k, sigma_theta)``; odometry ``SqrtInformation(S diag(R(d_theta), 1))``
    with ceilnav's ``S``. No robust loss on either side (Huber cannot be matched once position and
    angle are split, and the verified graph has no outliers). The first pose: NonlinearEquality.
    """
    import gtsam

    if cam.lensmodel != "LENSMODEL_PINHOLE":
        raise ValueError("the GTSAM graph needs an undistorted camera")
    n = g.n_poses
    k_px = float(cam.intrinsics[0]) / cam.h_m
    obs = planar_obs(cam, cam.unproject(g.det_uv, g.det_theta), g.det_sigma_px, g.det_sigma_theta)
    graph = gtsam.NonlinearFactorGraph()
    P = lambda i: int(i)  # noqa: E731
    L = lambda j: n + int(j)  # noqa: E731
    # the orientation branch of each detection: phi' = phi + q pi/2 nearest the initial values
    pred = lms0[g.det_lm, 2] - poses0[g.det_pose, 2]
    phi = obs.phi + QUARTER * np.round((pred - obs.phi) / QUARTER)
    for kk in range(g.n_detections):
        s_xy = g.det_sigma_px[kk] / k_px
        nm = gtsam.noiseModel.Diagonal.Sigmas(np.array([s_xy, s_xy, g.det_sigma_theta[kk]]))
        graph.add(gtsam.BetweenFactorPose2(P(g.det_pose[kk]), L(g.det_lm[kk]),
                                           gtsam.Pose2(obs.p[kk, 0], obs.p[kk, 1], phi[kk]), nm))
    for e in range(len(g.odo_i)):
        d = g.odo_delta[e]
        B = np.eye(3)
        B[:2, :2] = se2.rot2(d[2])
        nm = gtsam.noiseModel.Gaussian.SqrtInformation(g.odo_sqrt_info[e] @ B)
        graph.add(gtsam.BetweenFactorPose2(P(g.odo_i[e]), P(g.odo_j[e]), gtsam.Pose2(*d), nm))
    for i in np.flatnonzero(g.fixed_pose):
        graph.add(gtsam.NonlinearEqualityPose2(P(i), gtsam.Pose2(*poses0[i])))
    return graph, _values(n, poses0, lms0)


def _values(n, poses, lms, lms_ref=None):
    """GTSAM Values; cross angles on the branch (modulo pi/2) nearest lms_ref's, the branch the
    detection factors were built on."""
    import gtsam

    if lms_ref is not None:
        lms = np.array(lms, float)
        lms[:, 2] = lms_ref[:, 2] + quarter_diff(lms[:, 2], lms_ref[:, 2])
    v = gtsam.Values()
    for i in range(n):
        v.insert(i, gtsam.Pose2(*poses[i]))
    for j in range(len(lms)):
        v.insert(n + j, gtsam.Pose2(*lms[j]))
    return v


def gtsam_solve(graph, values, n, m, max_iterations=100):
    """GTSAM's Levenberg-Marquardt (default ordering, multifrontal Cholesky)."""
    import gtsam

    params = gtsam.LevenbergMarquardtParams()
    params.setRelativeErrorTol(1e-10)
    params.setAbsoluteErrorTol(0.0)
    params.setMaxIterations(max_iterations)
    t0 = time.perf_counter()
    opt = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
    result = opt.optimize()
    t_solve = time.perf_counter() - t0
    poses = np.array([[result.atPose2(i).x(), result.atPose2(i).y(), result.atPose2(i).theta()]
                      for i in range(n)]).reshape(-1, 3)
    lms = np.array([[result.atPose2(n + j).x(), result.atPose2(n + j).y(),
                     result.atPose2(n + j).theta()] for j in range(m)]).reshape(-1, 3)
    lms[:, 2] = wrap_quarter(lms[:, 2])
    return poses, lms, t_solve, opt.iterations(), graph.error(result)


def gtsam_exact_graph(g: Graph, poses0, lms0):
    """The same graph with the same cost, to the last bit: ``gtsam.CustomFactor``s that call
    ceilnav's own residual functions and Jacobians (Huber through ``noiseModel.Robust``, the
    same threshold), variables as additive 3-vectors, the gauge's first pose held fixed.

    GTSAM's LM then minimises exactly ceilnav's cost, so the optima must agree (the "same
    optimum" check); the time is mostly Python callbacks (about 0.45 ms per factor and
    linearisation), so the speed comparison is ``gtsam_graph``'s, with native factors.
    """
    import gtsam

    n = g.n_poses
    P = lambda i: i  # noqa: E731
    L = lambda j: n + j  # noqa: E731
    graph = gtsam.NonlinearFactorGraph()
    huber = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(g.huber_k),
                                           gtsam.noiseModel.Unit.Create(3))
    unit = gtsam.noiseModel.Unit.Create(3)
    fixed = {int(i): np.array(poses0[i], float) for i in np.flatnonzero(g.fixed_pose)}

    def det_factor(k):
        i, j = int(g.det_pose[k]), int(g.det_lm[k])
        args = (np.array([0]), np.array([0]), g.det_uv[k:k + 1], g.det_theta[k:k + 1],
                g.det_sigma_px[k:k + 1], g.det_sigma_theta[k:k + 1])

        def err(this, v, H):
            pose = fixed[i] if i in fixed else v.atVector(P(i))
            lm = v.atVector(L(j))
            if H is None:
                return detection_residuals(CAM, pose[None], lm[None], *args, jacobians=False)[0]
            r, Jp, Jl = detection_residuals(CAM, pose[None], lm[None], *args)
            if i in fixed:
                H[0] = Jl[0]
            else:
                H[0], H[1] = Jp[0], Jl[0]
            return r[0]

        return gtsam.CustomFactor(huber, [L(j)] if i in fixed else [P(i), L(j)], err)

    def odo_factor(e):
        i, j = int(g.odo_i[e]), int(g.odo_j[e])
        d, S = g.odo_delta[e:e + 1], g.odo_sqrt_info[e:e + 1]

        def err(this, v, H):
            pi = fixed[i] if i in fixed else v.atVector(P(i))
            pj = fixed[j] if j in fixed else v.atVector(P(j))
            r, Ji, Jj = odometry_residual(np.stack([pi, pj]), np.array([0]), np.array([1]), d, S)
            if H is not None:
                hs = ([] if i in fixed else [Ji[0]]) + ([] if j in fixed else [Jj[0]])
                for q, h in enumerate(hs):
                    H[q] = h
            return r[0]

        keys = ([] if i in fixed else [P(i)]) + ([] if j in fixed else [P(j)])
        return gtsam.CustomFactor(unit, keys, err)

    for k in range(g.n_detections):
        graph.add(det_factor(k))
    for e in range(len(g.odo_i)):
        graph.add(odo_factor(e))
    values = gtsam.Values()
    for i in range(n):
        if i not in fixed:
            values.insert(P(i), np.array(poses0[i], float))
    for j in range(g.n_landmarks):
        values.insert(L(j), np.array(lms0[j], float))
    return graph, values


def compare_gtsam_exact(g: Graph, poses0, lms0) -> dict:
    """GTSAM's LM on ``gtsam_exact_graph`` (ceilnav's own cost, Huber included) against
    ceilnav's optimum: the relative cost difference and the largest difference of the optima."""
    import gtsam

    graph, v0 = gtsam_exact_graph(g, poses0, lms0)
    ours = solve_graph(CAM, g, poses0, lms0)
    params = gtsam.LevenbergMarquardtParams()
    params.setRelativeErrorTol(1e-10)
    params.setAbsoluteErrorTol(0.0)
    params.setMaxIterations(100)
    t0 = time.perf_counter()
    opt = gtsam.LevenbergMarquardtOptimizer(graph, v0, params)
    result = opt.optimize()
    t = time.perf_counter() - t0
    n = g.n_poses
    p = np.array(poses0, float).copy()
    for i in range(n):
        if not g.fixed_pose[i]:
            p[i] = result.atVector(i)
    lm = np.array([result.atVector(n + j) for j in range(g.n_landmarks)]).reshape(-1, 3)
    p[:, 2], lm[:, 2] = wrap_pi(p[:, 2]), wrap_quarter(lm[:, 2])
    f_g = total_cost(CAM, g, p, lm)
    dxy = max(np.abs(p[:, :2] - ours.poses[:, :2]).max(),
              np.abs(lm[:, :2] - ours.landmarks[:, :2]).max())
    return {"exact_gtsam_s": t, "exact_gtsam_iterations": opt.iterations(),
            "exact_cost_rel": (f_g - ours.cost) / ours.cost, "exact_max_dxy_um": 1e6 * float(dxy)}


def run_size(n_frames, n_crosses, with_gtsam: bool, exact_max_frames: int = EXACT_MAX_FRAMES):
    row = {"frames": n_frames, "crosses_true": n_crosses}
    t0 = time.perf_counter()
    xyt, truth, odo, det = simulate(n_frames, n_crosses)
    row["simulate_s"] = time.perf_counter() - t0
    t0, c0 = time.perf_counter(), time.process_time()
    res = solve_survey(odo, CAM, det.frame, det.uv, det.theta,
                       options=SurveyOptions(sigma_px=SIGMA_PX, sigma_theta=SIGMA_TH))
    row["survey_s"] = time.perf_counter() - t0
    row["survey_cpu_s"] = time.process_time() - c0
    row.update({f"survey_{k}_s": v for k, v in res.timings.items()})
    lab, a = det.landmark, res.assoc
    seen = np.bincount(lab[lab >= 0], minlength=len(xyt)) >= 3
    m = len(res.landmark_n_obs)
    row.update(crosses=m, crosses_seen_true=int(seen.sum()), rounds=res.rounds,
               loop_closures=res.n_loop_closures,
               mixed_crosses=int(sum(len(np.unique(lab[a == j])) > 1 for j in range(m))),
               false_used=int(np.sum((a >= 0) & (lab < 0))))
    d, i = cKDTree(res.map.xyt[:m, :2]).query(xyt[seen, :2])
    T = _procrustes(res.map.xyt[i, :2], xyt[seen, :2])
    e = _transform_xyt(T, res.map.xyt[i])[:, :2] - xyt[seen, :2]
    row["rms_mm_rigid"] = 1e3 * float(np.sqrt(np.mean(np.sum(e ** 2, 1))))
    # the bundle adjustment alone, on the final graph, from the front end's values
    g = res.graph
    poses0, lms0 = res.initial
    row.update(detections=g.n_detections, cost_init=total_cost(CAM, g, poses0, lms0))
    t0 = time.perf_counter()
    ba = solve_graph(CAM, g, poses0, lms0)
    row.update(ba_s=time.perf_counter() - t0, ba_iterations=ba.iterations, cost=ba.cost)
    t0 = time.perf_counter()
    H, free = information_matrix(CAM, g, ba.poses, ba.landmarks)
    marginal_blocks(H, free, g.n_poses, g.n_landmarks, False)
    row["cov_s"] = time.perf_counter() - t0
    tracemalloc.start()
    solve_graph(CAM, g, poses0, lms0)
    row["ba_peak_mb"] = tracemalloc.get_traced_memory()[1] / 2 ** 20
    tracemalloc.stop()
    row["maxrss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    if with_gtsam:
        row.update(compare_gtsam(g, poses0, lms0))
        if n_frames <= exact_max_frames:
            row.update(compare_gtsam_exact(g, poses0, lms0))
    return row


def compare_gtsam(g: Graph, poses0, lms0) -> dict:
    """ceilnav's LM and GTSAM's LM on the same graph (squared loss), same start, same run.

    Each optimum is evaluated with both cost functions (ceilnav's ``total_cost``, GTSAM's
    ``graph.error``): ``*_rel`` are (cost at GTSAM's optimum - cost at ceilnav's) / cost at
    ceilnav's, under each cost. Also the largest difference between the two optima.
    """
    gq = replace(g, huber_k=1e30)  # no robust loss on either side
    n, m = g.n_poses, g.n_landmarks
    graph, v0 = gtsam_graph(gq, CAM, poses0, lms0)
    out = {"cost0_ours": total_cost(CAM, gq, poses0, lms0), "cost0_gtsam": graph.error(v0)}
    t0 = time.perf_counter()
    ours = solve_graph(CAM, gq, poses0, lms0)
    out.update(sq_ba_s=time.perf_counter() - t0, sq_ba_iterations=ours.iterations)
    p, lm, t_solve, its, _ = gtsam_solve(graph, v0, n, m)
    f_oo, f_og = ours.cost, total_cost(CAM, gq, p, lm)
    f_go = graph.error(_values(n, ours.poses, ours.landmarks, lms0))
    f_gg = graph.error(_values(n, p, lm, lms0))
    dp = np.abs(p - ours.poses)
    dp[:, 2] = np.abs(wrap_pi(p[:, 2] - ours.poses[:, 2]))
    dl = np.abs(lm - ours.landmarks)
    dl[:, 2] = np.abs(quarter_diff(lm[:, 2], ours.landmarks[:, 2]))
    out.update(gtsam_s=t_solve, gtsam_iterations=its, cost_ours_at_ours=f_oo,
               cost_ours_at_gtsam=f_og, cost_gtsam_at_ours=f_go, cost_gtsam_at_gtsam=f_gg,
               ours_cost_rel=(f_og - f_oo) / f_oo, gtsam_cost_rel=(f_gg - f_go) / f_oo,
               max_dxy_um=1e6 * float(max(dp[:, :2].max(), dl[:, :2].max())),
               max_dtheta_urad=1e6 * float(max(dp[:, 2].max(), dl[:, 2].max())),
               time_ratio=t_solve / out["sq_ba_s"])
    return out


def table(rows) -> str:
    head = ("| frames | crosses (true) | detections | mixed / false | RMS mm (rigid) | associate s "
            "| survey total s | BA s | LM its | cov s | BA peak MB |")
    out = [head, "|" + "|".join(["---"] * 11) + "|"]
    for r in rows:
        out.append(f"| {r['frames']} | {r['crosses']} ({r['crosses_seen_true']}) | "
                   f"{r['detections']} | {r['mixed_crosses']} / {r['false_used']} | "
                   f"{r['rms_mm_rigid']:.2f} | {r['survey_associate_s']:.1f} | "
                   f"{r['survey_s']:.1f} | {r['ba_s']:.2f} | {r['ba_iterations']} | "
                   f"{r['cov_s']:.2f} | {r['ba_peak_mb']:.0f} |")
    out += ["", "| frames | ceilnav LM s (its) | GTSAM LM s (its) | GTSAM / ceilnav time "
            "| rel. cost diff, ceilnav's cost | rel. cost diff, GTSAM's cost | max |dxy| um "
            "| max |dtheta| urad |", "|" + "|".join(["---"] * 8) + "|"]
    for r in rows:
        if "gtsam_s" in r:
            out.append(f"| {r['frames']} | {r['sq_ba_s']:.2f} ({r['sq_ba_iterations']}) | "
                       f"{r['gtsam_s']:.2f} ({r['gtsam_iterations']}) | {r['time_ratio']:.2f} | "
                       f"{r['ours_cost_rel']:+.1e} | {r['gtsam_cost_rel']:+.1e} | "
                       f"{r['max_dxy_um']:.2f} | {r['max_dtheta_urad']:.2f} |")
    exact = [r for r in rows if "exact_cost_rel" in r]
    if exact:
        out += ["", "Same cost (GTSAM CustomFactors around ceilnav's residuals, Huber): ",
                "| frames | GTSAM LM s (its), Python factors | rel. cost diff (GTSAM - ceilnav) "
                "| max \\|dxy\\| um |", "|---|---|---|---|"]
        out += [f"| {r['frames']} | {r['exact_gtsam_s']:.1f} ({r['exact_gtsam_iterations']}) | "
                f"{r['exact_cost_rel']:+.1e} | {r['exact_max_dxy_um']:.3f} |" for r in exact]
    return "\n".join(out)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="small sizes only")
    ap.add_argument("--json", default=None, help="write the results to this JSON file")
    ap.add_argument("--gtsam-max-frames", type=int, default=10 ** 9,
                    help="compare with GTSAM up to this many frames")
    ap.add_argument("--exact-max-frames", type=int, default=EXACT_MAX_FRAMES,
                    help="also run GTSAM on ceilnav's exact cost (Python factors, slow: about "
                         "15 s per 1,000 frames) up to this many frames")
    ap.add_argument("--no-gtsam", action="store_true")
    args = ap.parse_args()
    have_gtsam = not args.no_gtsam
    if have_gtsam:
        try:
            import gtsam  # noqa: F401
        except ImportError:
            print("gtsam not installed: run with `uv run --group bench ...`; skipping GTSAM")
            have_gtsam = False
    rows = []
    for n_frames, n_crosses in (QUICK if args.quick else SIZES):
        r = run_size(n_frames, n_crosses, have_gtsam and n_frames <= args.gtsam_max_frames,
                     args.exact_max_frames)
        rows.append(r)
        print(json.dumps({k: (round(v, 4) if isinstance(v, float) else v) for k, v in r.items()}),
              flush=True)
    print()
    print(table(rows))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
