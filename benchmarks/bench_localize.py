"""Benchmark: global localization against growing maps, and the tracking step.

Run: uv run python benchmarks/bench_localize.py [--quick] [--tracking-only] [--warm-up]
         [--json out.json]

Global localization: kidnapped-robot queries with 3 detections against random maps of 100 to
100,000 crosses (density 0.8 per square metre). "correct" counts answers with status ok whose
pose holds the truth within its covariance (chi-square, 3 dof, tail 1e-4). A burst of false
detections: 3 or 4 true detections among 25 false ones (uniform in the image and in angle), and the
25 false ones alone ("wrong ok" counts 'ok' answers away from the truth), on a 1,000-cross map;
baseline in the same run: the same localizer trying only the 20 longest detection pairs
(without the fallback to the other pairs when those leave it lost). Tracking: Localizer.step with 5 detections per
frame along a drive, after the first frame. Baselines measured in the same run:
- global localization: a brute-force matcher that tries every ordered map pair within the
  camera's footprint for one detection pair (what the pair index avoids), on the maps where it
  finishes in reasonable time;
- tracking: the cost of the camera's unprojection of the same detections alone (mrcal and the
  arm-angle inversion), the floor below which no step can go; and one plain numpy EKF update
  with the same 5 detections (np.linalg on the 3x3 blocks, einsum sums), the plain form of the
  step's update.
The tracking step's per-detection loops are compiled (ceilnav.localize._kernels, numba). ``--warm-up``
also times, in fresh processes, the import of the localizer, the construction of the first
Localizer (numba's import and the kernels' compilation or loading from the cache) and its first
step: once with an empty kernel cache (NUMBA_CACHE_DIR set to a new folder) and twice with it
filled.
Single-threaded BLAS for stable timings.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from ceilnav.model.angles import quarter_diff, wrap_pi  # noqa: E402
from dataclasses import replace  # noqa: E402

from ceilnav.model.camera import Camera, CeilingRays, Mount  # noqa: E402
from ceilnav.localize.global_localization import GlobalLocalizer, footprint_diameter  # noqa: E402
from ceilnav.localize.localizer import Localizer, LocalizerConfig  # noqa: E402
from ceilnav.sim.detections import simulate_detections  # noqa: E402
from ceilnav.sim.world import map_for_area  # noqa: E402

CAM = Camera("LENSMODEL_OPENCV5", [600.0, 600.0, 320.0, 240.0, -0.2, 0.05, 0.0, 0.0, 0.0],
             (640, 480), mount=Mount(0.1, 0.0, 0.3), h_m=2.5)
SIGMA_PX, SIGMA_TH = 0.3, np.radians(0.3)


def views(rng, xyt, n, n_det):
    out = []
    while len(out) < n:
        j = rng.integers(len(xyt))
        pose = np.r_[xyt[j, :2] + rng.uniform(-0.5, 0.5, 2), rng.uniform(-np.pi, np.pi)]
        det = simulate_detections(CAM, pose[None], xyt, rng, sigma_px=SIGMA_PX,
                                  sigma_theta=SIGMA_TH)
        if len(det.uv) >= n_det:
            sel = rng.choice(len(det.uv), n_det, replace=False)
            out.append((pose, det.uv[sel], det.theta[sel]))
    return out


def brute_force_pairs(xyt, max_dist, d, dth, tol_d, tol_t):
    """The baseline: scan every ordered pair within max_dist (what an index avoids)."""
    hits = 0
    for i in range(len(xyt)):
        dxy = xyt[:, :2] - xyt[i, :2]
        dist = np.hypot(dxy[:, 0], dxy[:, 1])
        ok = (dist > 0) & (dist <= max_dist) & (np.abs(dist - d) <= tol_d)
        ok &= np.abs(quarter_diff(xyt[:, 2] - xyt[i, 2], dth)) <= tol_t
        hits += int(ok.sum())
    return hits


def consistent(h, pose) -> bool:
    """The right answer: the truth within the hypothesis's covariance (chi-square 3 dof, 1e-4)."""
    e = h.pose - pose
    e[2] = wrap_pi(e[2])
    return bool(e @ np.linalg.solve(h.cov, e) < 21.1)


def bench_global(sizes, n_queries, rng):
    rows = []
    for n in sizes:
        xyt = map_for_area(rng, n, density=0.8)
        t0 = time.perf_counter()
        gl = GlobalLocalizer(xyt, CAM)
        build = time.perf_counter() - t0
        times, correct = [], 0
        for pose, uv, th in views(rng, xyt, n_queries, 3):
            t0 = time.perf_counter()
            res = gl.localize(CAM.unproject(uv, th), SIGMA_PX, SIGMA_TH)
            times.append(time.perf_counter() - t0)
            correct += bool(res.status == "ok" and consistent(res.best, pose))
        brute = None
        if n <= 10000:
            max_dist = footprint_diameter(CAM, 2.5)
            t0 = time.perf_counter()
            for _ in range(3):
                brute_force_pairs(xyt, max_dist, 1.0, 0.3, 0.01, 0.01)
            brute = (time.perf_counter() - t0) / 3
        rows.append(dict(map=n, pairs=len(gl.index), build_s=build,
                         median_ms=1e3 * float(np.median(times)),
                         p90_ms=1e3 * float(np.percentile(times, 90)),
                         correct=f"{correct}/{len(times)}",
                         brute_one_pair_ms=None if brute is None else 1e3 * brute))
    return rows


