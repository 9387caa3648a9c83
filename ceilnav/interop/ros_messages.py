"""ceilnav's results as ROS 2 messages (plain dicts, field names as in the ``.msg`` files).

The builders here make the messages that ``ceilnav.interop.mcap_out`` writes; they know the ROS
conventions and nothing about files:

- a time ``t`` (s, float) is ``builtin_interfaces/Time {sec, nanosec}`` with
  ``sec = floor(t)`` and ``nanosec = round((t - sec) 1e9)``, so ``sec + 1e-9 nanosec`` is ``t``
  to the nanosecond;
- a heading ``theta`` about z is the unit quaternion (Hamilton, ``w`` last)
  ``(x, y, z, w) = (0, 0, sin(theta/2), cos(theta/2))``;
- a planar covariance ``C`` (3, 3) of ``(x, y, theta)`` becomes the 6x6 row-major
  ``geometry_msgs/PoseWithCovariance.covariance`` over ``(x, y, z, rot x, rot y, rot z)``::

      cov6[6 i + j] = C[a, b]   for (i, a), (j, b) in {(0, 0), (1, 1), (5, 2)}
      cov6[14] = cov6[21] = cov6[28] = UNMEASURED_VARIANCE   (z, rot x, rot y: not measured)
      every other entry 0

  and an unknown ``C`` (NaN) is 36 zeros, the "covariance unknown" of ROS's sensor messages.

Example:
    >>> stamp(12.25)
    {'sec': 12, 'nanosec': 250000000}
    >>> [round(v, 6) for v in yaw_quaternion(np.pi / 2).values()]
    [0.0, 0.0, 0.707107, 0.707107]
    >>> c = ros_covariance(np.diag([1e-4, 4e-4, 9e-6]))
    >>> c[0], c[7], c[35], c[14]
    (0.0001, 0.0004, 9e-06, 1000000.0)
"""

from __future__ import annotations

import math

import numpy as np

UNMEASURED_VARIANCE = 1e6  # m^2, rad^2: z, roll, pitch, which a planar localizer does not measure
PLANAR_IN_6D = (0, 1, 5)  # indices of x, y, yaw in (x, y, z, rot x, rot y, rot z)

# visualization_msgs/Marker constants
LINE_STRIP, LINE_LIST, TEXT_VIEW_FACING = 4, 5, 9
ADD, DELETE = 0, 2
# diagnostic_msgs/DiagnosticStatus levels
OK, WARN, ERROR = 0, 1, 2

ORANGE = (1.0, 0.55, 0.0, 1.0)
BLUE = (0.2, 0.6, 1.0, 1.0)
WHITE = (1.0, 1.0, 1.0, 1.0)
GREEN = (0.2, 0.9, 0.3, 1.0)


def stamp(t: float) -> dict:
    """``builtin_interfaces/Time`` of a time in seconds (see the module docstring)."""
    sec = math.floor(float(t))
    nanosec = round((float(t) - sec) * 1e9)
    if nanosec >= 1_000_000_000:
        sec, nanosec = sec + 1, nanosec - 1_000_000_000
    return {"sec": int(sec), "nanosec": int(nanosec)}


def stamp_ns(t: float) -> int:
    """The same time as integer nanoseconds (an MCAP log time)."""
    s = stamp(t)
    return s["sec"] * 1_000_000_000 + s["nanosec"]


def header(t: float, frame_id: str) -> dict:
    """``std_msgs/Header``."""
    return {"stamp": stamp(t), "frame_id": frame_id}


def yaw_quaternion(theta: float) -> dict:
    """``geometry_msgs/Quaternion`` of a rotation by theta (rad) about z."""
    h = 0.5 * float(theta)
    return {"x": 0.0, "y": 0.0, "z": math.sin(h), "w": math.cos(h)}


def point(x: float, y: float, z: float = 0.0) -> dict:
    """``geometry_msgs/Point``."""
    return {"x": float(x), "y": float(y), "z": float(z)}


def ros_covariance(cov3) -> list[float]:
    """The 36 row-major entries of the 6x6 pose covariance of a planar (3, 3) covariance."""
    c = np.asarray(cov3, float).reshape(3, 3)
    out = np.zeros((6, 6))
    if not np.all(np.isfinite(c)):
        return out.reshape(-1).tolist()
    out[np.ix_(PLANAR_IN_6D, PLANAR_IN_6D)] = c
    for i in (2, 3, 4):
        out[i, i] = UNMEASURED_VARIANCE
    return out.reshape(-1).tolist()


def planar_pose(xyt) -> dict:
    """``geometry_msgs/Pose`` of (x, y, theta) on the floor (z = 0)."""
    x, y, th = (float(v) for v in xyt)
    return {"position": point(x, y), "orientation": yaw_quaternion(th)}


