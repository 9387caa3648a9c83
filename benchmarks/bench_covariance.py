"""Benchmark of the survey's marginal covariances: the reduced (segment) Schur method against
the dense Schur complement (the reference), on the same information matrix.

The graph is built from the simulator's truth (true associations, linearised at the true poses
and crosses): the covariance step alone, without running the whole survey. Sizes as in
benchmarks/bench_survey.py (same simulator, same camera).

Run:  uv run python benchmarks/bench_covariance.py [--sizes 10000x500,50000x2000] [--no-dense]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from survey.solve.ba import information_matrix
from survey.solve.covariance import landmark_marginals, landmark_marginals_dense
from ceilnav.estimation.residuals import odometry_factors
from survey.solve.graph import Graph

from bench_survey import CAM, NOISE, SIGMA_PX, SIGMA_TH, simulate


def truth_graph(n_frames, n_crosses, seed=0):
    """(graph, poses, crosses) with the true associations, first pose fixed."""
    xyt, truth, odo, det = simulate(n_frames, n_crosses, seed)
    ok = det.landmark >= 0
    used = np.unique(det.landmark[ok])
    renum = np.full(len(xyt), -1)
    renum[used] = np.arange(len(used))
    oi, oj, od, osq = odometry_factors(odo, NOISE)
    g = Graph.empty(len(truth), len(used))
    k = int(ok.sum())
    g.det_pose, g.det_lm = det.frame[ok], renum[det.landmark[ok]]
    g.det_uv, g.det_theta = det.uv[ok], det.theta[ok]
    g.det_sigma_px, g.det_sigma_theta = np.full(k, SIGMA_PX), np.full(k, SIGMA_TH)
    g.odo_i, g.odo_j, g.odo_delta, g.odo_sqrt_info = oi, oj, od, osq
    g.fixed_pose[0] = True
    return g, truth, xyt[used]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", default="10000x500,50000x2000")
    ap.add_argument("--no-dense", action="store_true", help="skip the dense reference")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    rows = []
    for size in args.sizes.split(","):
        nf, nc = (int(v) for v in size.split("x"))
        g, poses, lms = truth_graph(nf, nc)
        H, free = information_matrix(CAM, g, poses, lms)
        npp = int(np.sum(free < 3 * g.n_poses))
        row = dict(frames=nf, crosses=g.n_landmarks, detections=g.n_detections)
        t0 = time.perf_counter()
        lc, _ = landmark_marginals(H, npp)
        row["reduced_s"] = time.perf_counter() - t0
        if not args.no_dense:
            t0 = time.perf_counter()
            ld, _ = landmark_marginals_dense(H, npp)
            row["dense_s"] = time.perf_counter() - t0
            row["speedup"] = row["dense_s"] / row["reduced_s"]
            sd = np.sqrt(np.einsum("nii->ni", ld))  # differences relative to sigma_i sigma_j
            row["max_rel_diff"] = float(np.max(np.abs(lc - ld) / (sd[:, :, None] * sd[:, None, :])))
        rows.append(row)
        print(json.dumps(row), flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
