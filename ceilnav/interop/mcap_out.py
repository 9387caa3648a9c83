"""ceilnav's results as an MCAP file of ROS 2 messages, which Foxglove (and ``ros2 bag``) open.

``write_results_mcap`` writes, each with its ROS 2 message definition embedded as the channel's
schema (encoding ``ros2msg``: the type's ``.msg`` text and, after ``====...`` / ``MSG: pkg/Name``
separators, every type it uses, generated from rosbags' ROS 2 Jazzy type store), messages
serialized to CDR by rosbags, profile ``ros2`` (topic, type, frame_id, when)::

    /ceilnav/map         visualization_msgs/msg/MarkerArray            map        once, first t
    /ceilnav/pose        geometry_msgs/msg/PoseWithCovarianceStamped   map        posed frames
    /tf                  tf2_msgs/msg/TFMessage (map -> base_link)     map        posed frames
    /ceilnav/detections  visualization_msgs/msg/MarkerArray            base_link  every frame
    /ceilnav/status      diagnostic_msgs/msg/DiagnosticArray           (none)     every frame

Stamps and MCAP log times are the frame's time ``t`` (poses.csv, frames.csv), to the
nanosecond (``ceilnav.interop.ros_messages.stamp``). A posed frame is one whose status is ``ok``
or ``ambiguous``: its pose is poses.csv's x, y, theta with the covariance laid out as in
``ros_messages.ros_covariance``. Everything is drawn in the floor plane (z = 0), as a plan seen
from above:

- the map: per cross a LINE_LIST (namespace ``crosses``, two arms of ``arm_length_m`` at theta
  and theta + pi/2), its 1-sigma (x, y) ellipse as a LINE_STRIP (``ellipses``, crosses with a
  covariance only) and its id as text (``ids``), marker id = the cross's index in the map;
- a frame's detections: one LINE_LIST (``detections``, id 0) of every detected cross in the
  robot frame ``base_link``, at the centre and arm angle that ``Camera.unproject`` gives at the
  calibration's ceiling depth ``h_m``; a frame without detections DELETEs it;
- the status: one ``DiagnosticStatus`` named ``ceilnav/localizer``, level OK / WARN / ERROR for
  ok / ambiguous / lost, message the status, values the pose and its sigmas.

The file is built in memory and written atomically (``atomic_write_bytes``); an existing file
is replaced only with ``force=True``.

Example:
    >>> import tempfile, pathlib
    >>> from ceilnav.formats import Map
    >>> p = pathlib.Path(tempfile.mkdtemp()) / "map.mcap"
    >>> write_results_mcap(p, Map.from_arrays([[1.0, 2.0, 0.3]])).counts
    {'/ceilnav/map': 1}
"""

from __future__ import annotations

import io
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from ceilnav.errors import CeilnavError, FormatError
from ceilnav.formats.atomic import atomic_write_bytes, check_writable
from ceilnav.interop import ros_messages as rm

MAP_FRAME = "map"
ROBOT_FRAME = "base_link"
TOPIC_MAP = "/ceilnav/map"
TOPIC_POSE = "/ceilnav/pose"
TOPIC_TF = "/tf"
TOPIC_DETECTIONS = "/ceilnav/detections"
TOPIC_STATUS = "/ceilnav/status"
TYPES = {TOPIC_MAP: "visualization_msgs/msg/MarkerArray",
         TOPIC_POSE: "geometry_msgs/msg/PoseWithCovarianceStamped",
         TOPIC_TF: "tf2_msgs/msg/TFMessage",
         TOPIC_DETECTIONS: "visualization_msgs/msg/MarkerArray",
         TOPIC_STATUS: "diagnostic_msgs/msg/DiagnosticArray"}
LEVELS = {"ok": rm.OK, "ambiguous": rm.WARN, "lost": rm.ERROR}


@lru_cache(maxsize=None)
def ros2msg_text(typename: str) -> str:
    """The concatenated ROS 2 ``.msg`` definition of a type and every type it uses.

    Generated from rosbags' ROS 2 Jazzy store; the wire layout of the types written here is
    the same in Humble, Iron and Jazzy (tests/test_interop_mcap.py compares them).
    """
    text, _ = _typestore().generate_msgdef(typename, ros_version=2)
    return text


@dataclass
class McapSummary:
    """What was written: messages per topic."""

    path: object
    counts: dict = field(default_factory=dict)

    def describe(self) -> str:
        return ", ".join(f"{n} {topic}" for topic, n in self.counts.items())


