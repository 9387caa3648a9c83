"""Benchmark: the detector's settings on rendered drives: wide defaults, sizes measured on the
drive (ceilnav.detect.autosize), and sizes from the calibration and the crosses' true size.

Run: uv run python benchmarks/bench_detect_settings.py [--cameras 6] [--frames 30] [--json out.json]

Each "drive" is one random camera (640x480, lens distortion on most, some mirrored, 2 degrees of
tilt) and ``--frames`` rendered frames of bench_detect.py's mixed conditions (noise, blur,
vignetting, JPEG, height steps, crosses touching lights and cables, the image border), one
polarity per drive. Three settings detect every frame, with the camera:
- "defaults": ``DetectorConfig()`` (crosses 24 to 320 px, width ratio 0.12 to 0.35, auto);
- "measured": ``autosize.sized_config`` on 12 of the drive's frames (what the tools do without a
  settings file), timed separately;
- "calibrated": ``DetectorConfig.for_camera(camera, 0.20, 0.04)``, the crosses' true size.
Recall and false positives against the renderer's truth (fully visible crosses), centre RMS, and
the median CPU time per frame (time.thread_time), one thread.
"""

from __future__ import annotations

import argparse
import json
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from ceilnav.detect import DetectorConfig, detect_crosses  # noqa: E402
from ceilnav.detect.autosize import sample_frames, sized_config  # noqa: E402
from ceilnav.sim.frames import match, random_camera, random_frame  # noqa: E402


def run(n_cameras: int, n_frames: int, seed: int = 11) -> dict:
    cv2.setNumThreads(1)
    rng = np.random.default_rng(seed)
    kinds = ("defaults", "measured", "calibrated")
    tot = {k: dict(n_true=0, n_found=0, n_false=0, t=[], err=[]) for k in kinds}
    sizing = []
    for ci in range(n_cameras):
        cam = random_camera(rng, (640, 480), distortion=bool(ci % 4), mirrored=bool(ci % 2),
                            tilt_deg=2.0, hfov_deg=(50.0, 70.0))
        pol = "dark" if ci % 3 else "bright"
        frames = [random_frame(rng, cam, polarity=pol, n_touching=int(rng.integers(0, 3)),
                               step=rng.random() < 0.15, blur_px=rng.uniform(0.5, 1.2),
                               noise_sigma=rng.uniform(1.0, 3.0), vignetting=rng.uniform(0, 0.3),
                               jpeg_quality=int(rng.integers(80, 95)) if rng.random() < 0.25
                               else None, near_border=int(rng.integers(0, 2)))
                  for _ in range(n_frames)]
        t0 = time.thread_time()
        measured, n = sized_config([frames[i].image for i in sample_frames(n_frames)], camera=cam)
        sizing.append(dict(camera=ci, polarity=pol, crosses_measured=n,
                           seconds=time.thread_time() - t0,
                           measured=dict(arm_length_px=measured.arm_length_px,
                                         width_ratio=measured.width_ratio,
                                         polarity=measured.polarity)))
        configs = {"defaults": DetectorConfig(), "measured": measured,
                   "calibrated": DetectorConfig.for_camera(cam, 0.20, 0.04)}
        for k, cfg in configs.items():
            detect_crosses(frames[0].image, cfg, camera=cam)  # the camera's lookup table
            for fr in frames:
                t0 = time.thread_time()
                det = detect_crosses(fr.image, cfg, camera=cam)
                tot[k]["t"].append(time.thread_time() - t0)
                m = match(fr, det)
                for f in ("n_true", "n_found", "n_false"):
                    tot[k][f] += getattr(m, f)
                tot[k]["err"].append(m.err_px)
    rows = []
    for k, c in tot.items():
        e = np.concatenate(c["err"])
        rows.append(dict(settings=k, crosses=c["n_true"], recall=c["n_found"] / c["n_true"],
                         false_positives=c["n_false"],
                         centre_rms_px=float(np.sqrt((e ** 2).sum(1).mean())),
                         time_ms_median=1e3 * float(np.median(c["t"]))))
    return dict(rows=rows, sizing=sizing, cameras=n_cameras, frames_per_camera=n_frames)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cameras", type=int, default=6)
    ap.add_argument("--frames", type=int, default=30, help="frames per camera")
    ap.add_argument("--json", help="write the results here")
    args = ap.parse_args()
    res = run(args.cameras, args.frames)
    base = next(r for r in res["rows"] if r["settings"] == "calibrated")["time_ms_median"]
    print("| settings | crosses | recall | false positives | centre RMS (px) | ms / frame | "
          "vs calibrated |")
    print("|---|---|---|---|---|---|---|")
    for r in res["rows"]:
        print(f"| {r['settings']} | {r['crosses']} | {r['recall']:.4f} | {r['false_positives']} "
              f"| {r['centre_rms_px']:.4f} | {r['time_ms_median']:.2f} | "
              f"{r['time_ms_median'] / base:.2f} |")
    s = res["sizing"]
    print(f"measuring on 12 frames: {min(x['seconds'] for x in s):.2f} to "
          f"{max(x['seconds'] for x in s):.2f} s per drive, {min(x['crosses_measured'] for x in s)}"
          f" to {max(x['crosses_measured'] for x in s)} crosses; polarity right on "
          f"{sum(x['measured']['polarity'] == x['polarity'] for x in s)} of {len(s)} drives")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=2)


if __name__ == "__main__":
    main()
