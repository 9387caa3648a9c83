"""Benchmark of the cross detector on rendered frames, against two baselines run the same way.

For each image size (640x480 and 1280x960), ``--frames`` frames with mixed conditions: distorted
lens (OpenCV5 model) or pinhole, mirrored or not, up to 2 degrees of tilt, dark or bright crosses,
tile grid, lights, fixtures and cables (some touching crosses), a height step in some frames,
crosses cut by the image border, sensor noise 1..3 grey levels, blur 0.5..1.2 px, vignetting, JPEG
in some frames. The detector gets the camera and DetectorConfig.for_camera (polarity known).

Reported per size: centre RMS (px) and angle RMS (deg) of matched, fully visible crosses; recall;
false positives per frame (detections near no cross); detections of cut/occluded crosses per
frame; median time per frame (single thread, CPU time of the calling thread, so that other
processes on a shared machine weigh less; wall time is reported too), and the ratio to ArUco.

Truth: "fully visible" is ``frame_truth``'s (every outline corner and edge midpoint inside the
image, not hidden by a height step, and every outline corner on the ceiling surface holding the
centre: the renderer cuts a cross that overhangs its bulkhead's edge). ``truth_overhanging_surface``
counts fully visible crosses that overhang their surface anyway (a check: 0 since frame_truth
tests it), ``recall_on_one_surface`` the recall without them. Baselines, timed on the same kind of
frames:

- ArUco: cv2.aruco.ArucoDetector on an image of the same size with as many 4x4 markers as the
  frame has crosses, each as large as a cross, blurred and noised the same way.
- threshold + centroid: adaptive threshold, connected components, an area filter and the blob
  centroid (what a plain blob detector reports), scored like the detector.

Usage:
    uv run python benchmarks/bench_detect.py --frames 500 --json bench_detect.json
"""

from __future__ import annotations

import argparse
import json
import time

import cv2
import numpy as np

from ceilnav.detect import DetectorConfig, detect_crosses
from ceilnav.sim.frames import match, random_camera, random_frame


def threshold_centroid(img, config: DetectorConfig, polarity: str):
    """Baseline: adaptive threshold + connected components + area filter -> blob centroids."""
    work = 255 - img if polarity == "dark" else img
    block = int(np.clip(round(config.arm_length_px[1]), 15, 255)) | 1
    mask = cv2.adaptiveThreshold(work, 255, cv2.ADAPTIVE_THRESH_MEAN_C, cv2.THRESH_BINARY, block,
                                 -config.threshold_offset)
    n, _, stats, cent = cv2.connectedComponentsWithStats(mask, connectivity=8)
    L0, L1 = config.arm_length_px
    r0, r1 = config.width_ratio
    a_lo, a_hi = 0.5 * L0 * L0 * (2 * r0 - r0 * r0), 1.5 * L1 * L1 * (2 * r1 - r1 * r1)
    keep = (stats[:, 4] >= a_lo) & (stats[:, 4] <= a_hi)
    keep[0] = False
    uv = cent[keep]

    class R:
        pass

    r = R()
    r.uv, r.theta = uv, np.zeros(len(uv))
    return r


