"""`survey demo`: the commissioning workflow end to end on a simulated building.

calib and survey never import each other, so the demo that chains them lives here, in the CLI
layer: (1) `calib ceiling` on a simulated calibration bay, (2) `survey solve` of a building with
the calibration it produced (not the true one) and three anchor crosses, (3) `localize` of a fresh
drive with a kidnapping against the surveyed map, (4) `survey report` of the map on that drive
(reusing step 3's localization) into survey-report/. Each step is compared with the simulator's
truth; the files a user would have are written to the output folder.

The drives are simulated at the detection level (the measurement model plus pixel noise, false
detections and wheel odometry with drift), which keeps the demo within seconds; `survey simulate`
renders the same kind of worlds into images for the detector.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from calib.ceiling import calibrate_ceiling, write_calibration
from ceilnav.sim.bay import simulate_bay
from ceilnav.model.angles import quarter_diff, wrap_pi
from ceilnav.formats import (Detections, Drive, Map, Poses, read_calib, write_detections,
                             write_drive, write_map, write_poses)
from ceilnav.formats.atomic import atomic_write_bytes, check_writable
from ceilnav.localize.drive import localize_drive
from ceilnav.localize.localizer import LocalizerConfig
from ceilnav.model.odometry import OdometryNoise
from ceilnav.sim.detections import simulate_detections
from ceilnav.sim.kidnap import kidnap
from ceilnav.sim.odometry import simulate_odometry
from ceilnav.sim.trajectory import DriveBuilder, lawnmower
from ceilnav.sim.world import jittered_grid
from survey.report import REPORT_FILES, ReportOptions, build_report
from survey.solve import SurveyOptions, solve_survey

FPS = 5.0
SIGMA_PX, SIGMA_THETA = 0.15, np.radians(0.3)
OUTPUTS = ("calib.yaml", "map.yaml", "poses.csv", "survey-drive/frames.csv",
           "survey-drive/detections.csv", "run-drive/frames.csv", "run-drive/detections.csv",
           *(f"survey-report/{n}" for n in REPORT_FILES))


@dataclass
class DemoResult:
    """Accuracy against the truth and the time each step took."""

    rows: list[tuple[str, str, str]] = field(default_factory=list)  # (step, quantity, value)
    timings: list[tuple[str, float]] = field(default_factory=list)  # (step, seconds)
    out: Path | None = None
    report: Path | None = None  # the survey report's page

    def value(self, quantity: str) -> str:
        return next(v for _, q, v in self.rows if q == quantity)

    def table(self) -> str:
        w = max(len(q) for _, q, _ in self.rows)
        lines, last = ["accuracy against the simulator's truth"], None
        for step, q, v in self.rows:
            if step != last:
                lines.append(f"  {step}")
                last = step
            lines.append(f"    {q:<{w}}  {v}")
        lines.append("time")
        lines += [f"    {s:<{w}}  {t:6.2f} s" for s, t in self.timings]
        if self.report is not None:
            lines.append(f"survey report: {self.report}")
        return "\n".join(lines)


def run_demo(out, seed: int = 0, force: bool = False) -> DemoResult:
    """Calibrate, survey, localize; compare each with the truth; write the files under ``out``."""
    out = Path(out)
    for name in OUTPUTS:
        check_writable(out / name, force)
    res = DemoResult(out=out)
    rng = np.random.default_rng(seed)

    # 1. calib ceiling on a bay of known crosses, with the lens intrinsics known
    t0 = time.perf_counter()
    bay = simulate_bay(seed)
    cal = calibrate_ceiling(bay.drive, bay.known_map, bay.detections, intrinsics=bay.lens)
    write_calibration(out / "calib.yaml", cal, force=force, notes="ceilnav demo: calib ceiling")
    truth_cam, cam = bay.camera, cal.camera
    k_true = truth_cam.focal_px / truth_cam.h_m
    res.timings.append(("calib ceiling", time.perf_counter() - t0))
    mount_err = np.hypot(cam.mount.x - truth_cam.mount.x, cam.mount.y - truth_cam.mount.y)
    res.rows += [
        ("calib ceiling", "k = f/h error", f"{100 * (cal.k_px_per_m / k_true - 1):+.4f} %"),
        ("calib ceiling", "h error", f"{1e3 * (cal.h_m - truth_cam.h_m):+.2f} mm"),
        ("calib ceiling", "mount offset error", f"{1e3 * mount_err:.2f} mm"),
        ("calib ceiling", "mount yaw error",
         f"{np.degrees(wrap_pi(cam.mount.theta - truth_cam.mount.theta)):+.4f} deg"),
        ("calib ceiling", "mirrored", f"{cam.mirrored} (truth {truth_cam.mirrored})"),
    ]

    # 2. survey solve of a building, with the calibration just made and three anchors
    t0 = time.perf_counter()
    xyt = jittered_grid(rng, 12, 8, 1.2, jitter=0.2)
    sweep = lawnmower((0.3, 0.3), (13.0, 8.4), 1.2, fps=FPS)
    back = DriveBuilder(sweep[-1], FPS).drive_to(0.3, 8.7).drive_to(0.3, 0.3).build()
    truth = np.concatenate([sweep, back[1:]])
    odo = simulate_odometry(truth, rng, OdometryNoise(), scale_error=0.01)
    det = simulate_detections(truth_cam, truth, xyt, rng, sigma_px=SIGMA_PX,
                              sigma_theta=SIGMA_THETA, false_rate=0.05)
    corners = [int(np.argmin(xyt[:, 0] + xyt[:, 1])), int(np.argmax(xyt[:, 0] - xyt[:, 1])),
               int(np.argmax(xyt[:, 0] + xyt[:, 1]))]
    anchors = Map.from_arrays(xyt[corners], ids=[f"A{j}" for j in range(3)])
    t = np.arange(len(truth)) / FPS
    _write_detection_drive(out / "survey-drive", t, odo, det, force)
    sv = solve_survey(odo, cam, det.frame, det.uv, det.theta, frame_times=t, anchors=anchors,
                      options=SurveyOptions(sigma_px=SIGMA_PX, sigma_theta=SIGMA_THETA))
    write_map(out / "map.yaml", sv.map, force=force, extra={"notes": "ceilnav demo: survey solve"})
    res.timings.append(("survey solve", time.perf_counter() - t0))
    res.rows += _map_accuracy(sv.map, xyt)

    # 3. localize a fresh drive (with a kidnapping) against the surveyed map
    t0 = time.perf_counter()
    run = lawnmower((1.0, 0.9), (11.0, 7.0), 1.5, fps=10.0)
    kf = int(0.6 * len(run))
    centre = xyt[:, :2].mean(0)
    run_truth = kidnap(run, kf, np.r_[2 * centre - run[kf, :2], run[kf, 2] + np.pi])
    run_odo = simulate_odometry(run, rng, OdometryNoise(), scale_error=0.01)
    run_det = simulate_detections(truth_cam, run_truth, xyt, rng, sigma_px=SIGMA_PX,
                                  sigma_theta=SIGMA_THETA, false_rate=0.05)
    rt = np.arange(len(run_truth)) / 10.0
    _write_detection_drive(out / "run-drive", rt, run_odo, run_det, force)
    drive = Drive(out / "run-drive", rt, [Path("none")] * len(rt), np.c_[rt, run_odo])
    calib = read_calib(out / "calib.yaml")
    run_detections = Detections(rt[run_det.frame], run_det.uv, run_det.theta)
    config = LocalizerConfig(sigma_px=SIGMA_PX, sigma_theta=SIGMA_THETA)
    loc = localize_drive(drive, calib, sv.map, run_detections, config)
    write_poses(out / "poses.csv", loc.poses, force=force)
    res.timings.append(("localize", time.perf_counter() - t0))
    res.rows += _pose_accuracy(loc, run_truth, kf)

    # 4. survey report: the map checked against the run drive, with the localization just made
    t0 = time.perf_counter()
    n = len(rt)
    rep = build_report(sv.map, drive, calib, run_detections, out / "survey-report",
                       truth=Poses(rt, run_truth, ["ok"] * n, np.zeros((n, 3, 3))),
                       options=ReportOptions(localizer=config), force=force, localization=loc,
                       inputs={"what": "ceilnav survey demo", "map": out / "map.yaml",
                               "drive": out / "run-drive", "calibration": out / "calib.yaml",
                               "seed": seed})
    res.timings.append(("survey report", time.perf_counter() - t0))
    res.rows.append(("survey report", "flagged crosses", str(len(rep.flagged))))
    res.report = rep.html
    return res


def _map_accuracy(m: Map, xyt) -> list:
    from scipy.spatial import cKDTree

    d, j = cKDTree(m.xyt[:, :2]).query(xyt[:, :2])
    found = d < 0.05
    e = m.xyt[j[found], :2] - xyt[found, :2]
    et = quarter_diff(m.xyt[j[found], 2], xyt[found, 2])
    cov = m.cov[j[found]]
    ok = np.all(np.isfinite(cov), axis=(1, 2))
    r = np.c_[e, et][ok]
    nees = np.einsum("ni,nij,nj->n", r, np.linalg.inv(cov[ok]), r)
    extra = len(m) - found.sum()
    return [("survey solve", "crosses found", f"{found.sum()} of {len(xyt)} ({extra} extra)"),
            ("survey solve", "position RMS (no alignment)",
             f"{1e3 * np.sqrt(np.mean(np.sum(e ** 2, 1))):.2f} mm"),
            ("survey solve", "orientation RMS", f"{np.degrees(np.sqrt(np.mean(et ** 2))):.3f} deg"),
            ("survey solve", "covariance NEES (3 = honest)", f"{nees.mean():.2f}")]


def _pose_accuracy(loc, truth, kf) -> list:
    st = np.array(loc.poses.status)
    ok = st == "ok"
    e = loc.poses.xyt[ok] - truth[ok]
    e[:, 2] = wrap_pi(e[:, 2])
    nees = np.einsum("ni,nij,nj->n", e, np.linalg.inv(loc.poses.cov[ok]), e)
    err = np.hypot(*(loc.poses.xyt - truth)[:, :2].T)
    back = np.flatnonzero(ok[kf:] & (err[kf:] < 0.005))
    return [("localize", "frames",
             f"{len(st)} ({ok.sum()} ok, {(st == 'ambiguous').sum()} ambiguous, "
             f"{(st == 'lost').sum()} lost)"),
            ("localize", "position RMS", f"{1e3 * np.sqrt(np.mean(np.sum(e[:, :2] ** 2, 1))):.2f} mm"),
            ("localize", "heading RMS", f"{np.degrees(np.sqrt(np.mean(e[:, 2] ** 2))):.3f} deg"),
            ("localize", "NEES mean (3 = honest)", f"{nees.mean():.2f}"),
            ("localize", "kidnapped at frame",
             f"{kf}; back within 5 mm after {back[0] if len(back) else '-'} frames")]


def _write_detection_drive(folder: Path, t, odo, det, force):
    """A drive folder for detection-level data: frames.csv (with 1-pixel placeholder frames:
    the detections come from detections.csv), odometry.csv and detections.csv."""
    import cv2

    (folder / "frames").mkdir(parents=True, exist_ok=True)
    ok, png = cv2.imencode(".png", np.full((1, 1), 255, np.uint8))
    names = [f"frames/{i:05d}.png" for i in range(len(t))]
    for n in names:
        atomic_write_bytes(folder / n, png.tobytes(), force=True)
    write_drive(folder, t, names, np.c_[t, odo], force=force)
    write_detections(folder / "detections.csv", Detections(t[det.frame], det.uv, det.theta),
                     force=force)