def write_results_mcap(path, lmap=None, poses=None, detections=None, camera=None, *,
                       force: bool = False, arm_length_m: float = 0.2) -> McapSummary:
    """Write a map (Map), poses (Poses) and detections (Detections) as an MCAP file.

    Any of them may be None. Detections need the camera (ceilnav.model.camera.Camera: pixels
    to the robot frame); their frames are the poses' times, or without poses the detections'
    own distinct times. arm_length_m: tip-to-tip length of a drawn cross (m).
    """
    check_writable(path, force)
    if detections is not None and camera is None:
        raise CeilnavError(f"{path}: drawing detections needs the calibration (pixels to the "
                           "robot frame)")
    frame_t = (np.asarray(poses.t, float) if poses is not None else
               np.unique(detections.t) if detections is not None else np.zeros(0))
    check_mcap_times(frame_t, path)
    t0 = float(frame_t[0]) if len(frame_t) else 0.0
    buf = io.BytesIO()
    out = _Out(buf)
    if lmap is not None:
        out.write(TOPIC_MAP, t0, map_markers(lmap, t0, arm_length_m))
    rows = detections.group_by_frame(frame_t) if detections is not None else None
    if detections is not None:
        centres, phi = detections_in_robot_frame(camera, detections)
    for i, t in enumerate(frame_t):
        t = float(t)
        if poses is not None and poses.status[i] != "lost":
            xyt = poses.xyt[i]
            out.write(TOPIC_TF, t, {"transforms": [
                rm.transform_stamped(t, xyt, MAP_FRAME, ROBOT_FRAME)]})
            out.write(TOPIC_POSE, t,
                      rm.pose_with_covariance_stamped(t, xyt, poses.cov[i], MAP_FRAME))
        if rows is not None:
            r = rows[i]
            pts = rm.cross_segments(centres[r], phi[r], arm_length_m)
            m = rm.marker(t, ROBOT_FRAME, "detections", 0, rm.LINE_LIST, pts, color=rm.GREEN,
                          action=rm.ADD if len(r) else rm.DELETE)
            out.write(TOPIC_DETECTIONS, t, {"markers": [m]})
        if poses is not None:
            out.write(TOPIC_STATUS, t, status_message(
                t, poses.status[i], poses.xyt[i], poses.cov[i],
                None if rows is None else len(rows[i])))
    out.finish()
    atomic_write_bytes(path, buf.getvalue(), force=force)
    return McapSummary(path, out.counts)


def detections_in_robot_frame(camera, detections) -> tuple[np.ndarray, np.ndarray]:
    """(K, 2) robot-frame centres at the ceiling depth h_m and (K,) arm angles (rad) of
    detections: ``Camera.unproject`` then ``ceiling_points``."""
    if len(detections) == 0:
        return np.zeros((0, 2)), np.zeros(0)
    rays = camera.unproject(detections.uv, detections.theta)
    return camera.ceiling_points(rays), rays.phi


def check_mcap_times(t, source, key: str = "t") -> None:
    """A FormatError naming ``source`` when a time (s) is before 0: MCAP log times are
    unsigned nanoseconds. Commands call it on their input before the work."""
    t = np.asarray(t, float).reshape(-1)
    if len(t) and np.min(t) < 0:
        raise FormatError(source, key, "times from 0 s on for an MCAP file (its log times are "
                          "unsigned nanoseconds)", f"{float(np.min(t))!r}")


def map_markers(lmap, t: float, arm_length_m: float = 0.2) -> dict:
    """The ``visualization_msgs/MarkerArray`` of a map: crosses, 1-sigma ellipses, ids."""
    xyt = np.asarray(lmap.xyt, float)
    segs = rm.cross_segments(xyt[:, :2], xyt[:, 2], arm_length_m).reshape(-1, 4, 3)
    markers = []
    for j, lid in enumerate(lmap.ids):
        markers.append(rm.marker(t, MAP_FRAME, "crosses", j, rm.LINE_LIST, segs[j]))
        ring = rm.ellipse_points(xyt[j, :2], lmap.cov[j][:2, :2])
        if ring is not None:
            markers.append(rm.marker(t, MAP_FRAME, "ellipses", j, rm.LINE_STRIP, ring,
                                     width=0.001, color=rm.BLUE))
        off = 0.3 * arm_length_m
        markers.append(rm.marker(t, MAP_FRAME, "ids", j, rm.TEXT_VIEW_FACING, text=lid,
                                 position=(xyt[j, 0] + off, xyt[j, 1] + off, 0.0),
                                 color=rm.WHITE, text_height=0.25 * arm_length_m))
    return {"markers": markers}


