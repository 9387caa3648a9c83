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
3. GTSAM's Levenberg-Marquardt on the *same* graph from the same initial values: the same
   variables (additive x, y, theta vectors; the first pose held fixed), the same residuals
   (``gtsam.CustomFactor`` calling ceilnav's own residual functions and Jacobians, Huber on the
   detections via ``noiseModel.Robust``); both optima are evaluated with ceilnav's cost.

Run:  uv run --group bench python benchmarks/bench_survey.py [--quick] [--json out.json]
      [--gtsam-max-frames 12000]
ceilnav itself never imports gtsam.
"""

from __future__ import annotations

import argparse
import json
import resource
import time
import tracemalloc
import numpy as np

from ceilnav.camera import Camera, Mount
from ceilnav.odometry import OdometryNoise
from ceilnav.sim.detections import simulate_detections
from ceilnav.sim.odometry import simulate_odometry
from ceilnav.sim.trajectory import lawnmower
from ceilnav.sim.world import jittered_grid
from scipy.spatial import cKDTree

from survey.solve import SurveyOptions, solve_survey
from survey.solve.align import _procrustes, _transform_xyt
from survey.solve.ba import information_matrix, solve_graph, total_cost
from survey.solve.graph import Graph
from survey.solve.residuals import detection_residuals, odometry_residuals
from survey.solve.solve import _marginals

CAM = Camera("LENSMODEL_OPENCV5", [600.0, 600.0, 320.0, 240.0, -0.2, 0.05, 0.0, 0.0, 0.0],
             (640, 480), mount=Mount(0.1, 0.02, 0.3), h_m=2.5)
SIGMA_PX, SIGMA_TH = 0.2, np.radians(0.3)
NOISE = OdometryNoise()
SIZES = [(1000, 50), (10000, 500), (50000, 2000)]
QUICK = [(1000, 50), (3000, 150)]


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


def gtsam_solve(g: Graph, poses0, lms0, max_iterations=100):
    """GTSAM LM on the same graph: CustomFactors around ceilnav's residual functions."""
    import gtsam

    n = g.n_poses
    P = lambda i: i  # noqa: E731
    L = lambda j: n + j  # noqa: E731
    graph = gtsam.NonlinearFactorGraph()
    huber = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(g.huber_k),
                                           gtsam.noiseModel.Unit.Create(3))
    unit = gtsam.noiseModel.Unit.Create(3)
    fixed0 = np.array(poses0[0], float)

    def det_factor(k):
        i, j = int(g.det_pose[k]), int(g.det_lm[k])
        args = (np.array([0]), np.array([0]), g.det_uv[k:k + 1], g.det_theta[k:k + 1],
                g.det_sigma_px[k:k + 1], g.det_sigma_theta[k:k + 1])
        pose_fixed = g.fixed_pose[i]

        def err(this, v, H):
            pose = fixed0 if pose_fixed else v.atVector(P(i))
            lm = v.atVector(L(j))
            if H is None:
                return detection_residuals(CAM, pose[None], lm[None], *args, jacobians=False)[0]
            r, Jp, Jl = detection_residuals(CAM, pose[None], lm[None], *args)
            if pose_fixed:
                H[0] = Jl[0]
            else:
                H[0], H[1] = Jp[0], Jl[0]
            return r[0]

        keys = [L(j)] if pose_fixed else [P(i), L(j)]
        return gtsam.CustomFactor(huber, keys, err)

    def odo_factor(e):
        i, j = int(g.odo_i[e]), int(g.odo_j[e])
        d, S = g.odo_delta[e:e + 1], g.odo_sqrt_info[e:e + 1]
        fi, fj = g.fixed_pose[i], g.fixed_pose[j]

        def err(this, v, H):
            pi = fixed0 if fi else v.atVector(P(i))
            pj = fixed0 if fj else v.atVector(P(j))
            both = np.stack([pi, pj])
            r, Ji, Jj = odometry_residuals(both, np.array([0]), np.array([1]), d, S)
            if H is not None:
                hs = ([] if fi else [Ji[0]]) + ([] if fj else [Jj[0]])
                for q, h in enumerate(hs):
                    H[q] = h
            return r[0]

        keys = ([] if fi else [P(i)]) + ([] if fj else [P(j)])
        return gtsam.CustomFactor(unit, keys, err)

    t0 = time.perf_counter()
    for k in range(g.n_detections):
        graph.add(det_factor(k))
    for e in range(len(g.odo_i)):
        graph.add(odo_factor(e))
    values = gtsam.Values()
    for i in range(n):
        if not g.fixed_pose[i]:
            values.insert(P(i), np.array(poses0[i], float))
    for j in range(g.n_landmarks):
        values.insert(L(j), np.array(lms0[j], float))
    t_build = time.perf_counter() - t0
    params = gtsam.LevenbergMarquardtParams()
    params.setRelativeErrorTol(1e-10)
    params.setAbsoluteErrorTol(0.0)
    params.setMaxIterations(max_iterations)
    t0 = time.perf_counter()
    opt = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
    result = opt.optimize()
    t_solve = time.perf_counter() - t0
    poses = np.array(poses0, float).copy()
    for i in range(n):
        if not g.fixed_pose[i]:
            poses[i] = result.atVector(P(i))
    lms = np.array([result.atVector(L(j)) for j in range(g.n_landmarks)]).reshape(-1, 3)
    return poses, lms, t_solve, t_build, opt.iterations()