def bench_false_burst(n_queries, rng, n_true=3, n_false=25):
    """Kidnapped queries with n_true true detections among n_false false ones, and the false
    ones alone: the localizer as configured, and trying only the 20 longest pairs (baseline)."""
    xyt = map_for_area(rng, 1000, density=0.8)
    gl = GlobalLocalizer(xyt, CAM)
    base = GlobalLocalizer(xyt, CAM, config=replace(gl.config, max_detection_pairs=20,
                                                    max_detection_pairs_lost=20))
    queries = []
    for pose, uv, th in views(rng, xyt, n_queries, n_true):
        fake = CAM.unproject(rng.uniform([30, 30], [610, 450], (n_false, 2)),
                             rng.uniform(0, np.pi / 2, n_false))
        rays = CAM.unproject(uv, th)
        both = CeilingRays(np.r_[rays.a, fake.a], np.r_[rays.phi, fake.phi],
                           np.r_[rays.da_dq, fake.da_dq])
        queries.append((pose, both, fake))
    rows = []
    for label, loc in (("all pairs if lost (default)", gl), ("20 longest pairs only", base)):
        times, correct, wrong, wrong_false = [], 0, 0, 0
        for pose, both, fake in queries:
            t0 = time.perf_counter()
            res = loc.localize(both, SIGMA_PX, SIGMA_TH)
            times.append(time.perf_counter() - t0)
            ok = res.status == "ok"
            correct += bool(ok and consistent(res.best, pose))
            wrong += bool(ok and not consistent(res.best, pose))
            wrong_false += loc.localize(fake, SIGMA_PX, SIGMA_TH).status == "ok"
        rows.append(dict(strategy=label, detections=f"{n_true} true + {n_false} false",
                         correct=f"{correct}/{len(times)}", wrong_ok=wrong,
                         false_only_ok=f"{wrong_false}/{len(times)}",
                         median_ms=1e3 * float(np.median(times)),
                         p90_ms=1e3 * float(np.percentile(times, 90))))
    return rows


def bench_tracking(n_frames, rng):
    xyt = map_for_area(rng, 2000, density=1.2)
    # a straight drive through the middle of the map; at each frame keep at most 5 detections
    start = xyt[:, :2].mean(0) - [10.0, 0.0]
    truth = np.c_[start[0] + 0.05 * np.arange(n_frames) % 20, np.full(n_frames, start[1]),
                  np.full(n_frames, 0.2)]
    frames = []
    for pose in truth:
        det = simulate_detections(CAM, pose[None], xyt, rng, sigma_px=SIGMA_PX,
                                  sigma_theta=SIGMA_TH)
        frames.append((det.uv[:5], det.theta[:5]))
    loc = Localizer(xyt, CAM, config=LocalizerConfig(sigma_px=SIGMA_PX, sigma_theta=SIGMA_TH))
    loc.reset(truth[0], np.diag([1e-4, 1e-4, 1e-4]))
    step_t, floor_t, ekf_t, errs = [], [], [], []
    for i, (pose, (uv, th)) in enumerate(zip(truth, frames)):
        t0 = time.perf_counter()
        out = loc.step(0.1 * i, pose, uv, th)
        dt = time.perf_counter() - t0
        if i and len(uv) == 5:
            step_t.append(dt)
            t0 = time.perf_counter()
            CAM.unproject(uv, th)
            floor_t.append(time.perf_counter() - t0)
            ekf_t.append(numpy_ekf_update(pose, rng))
        if out.pose is not None:
            e = out.pose - pose
            errs.append(np.hypot(e[0], e[1]))
    med = float(np.median(step_t))
    return dict(frames=n_frames, frames_with_5=len(step_t), median_us=1e6 * med,
                p90_us=1e6 * float(np.percentile(step_t, 90)),
                unproject_only_median_us=1e6 * float(np.median(floor_t)),
                ratio_to_unproject=med / float(np.median(floor_t)),
                numpy_ekf_update_median_us=1e6 * float(np.median(ekf_t)),
                ratio_to_numpy_ekf_update=med / float(np.median(ekf_t)),
                max_err_mm=1e3 * float(np.max(errs)))


