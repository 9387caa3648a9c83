"""The demo: a simulated building, a drive with a kidnapping, localized against the truth map.

What it shows today (the core issue): the runtime localizer on a simulated drive, driven by the
same files a user has (map.yaml, calib.yaml, a drive folder, detections.csv), and its accuracy
against the simulator's truth.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ceilnav.angles import wrap_pi
from ceilnav.camera import Camera, Mount
from ceilnav.formats import (Detections, Map, read_calib, read_detections, read_drive, read_map,
                             write_calib, write_detections, write_map, write_poses)
from ceilnav.formats.atomic import atomic_write_bytes, check_writable
from ceilnav.localize_drive import localize_drive
from ceilnav.localizer import LocalizerConfig
from ceilnav.odometry import OdometryNoise
from ceilnav.sim.detections import simulate_detections
from ceilnav.sim.kidnap import kidnap
from ceilnav.sim.odometry import simulate_odometry
from ceilnav.sim.trajectory import lawnmower
from ceilnav.sim.world import jittered_grid

SIGMA_PX, SIGMA_THETA = 0.15, np.radians(0.3)


@dataclass
class DemoResult:
    """Accuracy against the truth and the time each step took."""

    rows: list[tuple[str, str]] = field(default_factory=list)  # (quantity, value)
    timings: list[tuple[str, float]] = field(default_factory=list)  # (step, seconds)
    out: Path | None = None

    def table(self) -> str:
        w = max(len(k) for k, _ in self.rows + [(s, "") for s, _ in self.timings])
        lines = [f"{'accuracy against the truth':<{w}}"]
        lines += [f"  {k:<{w}}  {v}" for k, v in self.rows]
        lines += [f"{'time':<{w}}"] + [f"  {s:<{w}}  {t:6.2f} s" for s, t in self.timings]
        return "\n".join(lines)


def demo_camera() -> Camera:
    """A typical upward camera: 640x480, a mildly distorting lens, mounted off-centre."""
    return Camera("LENSMODEL_OPENCV5", [600.0, 600.0, 320.0, 240.0, -0.2, 0.05, 0.0, 0.0, 0.0],
                  (640, 480), mount=Mount(0.12, -0.03, 0.3, 0.4), h_m=2.6)


def run_demo(out: Path, seed: int = 0, force: bool = False, progress=None) -> DemoResult:
    """Simulate, write the files, localize, compare with the truth."""
    out = Path(out)
    res = DemoResult(out=out)
    for name in ("map.yaml", "calib.yaml", "detections.csv", "poses.csv"):
        check_writable(out / name, force)
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    cam = demo_camera()
    xyt = jittered_grid(rng, 14, 10, 1.2, jitter=0.25)
    wheels = lawnmower((0.6, 0.6), (14.0, 9.6), 1.2, fps=10)
    k = int(0.6 * len(wheels))
    # carried to the mirror-image spot across the building's centre, turned round: the rest of
    # the sweep stays under the crosses
    centre = np.array([0.6 + 7.0, 0.6 + 4.8])
    truth = kidnap(wheels, k, np.r_[2 * centre - wheels[k, :2], wheels[k, 2] + np.pi])
    noise = OdometryNoise()
    odo = simulate_odometry(wheels, rng, noise, scale_error=0.01)
    det = simulate_detections(cam, truth, xyt, rng, sigma_px=SIGMA_PX, sigma_theta=SIGMA_THETA,
                              false_rate=0.05)
    t = 0.1 * np.arange(len(truth))
    drive = out / "drive"
    _write_detection_drive(drive, t, odo, force)
    write_map(out / "map.yaml", Map.from_arrays(xyt), force=force,
              extra={"notes": "ceilnav demo: the simulator's true map"})
    write_calib(out / "calib.yaml", cam, force=force, notes="ceilnav demo: the true calibration")
    write_detections(out / "detections.csv",
                     Detections(t[det.frame], det.uv, det.theta), force=force)
    res.timings.append(("simulate", time.perf_counter() - t0))

    t0 = time.perf_counter()
    config = LocalizerConfig(sigma_px=SIGMA_PX, sigma_theta=SIGMA_THETA, odometry_noise=noise)
    loc = localize_drive(read_drive(drive), read_calib(out / "calib.yaml"),
                         read_map(out / "map.yaml"), read_detections(out / "detections.csv"),
                         config, progress)
    write_poses(out / "poses.csv", loc.poses, force=force)
    res.timings.append(("localize", time.perf_counter() - t0))

    st = np.array(loc.poses.status)
    ok = st == "ok"
    e = loc.poses.xyt[ok] - truth[ok]
    e[:, 2] = wrap_pi(e[:, 2])
    nees = np.einsum("ni,nij,nj->n", e, np.linalg.inv(loc.poses.cov[ok]), e)
    after = np.flatnonzero(ok & (np.arange(len(st)) >= k)
                           & (np.hypot(*(loc.poses.xyt - truth)[:, :2].T) < 0.005))
    odo_drift = np.hypot(*(odo[k - 1, :2] - truth[k - 1, :2]))
    res.rows += [
        ("frames", f"{len(st)} ({ok.sum()} ok, {(st == 'ambiguous').sum()} ambiguous, "
                   f"{(st == 'lost').sum()} lost)"),
        ("position RMS", f"{1e3 * np.sqrt(np.mean(np.sum(e[:, :2] ** 2, 1))):.2f} mm"),
        ("position max", f"{1e3 * np.max(np.hypot(e[:, 0], e[:, 1])):.2f} mm"),
        ("heading RMS", f"{np.degrees(np.sqrt(np.mean(e[:, 2] ** 2))):.3f} deg"),
        ("NEES mean (3 = honest)", f"{nees.mean():.2f}"),
        ("kidnapped at frame", f"{k}; back within 5 mm at frame {after[0] if len(after) else '-'}"),
        ("odometry drift before it", f"{1e3 * odo_drift:.0f} mm"),
    ]
    return res


def _write_detection_drive(folder: Path, t, odo, force):
    """A drive folder whose frames are tiny placeholder images: detections come from the CSV."""
    import cv2

    from ceilnav.formats import write_drive

    folder.mkdir(parents=True, exist_ok=True)
    ok, png = cv2.imencode(".png", np.full((4, 4), 255, np.uint8))
    names = []
    for i in range(len(t)):
        name = f"frame_{i:05d}.png"
        p = folder / name
        if not p.exists() or force:
            atomic_write_bytes(p, png.tobytes(), force=True)
        names.append(name)
    write_drive(folder, t, names, np.c_[t, odo], force=force)
