"""Input that is off: a simulated drive whose detections or calibration disagree with the map.

For the tests and the benchmark of the localizer's honesty (ceilnav.localize.consistency): the
``relocalization`` scenario's drive (a robot kidnapped part way) simulated at the detection
level, then one fault:

- ``clean``: nothing wrong (the reference);
- ``one-arm``: the angles of another detector's convention (``Camera.project_one_arm``),
  read as if symmetric;
- ``angle-bias``: every angle ``angle_bias`` (rad) off;
- ``scale``: the calibration's focal lengths ``1 + scale`` times the truth (the pixel scale);
- ``mount-yaw``: the calibration's mount yaw ``mount_yaw`` (rad) off;
- ``mirrored``: the calibration mirrored where the camera is not;
- ``other-building``: the detections of another building (another seed's crosses) on the same
  drive.

Example:
    >>> case = faulty_drive("angle-bias", seed=0)
    >>> case.calib_camera is case.true_camera, len(case.truth) == len(case.t)
    (True, True)
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ceilnav.model.angles import quarter_diff, wrap_quarter
from ceilnav.model.camera import Camera, Mount
from ceilnav.sim.detections import SimulatedDetections, simulate_detections
from ceilnav.sim.scenarios import build_scenario

FAULTS = ("clean", "one-arm", "angle-bias", "scale", "mount-yaw", "mirrored", "other-building")
SIGMA_PX, SIGMA_THETA = 0.15, np.radians(0.3)


@dataclass
class FaultyDrive:
    """A drive with truth, the map, the detections and the calibration the localizer is given."""

    fault: str
    t: np.ndarray  # (N,) s
    truth: np.ndarray  # (N, 3) true robot poses
    odometry: np.ndarray  # (N, 3)
    map_xyt: np.ndarray  # (M, 3) the map the localizer is given
    map_z: np.ndarray  # (M,)
    detections: SimulatedDetections
    true_camera: Camera
    calib_camera: Camera  # what the localizer believes
    kidnap_frame: int | None

    def localize(self):
        """(outputs (N,), localizer): the runtime localizer over the drive, frame by frame, told
        the drive's noise (SIGMA_PX, SIGMA_THETA) and the given map and calibration only."""
        from ceilnav.localize.localizer import Localizer, LocalizerConfig

        cfg = LocalizerConfig(sigma_px=SIGMA_PX, sigma_theta=SIGMA_THETA)
        loc = Localizer(self.map_xyt, self.calib_camera, self.map_z, config=cfg)
        det = self.detections
        outs = [loc.step(t, self.odometry[i], det.uv[det.rows_of(i)], det.theta[det.rows_of(i)])
                for i, t in enumerate(self.t)]
        return outs, loc


def faulty_drive(fault: str, seed: int = 0, angle_bias: float = np.radians(2.0),
                 scale: float = 0.02, mount_yaw: float = np.radians(3.0)) -> FaultyDrive:
    """The relocalization drive with one fault (module docstring), deterministic from the seed."""
    if fault not in FAULTS:
        raise ValueError(f"unknown fault {fault!r}: one of {', '.join(FAULTS)}")
    scn = build_scenario("relocalization", seed=seed)
    cam = scn.camera
    xyt, z = scn.scene.crosses, scn.scene.z
    seen_xyt, seen_z = xyt, z
    if fault == "other-building":
        other = build_scenario("relocalization", seed=seed + 1000)
        seen_xyt, seen_z = other.scene.crosses, other.scene.z
    rng = np.random.default_rng([seed, 14])
    det = simulate_detections(cam, scn.truth, seen_xyt, rng, map_z=seen_z, sigma_px=SIGMA_PX,
                              sigma_theta=SIGMA_THETA, false_rate=0.05)
    theta = det.theta
    real = det.landmark >= 0
    if fault == "one-arm":
        lm = det.landmark[real]
        _, one = cam.project_one_arm(scn.truth[det.frame[real]], seen_xyt[lm],
                                     cam.depth_of(seen_z[lm]))
        theta = theta.copy()
        noise = quarter_diff(det.theta[real], _symmetric(cam, scn, det, seen_xyt, seen_z))
        theta[real] = wrap_quarter(one + noise)
    elif fault == "angle-bias":
        theta = wrap_quarter(theta + angle_bias)
    det = SimulatedDetections(det.frame, det.uv, theta, det.landmark)
    calib = cam
    if fault == "scale":
        intr = cam.intrinsics.copy()
        intr[:2] *= 1.0 + scale
        calib = replace(cam, intrinsics=intr)
    elif fault == "mount-yaw":
        m = cam.mount
        calib = replace(cam, mount=Mount(m.x, m.y, m.theta + mount_yaw, m.z))
    elif fault == "mirrored":
        calib = replace(cam, mirrored=not cam.mirrored)
    return FaultyDrive(fault, scn.t, scn.truth, scn.odometry, xyt, z, det, cam, calib,
                       scn.kidnap_frame)


def _symmetric(cam, scn, det, xyt, z):
    """The noise-free symmetric angles of the real detections (to keep their noise)."""
    real = det.landmark >= 0
    lm = det.landmark[real]
    _, th = cam.project(scn.truth[det.frame[real]], xyt[lm], cam.depth_of(z[lm]))
    return th