def status_message(t: float, status: str, xyt, cov3, n_detections: int | None) -> dict:
    """The ``diagnostic_msgs/DiagnosticArray`` of one frame's localizer status."""
    values = {"status": status}
    if status != "lost":
        values.update(x=repr(float(xyt[0])), y=repr(float(xyt[1])), theta=repr(float(xyt[2])))
        c = np.asarray(cov3, float)
        if np.all(np.isfinite(c)):
            values.update(sigma_x_m=repr(float(np.sqrt(c[0, 0]))),
                          sigma_y_m=repr(float(np.sqrt(c[1, 1]))),
                          sigma_theta_rad=repr(float(np.sqrt(c[2, 2]))))
    if n_detections is not None:
        values["detections"] = str(n_detections)
    return rm.diagnostic_array(t, LEVELS[status], "ceilnav/localizer", status, values)


class _Out:
    """An MCAP writer (profile ros2) that registers each topic's schema and channel on first
    use, serializes messages to CDR with rosbags' generated serializers, and counts."""

    def __init__(self, stream):
        from mcap.writer import CompressionType, Writer

        self.writer = Writer(stream, compression=CompressionType.LZ4)
        self.writer.start(profile="ros2", library=_generator())
        self.writer.add_metadata("ceilnav", {"map_frame": MAP_FRAME, "robot_frame": ROBOT_FRAME})
        self.store = _typestore()
        self.channels: dict[str, int] = {}
        self.counts: dict[str, int] = {}

    def write(self, topic: str, t: float, message: dict) -> None:
        typename = TYPES[topic]
        if topic not in self.channels:
            schema = self.writer.register_schema(typename, "ros2msg",
                                                 ros2msg_text(typename).encode())
            self.channels[topic] = self.writer.register_channel(topic, "cdr", schema)
        data = self.store.serialize_cdr(_to_message(self.store, typename, message), typename)
        ns = rm.stamp_ns(t)
        self.writer.add_message(self.channels[topic], log_time=ns, data=bytes(data),
                                publish_time=ns, sequence=self.counts.get(topic, 0))
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def finish(self) -> None:
        self.writer.finish()


def _to_message(store, typename: str, value):
    """A rosbags message object of ``typename`` from a dict of its fields (recursively;
    primitive arrays become numpy arrays of the field's type, as rosbags serializes them)."""
    cls, plan = _plan(store, typename)
    kwargs = {}
    for name, how, sub in plan:
        v = value[name]
        if how == _AS_IS:
            kwargs[name] = v
        elif how == _MESSAGE:
            kwargs[name] = _to_message(store, sub, v)
        elif how == _MESSAGES:
            kwargs[name] = [_to_message(store, sub, e) for e in v]
        elif how == _STRINGS:
            kwargs[name] = list(v)
        else:  # _NUMBERS
            kwargs[name] = np.asarray(bytearray(v) if isinstance(v, bytes) else v, dtype=sub)
    return cls(**kwargs)


_AS_IS, _MESSAGE, _MESSAGES, _STRINGS, _NUMBERS = range(5)


@lru_cache(maxsize=None)
def _plan(store, typename: str):
    """(class, [(field, how, message type or numpy dtype)]) of a type, from its field defs."""
    plan = []
    for name, (kind, desc) in store.fielddefs[typename][1]:
        if kind.name == "NAME":
            plan.append((name, _MESSAGE, desc))
        elif kind.name == "BASE":
            plan.append((name, _AS_IS, None))
        else:  # ARRAY or SEQUENCE of (kind, desc)
            (ekind, edesc), _ = desc
            if ekind.name == "NAME":
                plan.append((name, _MESSAGES, edesc))
            elif edesc[0] == "string":
                plan.append((name, _STRINGS, None))
            else:
                plan.append((name, _NUMBERS, _NUMPY[edesc[0]]))
    return store.types[typename], plan


_NUMPY = {"bool": np.bool_, "byte": np.uint8, "char": np.uint8, "uint8": np.uint8,
          "int8": np.int8, "int16": np.int16, "uint16": np.uint16, "int32": np.int32,
          "uint32": np.uint32, "int64": np.int64, "uint64": np.uint64, "float32": np.float32,
          "float64": np.float64}


@lru_cache(maxsize=1)
def _typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def _generator() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return f"ceilnav {version('ceilnav')}"
    except PackageNotFoundError:
        return "ceilnav"
