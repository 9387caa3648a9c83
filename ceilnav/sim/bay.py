"""Simulated calibration drives with truth, for tests and the accuracy measurement.

Detection-level: the truth is ``Camera.project`` through ceilnav.sim.detections (no images),
16 known crosses about 1.2 m apart around the bay (ceilnav.sim.world.jittered_grid), the
commissioning drive ``calibration_bay`` (rotations in place and straight legs) or a straight line
without any rotation, and odometry from ceilnav.sim.odometry (the core noise model) with a scale
error.

Example:
    >>> s = simulate_bay(0)
    >>> len(s.known_map), s.camera.mirrored, round(s.true_odometry_scale, 6)
    (16, False, 0.990099)
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ceilnav.model.angles import wrap_pi
from ceilnav.model.camera import Camera, Mount
from ceilnav.formats import Detections, Drive, Map
from ceilnav.model.odometry import OdometryNoise
from ceilnav.sim.detections import simulate_detections
from ceilnav.sim.odometry import simulate_odometry
from ceilnav.sim.trajectory import calibration_bay
from ceilnav.sim.world import jittered_grid

FPS = 5.0
SIGMA_PX, SIGMA_THETA = 0.15, np.radians(0.3)
ODO_SCALE_ERROR = 0.01  # odometry reads 1 % long: the true scale is 1 / 1.01


@dataclass
class SimulatedBay:
    camera: Camera  # the truth
    known_map: Map
    drive: Drive  # in memory (no images)
    detections: Detections
    true_poses: np.ndarray  # (N, 3)
    true_odometry_scale: float

    @property
    def lens(self) -> Camera:
        """The intrinsics alone, as `calib intrinsics` would give them."""
        c = self.camera
        return Camera(c.lensmodel, c.intrinsics, c.image_size)


def true_camera(seed: int, mirrored: bool, lens: str = "opencv5", mount_z=None) -> Camera:
    """A 640x480 camera 2.6 m below the ceiling, mounted off-centre, yaw varying with the seed.

    lens 'opencv5': a mildly distorting lens with unequal fx, fy and a small tilt; 'pinhole':
    f 580 px, principal point at the image centre, no tilt.
    """
    mount = Mount(0.12, -0.03, float(wrap_pi(0.3 + 1.1 * seed)), mount_z)
    if lens == "opencv5":
        return Camera("LENSMODEL_OPENCV5", [600.0, 598.0, 322.0, 237.0, -0.2, 0.05, 0.0, 0.0, 0.0],
                      (640, 480), mirrored=mirrored, mount=mount, h_m=2.6, tilt=(0.004, -0.003))
    if lens == "pinhole":
        return Camera.pinhole(580.0, 319.5, 239.5, (640, 480), mirrored=mirrored, mount=mount,
                              h_m=2.6)
    raise ValueError(f"lens: 'opencv5' or 'pinhole', got {lens!r}")


def straight_line_drive(fps: float = FPS) -> np.ndarray:
    """Forward and back twice along one line at a fixed heading: no rotation at all."""
    n = int(1.6 / 0.3 * fps)
    x = np.r_[np.linspace(-0.8, 0.8, n), np.linspace(0.8, -0.8, n)]
    x = np.r_[x, x]
    return np.c_[x * np.cos(0.4), x * np.sin(0.4), np.full(len(x), 0.4)]


def simulate_bay(seed: int, mirrored: bool = False, lens: str = "opencv5", path: str = "bay",
                 two_heights: bool = False, camera: Camera | None = None) -> SimulatedBay:
    """One simulated calibration drive. two_heights: crosses alternately at 2.9 and 3.5 m with
    the camera 0.4 m above the floor, and a pinhole whose principal point is off-centre.

    camera: the true camera to calibrate (e.g. a survey scenario's) instead of
    ``true_camera(seed, mirrored, lens)``; ``mirrored`` and ``lens`` are then unused. The bay's
    ceiling is at its h_m above the lens; when it has ``mount.z`` the map gives every cross that
    height, ``z = mount.z + h_m`` (the reference ceiling, above the floor), so that `calib
    ceiling` with the intrinsics known finds mount.z as well. Not with two_heights.
    """
    rng = np.random.default_rng(seed)
    if camera is not None and two_heights:
        raise ValueError("simulate_bay: camera= and two_heights=True do not go together")
    cam = camera if camera is not None else true_camera(seed, mirrored, lens,
                                                         mount_z=0.4 if two_heights else None)
    z = None
    if two_heights:
        cam = Camera("LENSMODEL_PINHOLE", np.array([580.0, 580.0, 325.0, 236.0]), cam.image_size,
                     mirrored, cam.mount, (0.0, 0.0), None)
    xyt = jittered_grid(rng, 4, 4, 1.2, jitter=0.15, origin=(-1.8, -1.8))
    if two_heights:
        z = np.where(np.arange(len(xyt)) % 2 == 0, 2.9, 3.5)
    elif camera is not None and camera.mount.z is not None:
        z = np.full(len(xyt), camera.mount.z + camera.h_m)
    truth = calibration_bay((0.0, 0.0), fps=FPS) if path == "bay" else straight_line_drive()
    odo = simulate_odometry(truth, rng, OdometryNoise(), scale_error=ODO_SCALE_ERROR)
    det = simulate_detections(cam, truth, xyt, rng, map_z=z, sigma_px=SIGMA_PX,
                              sigma_theta=SIGMA_THETA)
    t = np.arange(len(truth)) / FPS
    drive = Drive(Path("simulated"), t, [Path("none")] * len(t), np.c_[t, odo])
    return SimulatedBay(cam, Map.from_arrays(xyt, z=z), drive,
                        Detections(t[det.frame], det.uv, det.theta), truth,
                        1.0 / (1.0 + ODO_SCALE_ERROR))


def errors(cal, sim: SimulatedBay) -> dict:
    """name -> (estimate - truth, reported sigma) for every estimated parameter with a truth."""
    c, t = cal.camera, sim.camera
    out = {"k_px_per_m": (cal.k_px_per_m - t.focal_px / _ref_depth(cal, sim),
                          cal.sigmas.get("k_px_per_m"))}
    for name, est, true in (("mount.x", c.mount.x, t.mount.x), ("mount.y", c.mount.y, t.mount.y),
                            ("mount.theta", wrap_pi(c.mount.theta - t.mount.theta) + t.mount.theta,
                             t.mount.theta),
                            ("tilt.roll", c.tilt[0], t.tilt[0]), ("tilt.pitch", c.tilt[1], t.tilt[1]),
                            ("odometry_scale", cal.odometry_scale, sim.true_odometry_scale),
                            ("f_px", cal.f_px, t.focal_px),
                            ("cx", c.intrinsics[2], t.intrinsics[2]),
                            ("cy", c.intrinsics[3], t.intrinsics[3]),
                            ("mount.z", c.mount.z, t.mount.z)):
        if name in cal.estimated and est is not None and true is not None:
            out[name] = (float(est - true), cal.sigmas[name])
    if "h_m" in cal.estimated and cal.h_m is not None:
        out["h_m"] = (cal.h_m - t.h_m, cal.sigmas["h_m"])
    return out


def _ref_depth(cal, sim):
    t = sim.camera
    if t.h_m is not None:
        return t.h_m
    return cal.h_m + (cal.camera.mount.z - t.mount.z)  # the same reference ceiling, true depth
