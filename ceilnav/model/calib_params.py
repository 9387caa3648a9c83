"""Calibration parameters (calib ceiling, survey --refine-calib): names, scales, the Camera.

A parameter set is a dict ``name -> value`` over these names (units as in calib.yaml):

    f_px            mean focal length, px (fx and fy keep their ratio)
    cx, cy          principal point, px
    h_m             optical centre to reference ceiling, m (crosses without a height)
    mount.z         optical centre above the floor, m (crosses with a height ``z``)
    mount.x, .y     optical centre in the robot frame, m
    mount.theta     direction of image +u in the robot frame, rad
    tilt.roll/pitch camera tilt, rad: R_robot_cam = Rz(theta) Rx(roll) Ry(pitch) [M]
    odometry_scale  true distance = odometry_scale * odometry distance

``SCALE`` is the uncertainty beyond which a parameter counts as not determined by the data
(ceilnav/estimation/observability.py): a standard deviation larger than it means the data do not pin it down.
``FIX_ORDER`` is the order in which undetermined parameters are fixed at their defaults: the
principal point before the mount (with one ceiling height they trade off exactly), f before h.

Example:
    >>> from ceilnav.model.camera import Camera
    >>> base = Camera.pinhole(600.0, 320.0, 240.0, (640, 480), h_m=1.0)
    >>> cam = camera_from_params(base, False, {"h_m": 2.5, "mount.theta": 0.3})
    >>> round(cam.k_px_per_m, 6), cam.mount.theta
    (240.0, 0.3)
"""

from __future__ import annotations

import numpy as np

from ceilnav.model.camera import Camera, Mount

NAMES = ("f_px", "cx", "cy", "h_m", "mount.z", "mount.x", "mount.y", "mount.theta",
         "tilt.roll", "tilt.pitch", "odometry_scale")
CAMERA_NAMES = NAMES[:-1]
SCALE = {"f_px": 0.01, "h_m": 0.01,  # relative: 1 %
         "cx": 5.0, "cy": 5.0, "mount.z": 0.05, "mount.x": 0.02, "mount.y": 0.02,
         "mount.theta": np.radians(1.0), "tilt.roll": np.radians(0.5),
         "tilt.pitch": np.radians(0.5), "odometry_scale": 0.01}
RELATIVE = ("f_px", "h_m")
FIX_ORDER = ("cx", "cy", "f_px", "tilt.roll", "tilt.pitch", "mount.z", "h_m", "mount.x",
             "mount.y", "mount.theta", "odometry_scale")
# finite-difference steps (central differences)
STEP = {"f_px": 1e-6, "h_m": 1e-6, "cx": 1e-3, "cy": 1e-3, "mount.z": 1e-6, "mount.x": 1e-6,
        "mount.y": 1e-6, "mount.theta": 1e-7, "tilt.roll": 1e-7, "tilt.pitch": 1e-7}


def scale_of(name: str, value: float) -> float:
    """The 'determined' threshold of a parameter, in its own units."""
    return SCALE[name] * (abs(value) if name in RELATIVE else 1.0)


def step_of(name: str, value: float) -> float:
    return STEP[name] * (abs(value) if name in RELATIVE else 1.0)


def params_from_camera(cam: Camera) -> dict:
    """Every camera parameter of ``cam`` (mount.z and h_m may be None)."""
    return {"f_px": cam.focal_px, "cx": float(cam.intrinsics[2]), "cy": float(cam.intrinsics[3]),
            "h_m": cam.h_m, "mount.z": cam.mount.z, "mount.x": cam.mount.x,
            "mount.y": cam.mount.y, "mount.theta": cam.mount.theta, "tilt.roll": cam.tilt[0],
            "tilt.pitch": cam.tilt[1]}


def camera_from_params(base: Camera, mirrored: bool, p: dict) -> Camera:
    """``base`` (lens, image size) with the parameters in ``p`` replaced; others from base."""
    intr = base.intrinsics.copy()
    if "f_px" in p:
        s = p["f_px"] / base.focal_px
        intr[0], intr[1] = intr[0] * s, intr[1] * s
    if "cx" in p:
        intr[2] = p["cx"]
    if "cy" in p:
        intr[3] = p["cy"]
    m = base.mount
    mount = Mount(p.get("mount.x", m.x), p.get("mount.y", m.y), p.get("mount.theta", m.theta),
                  p.get("mount.z", m.z))
    tilt = (p.get("tilt.roll", base.tilt[0]), p.get("tilt.pitch", base.tilt[1]))
    return Camera(base.lensmodel, intr, base.image_size, bool(mirrored), mount, tilt,
                  p.get("h_m", base.h_m))


def wrap_mount_theta(p: dict) -> dict:
    if "mount.theta" in p:
        p = dict(p)
        p["mount.theta"] = float((p["mount.theta"] + np.pi) % (2 * np.pi) - np.pi)
    return p