def pose_with_covariance_stamped(t: float, xyt, cov3, frame_id: str) -> dict:
    """``geometry_msgs/PoseWithCovarianceStamped`` of a robot pose (3,) and its covariance."""
    return {"header": header(t, frame_id),
            "pose": {"pose": planar_pose(xyt), "covariance": ros_covariance(cov3)}}


def transform_stamped(t: float, xyt, frame_id: str, child_frame_id: str) -> dict:
    """``geometry_msgs/TransformStamped``: the pose (x, y, theta) of child in frame_id."""
    x, y, th = (float(v) for v in xyt)
    return {"header": header(t, frame_id), "child_frame_id": child_frame_id,
            "transform": {"translation": {"x": x, "y": y, "z": 0.0},
                          "rotation": yaw_quaternion(th)}}


def cross_segments(xy, phi, arm_length_m: float) -> np.ndarray:
    """(4 N, 3) LINE_LIST points of N crosses: per cross the two arms through its centre.

    xy (N, 2) centres, phi (N,) direction of one arm (rad); each arm is ``arm_length_m`` tip to
    tip, the second at phi + pi/2; z = 0.
    """
    xy = np.asarray(xy, float).reshape(-1, 2)
    phi = np.asarray(phi, float).reshape(-1)
    half = 0.5 * arm_length_m
    out = np.zeros((len(xy), 4, 3))
    for k, a in enumerate((phi, phi + 0.5 * np.pi)):
        d = half * np.stack([np.cos(a), np.sin(a)], -1)  # (N, 2)
        out[:, 2 * k, :2] = xy - d
        out[:, 2 * k + 1, :2] = xy + d
    return out.reshape(-1, 3)


def ellipse_points(xy, cov2, n: int = 48) -> np.ndarray | None:
    """(n + 1, 3) closed LINE_STRIP of the 1-sigma ellipse of a (2, 2) covariance around xy:
    ``xy + V sqrt(L) [cos a, sin a]`` with ``cov2 = V L V^T``; None when cov2 is unknown."""
    c = np.asarray(cov2, float).reshape(2, 2)
    if not np.all(np.isfinite(c)):
        return None
    lam, V = np.linalg.eigh(0.5 * (c + c.T))
    a = np.linspace(0.0, 2 * np.pi, n + 1)
    a[-1] = 0.0  # closed exactly
    pts = np.asarray(xy, float)[None] + (np.stack([np.cos(a), np.sin(a)], -1)
                                         * np.sqrt(np.maximum(lam, 0.0))) @ V.T
    return np.c_[pts, np.zeros(len(pts))]


def marker(t: float, frame_id: str, ns: str, mid: int, mtype: int, points=(), *,
           width: float = 0.01, color=ORANGE, text: str = "", position=(0.0, 0.0, 0.0),
           text_height: float = 0.05, action: int = ADD) -> dict:
    """``visualization_msgs/Marker`` (Humble to Jazzy layout): lines or a text label.

    For LINE_LIST / LINE_STRIP ``scale.x`` is the line width (m); for TEXT_VIEW_FACING
    ``scale.z`` is the text height. Lifetime 0: the marker stays until replaced or deleted.
    """
    r, g, b, a = (float(v) for v in color)
    scale = ({"x": 0.0, "y": 0.0, "z": float(text_height)} if mtype == TEXT_VIEW_FACING
             else {"x": float(width), "y": 0.0, "z": 0.0})
    return {
        "header": header(t, frame_id), "ns": ns, "id": int(mid), "type": int(mtype),
        "action": int(action),
        "pose": {"position": point(*position), "orientation": yaw_quaternion(0.0)},
        "scale": scale, "color": {"r": r, "g": g, "b": b, "a": a},
        "lifetime": {"sec": 0, "nanosec": 0}, "frame_locked": False,
        "points": [point(*p) for p in np.asarray(points, float).reshape(-1, 3)],
        "colors": [], "texture_resource": "",
        "texture": {"header": header(0.0, ""), "format": "", "data": b""},
        "uv_coordinates": [], "text": text, "mesh_resource": "",
        "mesh_file": {"filename": "", "data": b""}, "mesh_use_embedded_materials": False,
    }


def diagnostic_array(t: float, level: int, name: str, message: str, values: dict) -> dict:
    """``diagnostic_msgs/DiagnosticArray`` with one status; values as strings."""
    return {"header": header(t, ""),
            "status": [{"level": int(level), "name": name, "message": message,
                        "hardware_id": "", "values": [{"key": str(k), "value": str(v)}
                                                      for k, v in values.items()]}]}
