"""The lens from a recording's ``sensor_msgs/CameraInfo`` topic (``calib ceiling --intrinsics``).

The first message of the topic is read into the camera_info document of
``ceilnav.interop.ros_camera_info`` (``K``, ``D``, ``R``, ``P``, the size and the distortion
model; ROS 1 spells the matrices ``K D R P``, ROS 2 ``k d r p``) and validated by the same
``parse_camera_info``, so a topic and a camera_info YAML give the same lens bit for bit. Errors
name the recording and the topic.

Example:
    >>> # info = read_camera_info_topic("run.mcap")            # the only CameraInfo topic
    >>> # info.lensmodel, info.intrinsics, info.image_size
"""

from __future__ import annotations

from pathlib import Path

from ceilnav.errors import FormatError
from ceilnav.formats.recording import (CAMERA_INFO, _messages, _reader, choose_topic,
                                       describe_topics, topic_table)
from ceilnav.interop.ros_camera_info import CameraInfo, parse_camera_info


def _field(msg, name: str):
    """A CameraInfo matrix by its ROS 2 (lower-case) or ROS 1 (upper-case) name."""
    return getattr(msg, name) if hasattr(msg, name) else getattr(msg, name.upper())


def camera_info_document(msg) -> dict:
    """The camera_info YAML document of a CameraInfo message."""
    d = [float(v) for v in _field(msg, "d")]
    return {
        "image_width": int(msg.width), "image_height": int(msg.height),
        "camera_name": "recording",
        "camera_matrix": {"rows": 3, "cols": 3, "data": [float(v) for v in _field(msg, "k")]},
        "distortion_model": str(msg.distortion_model) or "plumb_bob",
        "distortion_coefficients": {"rows": 1, "cols": len(d), "data": d},
        "rectification_matrix": {"rows": 3, "cols": 3,
                                 "data": [float(v) for v in _field(msg, "r")]},
        "projection_matrix": {"rows": 3, "cols": 4, "data": [float(v) for v in _field(msg, "p")]},
    }


def read_camera_info_topic(path, topic: str | None = None) -> CameraInfo:
    """The lens of the first message on ``topic`` (default: the only CameraInfo topic)."""
    path = Path(path)
    reader = _reader(path)
    topics = topic_table(reader)
    name = choose_topic(path, topics, (CAMERA_INFO,), topic, "camera info", "--intrinsics TOPIC")
    if name is None:
        raise FormatError(path, None, f"a {CAMERA_INFO} topic for the intrinsics",
                          describe_topics(topics))
    conns = [c for c in reader.connections if c.topic == name]
    for _, _, msg in _messages(path, reader, conns, name):
        return parse_camera_info(camera_info_document(msg), f"{path}: {name}")
    raise FormatError(path, name, "at least one CameraInfo message", "none")