def run_size(n_frames, n_crosses, with_gtsam: bool):
    row = {"frames": n_frames, "crosses_true": n_crosses}
    t0 = time.perf_counter()
    xyt, truth, odo, det = simulate(n_frames, n_crosses)
    row["simulate_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = solve_survey(odo, CAM, det.frame, det.uv, det.theta,
                       options=SurveyOptions(sigma_px=SIGMA_PX, sigma_theta=SIGMA_TH))
    row["survey_s"] = time.perf_counter() - t0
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
    _marginals(H, free, g.n_poses, g.n_landmarks, False)
    row["cov_s"] = time.perf_counter() - t0
    tracemalloc.start()
    solve_graph(CAM, g, poses0, lms0)
    row["ba_peak_mb"] = tracemalloc.get_traced_memory()[1] / 2 ** 20
    tracemalloc.stop()
    row["maxrss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    if with_gtsam:
        p, lm, t_solve, t_build, its = gtsam_solve(g, poses0, lms0)
        c = total_cost(CAM, g, p, lm)
        row.update(gtsam_s=t_solve, gtsam_build_s=t_build, gtsam_iterations=its, gtsam_cost=c,
                   cost_rel_diff=(c - ba.cost) / ba.cost, time_ratio=t_solve / row["ba_s"])
    return row


def table(rows) -> str:
    head = ("| frames | crosses (true) | detections | mixed / false | RMS mm (rigid) | associate s "
            "| survey total s | BA s | LM its | cov s | BA peak MB | GTSAM LM s | GTSAM its "
            "| GTSAM / ceilnav time | cost rel. diff |")
    out = [head, "|" + "|".join(["---"] * 15) + "|"]
    for r in rows:
        gt = (f"{r['gtsam_s']:.1f} | {r['gtsam_iterations']} | {r['time_ratio']:.0f} | "
              f"{r['cost_rel_diff']:+.1e}") if "gtsam_s" in r else "- | - | - | -"
        out.append(f"| {r['frames']} | {r['crosses']} ({r['crosses_seen_true']}) | "
                   f"{r['detections']} | {r['mixed_crosses']} / {r['false_used']} | "
                   f"{r['rms_mm_rigid']:.2f} | {r['survey_associate_s']:.1f} | "
                   f"{r['survey_s']:.1f} | {r['ba_s']:.2f} | {r['ba_iterations']} | "
                   f"{r['cov_s']:.2f} | {r['ba_peak_mb']:.0f} | {gt} |")
    return "\n".join(out)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="small sizes only")
    ap.add_argument("--json", default=None, help="write the results to this JSON file")
    ap.add_argument("--gtsam-max-frames", type=int, default=12000,
                    help="compare with GTSAM up to this many frames (its Python factors are slow)")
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
        r = run_size(n_frames, n_crosses, have_gtsam and n_frames <= args.gtsam_max_frames)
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