def numpy_ekf_update(pose, rng, k: int = 5) -> float:
    """Seconds for one plain numpy EKF update of a pose with k cross detections (the baseline)."""
    J = np.tile(np.array([[-1.0, 0.0, 0.3], [0.0, -1.0, -0.2], [0.0, 0.0, -1.0]]), (k, 1, 1))
    R = np.tile(np.diag([1e-6, 1e-6, 1e-5]), (k, 1, 1))
    r = rng.normal(0, 1e-3, (k, 3))
    P0 = np.diag([1e-6, 1e-6, 1e-6])
    t0 = time.perf_counter()
    W = np.linalg.inv(R)
    S = J @ P0 @ np.swapaxes(J, 1, 2) + R
    np.einsum("ni,ni->n", r, np.linalg.solve(S, r[..., None])[..., 0])  # gating
    JtW = np.einsum("nji,njk->nik", J, W)
    H = np.linalg.inv(P0) + np.einsum("nij,njk->ik", JtW, J)
    _ = pose - np.linalg.solve(H, np.einsum("nij,nj->i", JtW, r)), np.linalg.inv(H)
    return time.perf_counter() - t0


_WARM_UP_CHILD = """
import time
t0 = time.perf_counter()
import numpy as np
from ceilnav.model.camera import Camera, Mount
from ceilnav.localize.localizer import Localizer
t1 = time.perf_counter()
cam = Camera("LENSMODEL_OPENCV5", [600.0, 600.0, 320.0, 240.0, -0.2, 0.05, 0.0, 0.0, 0.0],
             (640, 480), mount=Mount(0.1, 0.0, 0.3), h_m=2.5)
xyt = np.array([[0.0, 0.0, 0.1], [0.8, 0.3, 0.5], [-0.5, 0.6, 1.2]])
loc = Localizer(xyt, cam)
t2 = time.perf_counter()
q, th = cam.project(np.zeros(3), xyt)
loc.reset(np.zeros(3), np.eye(3) * 1e-4)
loc.step(0.0, None, q, th)
t3 = time.perf_counter()
print(t1 - t0, t2 - t1, t3 - t2)
"""


def bench_warm_up() -> list:
    """Seconds (import, first Localizer, first step) in fresh processes: empty cache, then warm."""
    rows = []
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        for label in ("empty cache", "warm cache", "warm cache"):
            t0 = time.perf_counter()
            out = subprocess.run([sys.executable, "-c", _WARM_UP_CHILD], env=env, check=True,
                                 capture_output=True, text=True).stdout
            total = time.perf_counter() - t0
            imp, first, step = map(float, out.split())
            rows.append(dict(cache=label, import_s=imp, first_localizer_s=first,
                             first_step_s=step, process_s=total))
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer queries and sizes")
    ap.add_argument("--json", help="write the results here")
    ap.add_argument("--tracking-only", action="store_true", help="skip global localization")
    ap.add_argument("--warm-up", action="store_true",
                    help="also time the kernels' warm-up in fresh processes")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    sizes = [100, 1000, 10000] if args.quick else [100, 1000, 10000, 100000]
    g = [] if args.tracking_only else bench_global(sizes, 20 if args.quick else 100, rng)
    burst = [] if args.tracking_only else [
        r for n_true in (3, 4) for r in bench_false_burst(20 if args.quick else 100, rng, n_true)]
    tr = bench_tracking(300 if args.quick else 2000, rng)
    print("| map crosses | indexed pairs | build (s) | median (ms) | p90 (ms) | correct | "
          "brute force, one pair (ms) |")
    print("|---|---|---|---|---|---|---|")
    for r in g:
        bf = "-" if r["brute_one_pair_ms"] is None else f"{r['brute_one_pair_ms']:.1f}"
        print(f"| {r['map']} | {r['pairs']} | {r['build_s']:.2f} | {r['median_ms']:.2f} | "
              f"{r['p90_ms']:.2f} | {r['correct']} | {bf} |")
    print()
    if burst:
        print("| false-detection burst, 1,000 crosses | detections | correct ok | wrong ok | "
              "false ones alone: ok | median (ms) | p90 (ms) |")
        print("|---|---|---|---|---|---|---|")
        for r in burst:
            print(f"| {r['strategy']} | {r['detections']} | {r['correct']} | {r['wrong_ok']} | "
                  f"{r['false_only_ok']} | {r['median_ms']:.2f} | {r['p90_ms']:.2f} |")
        print()
    print(f"tracking step, 5 detections ({tr['frames_with_5']} frames): median "
          f"{tr['median_us']:.0f} us, p90 {tr['p90_us']:.0f} us; unprojection alone "
          f"{tr['unproject_only_median_us']:.0f} us (step / unprojection = "
          f"{tr['ratio_to_unproject']:.2f}); one plain numpy EKF update "
          f"{tr['numpy_ekf_update_median_us']:.0f} us (step / numpy update = "
          f"{tr['ratio_to_numpy_ekf_update']:.2f}); max error {tr['max_err_mm']:.2f} mm over "
          f"{tr['frames']} frames")
    w = bench_warm_up() if args.warm_up else []
    for r in w:
        print(f"fresh process, {r['cache']}: import {r['import_s']:.2f} s, first Localizer "
              f"{r['first_localizer_s']:.2f} s, first step {1e3 * r['first_step_s']:.1f} ms, "
              f"whole process {r['process_s']:.2f} s")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(dict(global_localization=g, false_burst=burst, tracking=tr, warm_up=w), f, indent=2)


if __name__ == "__main__":
    main()
