"""Measure `calib ceiling` against the simulator's truth over seeds: errors and honesty of sigmas.

    uv run python -m benchmarks/bench_calib_accuracy.py --seeds 16            # with intrinsics
    uv run python -m benchmarks/bench_calib_accuracy.py --seeds 8 --no-intrinsics --lens pinhole
    uv run python -m benchmarks/bench_calib_accuracy.py --seeds 8 --two-heights --no-intrinsics

Prints, per parameter, the RMS and worst error and the RMS of the normalised errors
(error / reported sigma: 1 when the sigmas are honest), and the share of correct mirrorings
(odd seeds have a mirrored image).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from calib.ceiling.calibrate import calibrate_ceiling
from ceilnav.sim.bay import errors, simulate_bay

UNIT = {"k_px_per_m": (1.0, "px/m"), "f_px": (1.0, "px"), "h_m": (1e3, "mm"),
        "cx": (1.0, "px"), "cy": (1.0, "px"), "mount.x": (1e3, "mm"), "mount.y": (1e3, "mm"),
        "mount.z": (1e3, "mm"), "mount.theta": (np.degrees(1), "deg"),
        "tilt.roll": (np.degrees(1), "deg"), "tilt.pitch": (np.degrees(1), "deg"),
        "odometry_scale": (1.0, "")}


def measure(seeds, intrinsics=True, lens="opencv5", two_heights=False, path="bay"):
    errs, mirrors, times, rel_k = {}, [], [], []
    for seed in seeds:
        sim = simulate_bay(seed, mirrored=seed % 2 == 1, lens=lens, path=path,
                           two_heights=two_heights)
        t0 = time.perf_counter()
        cal = calibrate_ceiling(sim.drive, sim.known_map, sim.detections,
                                intrinsics=sim.lens if intrinsics else None,
                                image_size=sim.camera.image_size)
        times.append(time.perf_counter() - t0)
        mirrors.append(cal.mirrored == sim.camera.mirrored)
        for name, (e, s) in errors(cal, sim).items():
            errs.setdefault(name, []).append((e, s))
        rel_k.append(errors(cal, sim)["k_px_per_m"][0] / cal.k_px_per_m)
    return errs, mirrors, times, rel_k


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=16)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--no-intrinsics", action="store_true")
    ap.add_argument("--lens", default="opencv5", choices=["opencv5", "pinhole"])
    ap.add_argument("--two-heights", action="store_true")
    args = ap.parse_args()
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    errs, mirrors, times, rel_k = measure(seeds, not args.no_intrinsics, args.lens,
                                          args.two_heights)
    print(f"{len(seeds)} seeds, mirroring right in {sum(mirrors)}/{len(mirrors)}, "
          f"{np.mean(times):.2f} s per calibration; k relative error RMS "
          f"{np.sqrt(np.mean(np.square(rel_k))):.2e}, max {np.max(np.abs(rel_k)):.2e}")
    print(f"{'parameter':<15} {'RMS error':>12} {'max error':>12}  {'RMS err/sigma':>13}")
    allz = []
    for name, v in errs.items():
        e, s = np.array([x[0] for x in v]), np.array([np.nan if x[1] is None else x[1] for x in v])
        f, unit = UNIT[name]
        z = e / s
        allz.append(z)
        print(f"{name:<15} {f * np.sqrt(np.mean(e ** 2)):>9.4g} {unit:<3}"
              f"{f * np.max(np.abs(e)):>9.4g} {unit:<3} {np.sqrt(np.mean(z ** 2)):>12.2f}")
    allz = np.concatenate(allz)
    print(f"all parameters: RMS of error/sigma {np.sqrt(np.nanmean(allz ** 2)):.2f} "
          f"over {np.isfinite(allz).sum()} estimates")


if __name__ == "__main__":
    main()