def aruco_frame(rng, size, n_markers, marker_px, blur, noise):
    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    w, h = size
    img = np.full((h, w), 200, np.uint8)
    m = int(max(16, marker_px))
    placed = 0
    tries = 0
    while placed < n_markers and tries < 200:
        tries += 1
        x, y = rng.integers(m // 2, w - 2 * m), rng.integers(m // 2, h - 2 * m)
        if img[y - m // 4:y + m + m // 4, x - m // 4:x + m + m // 4].min() < 200:
            continue
        img[y:y + m, x:x + m] = cv2.aruco.generateImageMarker(d, placed, m)
        placed += 1
    f = cv2.GaussianBlur(img.astype(np.float32), (0, 0), blur)
    f += rng.standard_normal(f.shape).astype(np.float32) * noise
    return np.clip(np.rint(f), 0, 255).astype(np.uint8)


def timed(fn, *args, repeat=3, **kw):
    """(result, best thread CPU time, best wall time) over ``repeat`` calls."""
    best, best_wall = np.inf, np.inf
    out = None
    for _ in range(repeat):
        t, tw = time.thread_time(), time.perf_counter()
        out = fn(*args, **kw)
        best = min(best, time.thread_time() - t)
        best_wall = min(best_wall, time.perf_counter() - tw)
    return out, best, best_wall


def overhanging(fr) -> np.ndarray:
    """(K,) True for the frame's crosses whose outline leaves the surface holding their centre."""
    sc = fr.scene
    corners = sc.cross_corners()[fr.ids]  # (K, 12, 2)
    surf = sc.surface_of(corners.reshape(-1, 2)).reshape(len(fr.ids), -1)
    return np.any(surf != sc.surface_of(sc.crosses[fr.ids, :2])[:, None], axis=1)


def run_size(size, n_frames, seed):
    rng = np.random.default_rng(seed)
    cams = [random_camera(rng, size, distortion=bool(i % 4), mirrored=bool(i % 2), tilt_deg=2.0,
                          hfov_deg=(50.0, 70.0)) for i in range(8)]
    cfgs = {}
    aruco = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50),
                                    cv2.aruco.DetectorParameters())
    acc = {k: [] for k in ("err", "eth", "t_det", "t_base", "t_aruco", "err_b", "w_det", "w_aruco")}
    cnt = dict(n_true=0, n_found=0, n_false=0, n_partial=0, b_found=0, b_false=0, aruco_found=0,
               aruco_n=0, n_overhang=0, n_overhang_found=0)
    for i in range(n_frames):
        ci = i % len(cams)
        cam = cams[ci]
        pol = "dark" if rng.random() < 0.6 else "bright"
        blur, noise = rng.uniform(0.5, 1.2), rng.uniform(1.0, 3.0)
        fr = random_frame(rng, cam, polarity=pol, n_touching=int(rng.integers(0, 3)),
                          step=rng.random() < 0.15, blur_px=blur, noise_sigma=noise,
                          vignetting=rng.uniform(0.0, 0.3),
                          jpeg_quality=int(rng.integers(80, 95)) if rng.random() < 0.25 else None,
                          near_border=int(rng.integers(0, 2)))
        key = (ci, pol)
        if key not in cfgs:
            cfgs[key] = DetectorConfig.for_camera(cam, 0.20, 0.04, polarity=pol)
            detect_crosses(fr.image, cfgs[key], camera=cam)  # builds the camera's lookup table
        cfg = cfgs[key]
        det, t, tw = timed(detect_crosses, fr.image, cfg, camera=cam)
        m = match(fr, det)
        acc["err"].append(m.err_px)
        acc["eth"].append(m.err_theta)
        acc["t_det"].append(t)
        acc["w_det"].append(tw)
        over = overhanging(fr) & fr.fully_visible
        if over.any():
            cnt["n_overhang"] += int(over.sum())
            found = [len(det) and np.hypot(*(det.uv - fr.q_px[k]).T).min() <= 3.0
                     for k in np.flatnonzero(over)]
            cnt["n_overhang_found"] += int(sum(found))
        for k in ("n_true", "n_found", "n_false", "n_partial"):
            cnt[k] += getattr(m, k)
        b, tb, _ = timed(threshold_centroid, fr.image, cfg, pol)
        mb = match(fr, b)
        acc["err_b"].append(mb.err_px)
        acc["t_base"].append(tb)
        cnt["b_found"] += mb.n_found
        cnt["b_false"] += mb.n_false
        n_mark = max(1, len(fr.ids))
        marker_px = 0.2 * cam.focal_px / cam.h_m
        aimg = aruco_frame(rng, size, n_mark, marker_px * 0.9, blur, noise)
        (corners, ids, _), ta, taw = timed(aruco.detectMarkers, aimg)
        acc["t_aruco"].append(ta)
        acc["w_aruco"].append(taw)
        cnt["aruco_n"] += n_mark
        cnt["aruco_found"] += 0 if ids is None else len(ids)
    err = np.concatenate(acc["err"])
    eth = np.concatenate(acc["eth"])
    err_b = np.concatenate(acc["err_b"])
    nf = n_frames
    return {
        "size": f"{size[0]}x{size[1]}", "frames": nf, "crosses_fully_visible": cnt["n_true"],
        "detector": {
            "centre_rms_px": float(np.sqrt((err ** 2).sum(1).mean())) if len(err) else None,
            "angle_rms_deg": float(np.rad2deg(np.sqrt((eth ** 2).mean()))) if len(eth) else None,
            "recall": cnt["n_found"] / max(1, cnt["n_true"]),
            "truth_overhanging_surface": cnt["n_overhang"],
            "recall_on_one_surface": (cnt["n_found"] - cnt["n_overhang_found"])
            / max(1, cnt["n_true"] - cnt["n_overhang"]),
            "false_pos_per_frame": cnt["n_false"] / nf,
            "cut_or_occluded_detections_per_frame": cnt["n_partial"] / nf,
            "time_ms_median": 1e3 * float(np.median(acc["t_det"])),
            "time_ms_p95": 1e3 * float(np.percentile(acc["t_det"], 95)),
            "wall_ms_median": 1e3 * float(np.median(acc["w_det"])),
            "time_ratio_to_aruco": float(np.median(acc["t_det"]) / np.median(acc["t_aruco"])),
        },
        "threshold_centroid": {
            "centre_rms_px": float(np.sqrt((err_b ** 2).sum(1).mean())) if len(err_b) else None,
            "recall": cnt["b_found"] / max(1, cnt["n_true"]),
            "false_pos_per_frame": cnt["b_false"] / nf,
            "time_ms_median": 1e3 * float(np.median(acc["t_base"])),
        },
        "aruco": {
            "recall": cnt["aruco_found"] / max(1, cnt["aruco_n"]),
            "time_ms_median": 1e3 * float(np.median(acc["t_aruco"])),
            "wall_ms_median": 1e3 * float(np.median(acc["w_aruco"])),
        },
    }


