"""Benchmark: the localizer when the input is off (issue 14, part 3): never confidently wrong.

Run: uv run python benchmarks/bench_honesty.py [--seeds 0 1 2]

For each fault of ceilnav.sim.faults (the relocalization scenario's drive, detections simulated
from the measurement model, 0.15 px and 0.3 deg of noise, 0.05 false detections a frame) the
runtime localizer is run with the calibration it is given, and compared with the simulator's
truth: frames ok, ok but more than 0.5 m off, the worst error of an ok frame, the share of
frames lost, the position RMS of the ok frames, the NEES of the ok frames (3 for an honest
covariance) and the reasons the localizer gave for the frames it did not call ok.
"""

from __future__ import annotations

import argparse
from collections import Counter

import numpy as np

from ceilnav.model.angles import wrap_pi
from ceilnav.sim.faults import FAULTS, faulty_drive


def run_case(fault: str, seed: int):
    """(outputs, drive, localizer) of one faulty drive."""
    case = faulty_drive(fault, seed)
    outs, loc = case.localize()
    return outs, case, loc


def figures(outs, truth) -> dict:
    st = np.array([o.status for o in outs])
    ok = st == "ok"
    err = np.array([np.hypot(*(o.pose[:2] - truth[i, :2])) if o.pose is not None else np.nan
                    for i, o in enumerate(outs)])
    nees = []
    for i in np.flatnonzero(ok):
        e = outs[i].pose - truth[i]
        e[2] = wrap_pi(e[2])
        nees.append(float(e @ np.linalg.solve(outs[i].cov, e)))
    return dict(frames=len(st), ok=int(ok.sum()), ok_wrong=int(np.sum(ok & (err > 0.5))),
                worst=float(np.nanmax(err[ok])) if ok.any() else float("nan"),
                lost=float(np.mean(st == "lost")),
                rms_mm=1e3 * float(np.sqrt(np.mean(err[ok] ** 2))) if ok.any() else float("nan"),
                nees=float(np.mean(nees)) if nees else float("nan"))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--faults", nargs="+", default=list(FAULTS))
    args = ap.parse_args()
    print(f"{'fault':15s} seed frames   ok  ok>0.5m  worst ok (m)  lost  RMS ok (mm)  NEES")
    for fault in args.faults:
        for seed in args.seeds:
            outs, case, loc = run_case(fault, seed)
            f = figures(outs, case.truth)
            print(f"{fault:15s} {seed:4d} {f['frames']:6d} {f['ok']:4d} {f['ok_wrong']:8d} "
                  f"{f['worst']:13.4f} {100 * f['lost']:4.0f}% {f['rms_mm']:12.3f} "
                  f"{f['nees']:5.1f}")
            reasons = Counter(o.reason.split(":")[0] for o in outs if o.status != "ok")
            for r, n in reasons.most_common(4):
                print(f"{'':20s}{n:5d}  {r}")
            for w in loc.monitor.summary():
                print(f"{'':20s}warning: {w}")


if __name__ == "__main__":
    main()
