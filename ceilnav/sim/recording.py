"""A drive folder written as a robot recording, with rosbags' own writers (tests, benchmarks).

``write_recording(drive, out, storage, images)`` writes the drive's frames and odometry as a
recording a robot would have made:

- storage ``"ros1"``: a ROS 1 ``.bag`` (``rosbags.rosbag1.Writer``, ROS 1 message types);
  ``"sqlite3"`` / ``"mcap"``: a ROS 2 bag folder with that storage
  (``rosbags.rosbag2.Writer``, version 9, Humble message types).
- images ``"compressed"``: ``sensor_msgs/CompressedImage`` holding the drive's image files'
  bytes unchanged (PNG or JPEG); ``"mono8"``, ``"bgr8"``, ``"rgb8"``, ``"mono16"``,
  ``"bayer_rggb8"``...: ``sensor_msgs/Image`` of the decoded grey frame in that encoding (grey
  replicated to the colour channels; mono16 as ``v * 257``; bayer as the mosaic of grey), on
  ``/camera/image_raw`` (``/camera/image_raw/compressed`` when compressed).
- odometry ``"odom"``: ``nav_msgs/Odometry`` on ``/odom``; ``"tf"``: the transform
  ``odom -> base_link`` on ``/tf``; ``None``: none.
- ``stamp0_ns`` is added to every time (epoch stamps); receive times are the stamps plus
  ``latency_ns``. ``extra_topics`` adds clutter: ``/imu`` (sensor_msgs/Imu, 20 Hz) and a
  second camera, ``/rear_camera/image_raw/compressed`` (5 frames); ``camera_info`` (a Camera)
  adds its ``sensor_msgs/CameraInfo`` on ``/camera/camera_info``.

Example:
    >>> # write_recording(read_drive("drive"), "run", "mcap", "compressed")   # run/metadata.yaml
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

IMAGE_TOPIC = "/camera/image_raw"
INFO_TOPIC = "/camera/camera_info"


def cv2_png(img) -> bytes:
    import cv2

    return cv2.imencode(".png", img)[1].tobytes()


def _grey_as(encoding: str, grey: np.ndarray) -> tuple[bytes, int, int]:
    """(data, step, is_bigendian) of a grey (H, W) uint8 frame in a raw encoding."""
    h, w = grey.shape
    if encoding in ("mono8", "8UC1"):
        return grey.tobytes(), w, 0
    if encoding in ("mono16", "16UC1"):
        return (grey.astype("<u2") * 257).tobytes(), 2 * w, 0
    if encoding in ("bgr8", "rgb8"):
        return np.repeat(grey[:, :, None], 3, axis=2).tobytes(), 3 * w, 0
    if encoding.startswith("bayer_") and encoding.endswith("8"):
        return grey.tobytes(), w, 0
    raise ValueError(f"no writer for encoding {encoding!r}")


def write_recording(drive, out, storage: str = "mcap", images: str = "compressed",
                    odometry: str | None = "odom", *, stamp0_ns: int = 1_700_000_000 * 10**9,
                    latency_ns: int = 3_000_000, extra_topics: bool = False, camera_info=None,
                    frames=None, image_topic: str | None = None, encoding_as: str | None = None,
                    stamp_shift_ns=None) -> Path:
    """Write ``drive`` (a Drive folder) as a recording at ``out``; returns the path to read
    (the .bag file, or the ROS 2 bag folder). ``frames``: the frame indices to write (all);
    ``image_topic``: instead of the default. Faults, for bad-input tests: ``encoding_as``
    labels raw images with another encoding; ``stamp_shift_ns`` {frame index: ns} moves frames'
    header stamps (not their receive times)."""
    from rosbags.typesys import Stores, get_typestore

    out = Path(out)
    ros1 = storage == "ros1"
    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    if "tf2_msgs/msg/TFMessage" not in ts.types:  # rosbags' ROS 1 store lacks tf2_msgs
        from rosbags.typesys import get_types_from_msg

        ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms",
                                       "tf2_msgs/msg/TFMessage"))
    T = ts.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    serialize = ts.serialize_ros1 if ros1 else ts.serialize_cdr

    def header(ns, frame):
        kw = {"seq": 0} if ros1 else {}
        return Header(stamp=Time(sec=ns // 10**9, nanosec=ns % 10**9), frame_id=frame, **kw)

    def ns_of(t):
        return stamp0_ns + int(round(float(t) * 1e9))

    idx = range(len(drive)) if frames is None else frames
    topic = image_topic or (IMAGE_TOPIC + "/compressed" if images == "compressed" else IMAGE_TOPIC)
    shift = stamp_shift_ns or {}
    msgs = []  # (receive ns, topic, msgtype, message)
    for i in idx:
        recv = ns_of(drive.frame_times[i]) + latency_ns
        ns = ns_of(drive.frame_times[i]) + int(shift.get(i, 0))
        if images == "compressed":
            data = Path(drive.image_paths[i]).read_bytes()
            fmt = "png" if data[:4] == b"\x89PNG" else "jpeg"
            msgs.append((recv, topic, "sensor_msgs/msg/CompressedImage",
                         T["sensor_msgs/msg/CompressedImage"](
                             header=header(ns, "camera"), format=fmt,
                             data=np.frombuffer(data, np.uint8))))
        else:
            grey = drive.load_image(i)
            data, step, big = _grey_as(images, grey)
            msgs.append((recv, topic, "sensor_msgs/msg/Image",
                         T["sensor_msgs/msg/Image"](
                             header=header(ns, "camera"), height=grey.shape[0],
                             width=grey.shape[1], encoding=encoding_as or images,
                             is_bigendian=big, step=step,
                             data=np.frombuffer(data, np.uint8))))
    if odometry is not None and drive.odometry is not None:
        G = {k: T[f"geometry_msgs/msg/{k}"] for k in (
            "Point", "Quaternion", "Pose", "PoseWithCovariance", "Twist", "TwistWithCovariance",
            "Vector3", "Transform", "TransformStamped")}
        for t, x, y, th in drive.odometry:
            ns = ns_of(t)
            q = G["Quaternion"](x=0.0, y=0.0, z=math.sin(th / 2), w=math.cos(th / 2))
            if odometry == "odom":
                zero = G["Vector3"](x=0.0, y=0.0, z=0.0)
                msgs.append((ns + latency_ns // 3, "/odom", "nav_msgs/msg/Odometry",
                             T["nav_msgs/msg/Odometry"](
                                 header=header(ns, "odom"), child_frame_id="base_link",
                                 pose=G["PoseWithCovariance"](
                                     pose=G["Pose"](position=G["Point"](x=x, y=y, z=0.0),
                                                    orientation=q),
                                     covariance=np.zeros(36)),
                                 twist=G["TwistWithCovariance"](
                                     twist=G["Twist"](linear=zero, angular=zero),
                                     covariance=np.zeros(36)))))
            else:
                tr = G["TransformStamped"](
                    header=header(ns, "odom"), child_frame_id="base_link",
                    transform=G["Transform"](translation=G["Vector3"](x=x, y=y, z=0.0),
                                             rotation=q))
                msgs.append((ns + latency_ns // 3, "/tf", "tf2_msgs/msg/TFMessage",
                             T["tf2_msgs/msg/TFMessage"](transforms=[tr])))
    if extra_topics:
        imu = T["sensor_msgs/msg/Imu"]
        q0 = T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)
        v0 = T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=9.81)
        t0, t1 = float(drive.frame_times[0]), float(drive.frame_times[-1])
        for t in np.arange(t0, t1, 0.05):
            ns = ns_of(t)
            msgs.append((ns + 1000, "/imu", "sensor_msgs/msg/Imu", imu(
                header=header(ns, "imu"), orientation=q0, orientation_covariance=np.zeros(9),
                angular_velocity=v0, angular_velocity_covariance=np.zeros(9),
                linear_acceleration=v0, linear_acceleration_covariance=np.zeros(9))))
        for i in list(idx)[:5]:  # a second camera: the choice of topic is the user's
            ns = ns_of(drive.frame_times[i])
            msgs.append((ns + 2000, "/rear_camera/image_raw/compressed",
                         "sensor_msgs/msg/CompressedImage", T["sensor_msgs/msg/CompressedImage"](
                             header=header(ns, "rear_camera"), format="png",
                             data=np.frombuffer(cv2_png(drive.load_image(i)), np.uint8))))
    if camera_info is not None:
        msgs.append((ns_of(drive.frame_times[0]), INFO_TOPIC, "sensor_msgs/msg/CameraInfo",
                     camera_info_message(T, header(ns_of(drive.frame_times[0]), "camera"),
                                         camera_info, ros1)))
    msgs.sort(key=lambda m: m[0])
    if ros1:
        from rosbags.rosbag1 import Writer

        path = out if out.suffix == ".bag" else out.with_suffix(".bag")
        writer = Writer(path)
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        path = out
        writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP if storage == "mcap"
                        else StoragePlugin.SQLITE3)
    with writer:
        conns = {}
        for _, topic, typ, _ in msgs:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, typ, typestore=ts)
        for ns, topic, typ, msg in msgs:
            writer.write(conns[topic], ns, serialize(msg, typ))
    return path


def camera_info_message(T, header, camera, ros1: bool):
    """A sensor_msgs/CameraInfo of a Camera's OpenCV lens (plumb_bob or rational_polynomial)."""
    fx, fy, cx, cy = (float(v) for v in camera.intrinsics[:4])
    d = [float(v) for v in camera.intrinsics[4:]]
    model = "rational_polynomial" if len(d) == 8 else "plumb_bob"
    d += [0.0] * ((8 if model == "rational_polynomial" else 5) - len(d))
    K = np.array([fx, 0, cx, 0, fy, cy, 0, 0, 1], float)
    R = np.eye(3).reshape(-1)
    P = np.array([fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0], float)
    roi = T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                 do_rectify=False)
    keys = ("D", "K", "R", "P") if ros1 else ("d", "k", "r", "p")
    return T["sensor_msgs/msg/CameraInfo"](
        header=header, height=int(camera.image_size[1]), width=int(camera.image_size[0]),
        distortion_model=model, binning_x=0, binning_y=0, roi=roi,
        **dict(zip(keys, (np.array(d), K, R, P))))