def table(results) -> str:
    f = lambda x, p=3: "-" if x is None else f"{x:.{p}f}"  # noqa: E731
    rows = ["| size | method | centre RMS (px) | angle RMS (deg) | recall | FP / frame | time / frame (ms) | vs ArUco |",
            "|---|---|---|---|---|---|---|---|"]
    for r in results:
        d, b, a = r["detector"], r["threshold_centroid"], r["aruco"]
        rows.append(f"| {r['size']} | ceilnav detect_crosses | {f(d['centre_rms_px'], 4)} | "
                    f"{f(d['angle_rms_deg'], 4)} | {f(d['recall'], 4)} | {f(d['false_pos_per_frame'], 4)} | "
                    f"{f(d['time_ms_median'], 2)} | {f(d['time_ratio_to_aruco'], 2)} |")
        rows.append(f"| {r['size']} | threshold + centroid | {f(b['centre_rms_px'], 4)} | - | "
                    f"{f(b['recall'], 4)} | {f(b['false_pos_per_frame'], 3)} | {f(b['time_ms_median'], 2)} | "
                    f"{f(b['time_ms_median'] / a['time_ms_median'], 2)} |")
        rows.append(f"| {r['size']} | OpenCV ArucoDetector (ArUco board) | - | - | {f(a['recall'], 4)} | - | "
                    f"{f(a['time_ms_median'], 2)} | 1 |")
    return "\n".join(rows)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=500, help="frames per image size")
    ap.add_argument("--json", default=None, help="write the results to this JSON file")
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--sizes", default="640x480,1280x960")
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    results = []
    for k, s in enumerate(args.sizes.split(",")):
        w, h = map(int, s.split("x"))
        results.append(run_size((w, h), args.frames, args.seed + k))
    print(table(results))
    for r in results:
        d = r["detector"]
        print(f"{r['size']}: {r['crosses_fully_visible']} fully visible crosses, of which "
              f"{d['truth_overhanging_surface']} overhang their surface's edge (drawn cut); recall "
              f"without them {d['recall_on_one_surface']:.4f}; cut/occluded detections per frame "
              f"{d['cut_or_occluded_detections_per_frame']:.3f}; p95 {d['time_ms_p95']:.2f} ms; "
              f"wall median {d['wall_ms_median']:.2f} ms (ArUco {r['aruco']['wall_ms_median']:.2f})")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"command": f"bench_detect.py --frames {args.frames}", "results": results}, fh,
                      indent=2)
    return results


if __name__ == "__main__":
    main()
