"""A robot recording as a drive: ROS 1 bags, ROS 2 bags (sqlite3 or MCAP storage) and MCAP files.

Accepted (read with ``rosbags``, no ROS installation):

    run/                 a ROS 2 bag folder: metadata.yaml plus .db3 or .mcap files
    run.mcap, run.db3    a bare ROS 2 storage file (MCAP with its schemas, or sqlite3)
    run.bag              a ROS 1 bag

Topics:

- images: ``sensor_msgs/Image`` or ``sensor_msgs/CompressedImage`` (conversions to grey:
  ``ceilnav.formats.ros_image``); ``image_topic`` chooses, else the only image topic.
- odometry: ``nav_msgs/Odometry`` (``odom_topic`` chooses, else the only one), or when there is
  none, the ``tf2_msgs/TFMessage`` transform ``odom -> base_link`` (on ``/tf``, or the
  TFMessage topic ``odom_topic`` names). The pose is ``(x, y, yaw)`` of the position and the
  quaternion ``q = (w, x, y, z)``: ``yaw = atan2(2 (w z + x y), 1 - 2 (y^2 + z^2))``.
- several candidates and no choice, a missing topic, no odometry at all: a ``FormatError``
  naming the file and listing the topics with their types and message counts.

Times: a frame's time is its message's ``header.stamp``, ``(sec * 10**9 + nanosec) / 10**9``
seconds correctly rounded (epoch stamps keep better than a microsecond in a float64); so is an
odometry sample's. Stamps must strictly increase in the recording's order (the error names the
topic and the message); the bag's own receive time only orders and finds the messages.

Nothing is extracted: ``read_recording`` reads the topics once (stamps, image sizes, the
odometry; the pixels are not decoded), and ``RecordingDrive.load_images(indices)`` reads a run
of frames in one pass over the recording in whatever process calls it: the drive pickles as a
path and arrays, and each detector worker opens the recording itself (one reader per process,
``_reader``).

Example:
    >>> # drive = read_drive("run.mcap", image_topic="/camera/image_raw/compressed")
    >>> # drive.frame_times[:2], drive.odometry_at(drive.frame_times[:2]), drive.load_image(0)
"""

from __future__ import annotations

import atexit
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ceilnav.errors import FormatError
from ceilnav.formats.drive import SMOOTH_ODOMETRY, Drive, odometry_jump
from ceilnav.formats.ros_image import (check_raw, compressed_kind, compressed_size,
                                       compressed_to_grey, raw_to_grey)

RECORDING_SUFFIXES = (".bag", ".mcap", ".db3")
IMAGE = "sensor_msgs/Image"
COMPRESSED = "sensor_msgs/CompressedImage"
ODOMETRY = "nav_msgs/Odometry"
TF = "tf2_msgs/TFMessage"
CAMERA_INFO = "sensor_msgs/CameraInfo"
ODOM_FRAME, BASE_FRAME = "odom", "base_link"
READABLE = "a ROS 1 bag, ROS 2 bag or MCAP recording that rosbags reads"


def is_recording(path) -> bool:
    """Whether ``path`` is a recording: a folder with metadata.yaml and no frames.csv, or a
    .bag, .mcap or .db3 file (existing or not: a missing one is then named by the reader)."""
    path = Path(path)
    if path.is_dir():
        return (path / "metadata.yaml").is_file() and not (path / "frames.csv").exists()
    return path.suffix.lower() in RECORDING_SUFFIXES


def short_type(msgtype: str) -> str:
    """'sensor_msgs/msg/Image' -> 'sensor_msgs/Image' (ROS 1 and ROS 2 names compare equal)."""
    return msgtype.replace("/msg/", "/")


# ------------------------------------------------------------------------------ the reader
_READERS: dict[tuple, object] = {}  # one open AnyReader per recording, per process


def _reader(path: Path):
    """The open ``rosbags.highlevel.AnyReader`` of ``path`` in this process (opened once, kept
    while the file is unchanged); FormatError for a file rosbags cannot open."""
    try:
        st = path.stat()
    except OSError:
        raise FormatError(path, None, READABLE, "no such file or folder") from None
    key = (str(path.resolve()), st.st_mtime_ns, st.st_size)
    if key in _READERS:
        return _READERS[key]
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    try:
        reader = AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except Exception as e:  # rosbags raises several kinds for a damaged file
        raise FormatError(path, None, READABLE, f"a damaged or truncated file "
                          f"({_one_line(e)})") from None
    for old in [k for k in _READERS if k[0] == key[0]] + list(_READERS)[:-7]:
        _close(_READERS.pop(old, None))
    _READERS[key] = reader
    return reader


def _close(reader) -> None:
    try:
        if reader is not None:
            reader.close()
    except Exception:  # closing a reader of a damaged file may fail again; nothing to report
        pass


@atexit.register
def _close_all() -> None:
    while _READERS:
        _close(_READERS.popitem()[1])


def _one_line(e: Exception) -> str:
    text = " ".join(str(e).split())
    return f"{type(e).__name__}: {text[:200]}" if text else type(e).__name__


def _messages(path: Path, reader, connections, topic: str, start=None, stop=None):
    """(connection, receive time ns, message) of ``connections``, deserialized; a damaged
    recording is a FormatError naming the file and the topic."""
    it = reader.messages(connections=connections, start=start, stop=stop)
    while True:
        try:
            conn, t_ns, raw = next(it)
            msg = reader.deserialize(raw, conn.msgtype)
        except StopIteration:
            return
        except Exception as e:  # a truncated chunk, a bad record, an undecodable message
            raise FormatError(path, topic, f"{READABLE}, whole", f"damaged data "
                              f"({_one_line(e)})") from None
        yield conn, t_ns, msg


def topic_table(reader) -> dict[str, tuple[str, int]]:
    """{topic: (message type, message count)} of an open reader."""
    out = {}
    for c in reader.connections:
        typ, n = out.get(c.topic, (c.msgtype, 0))
        out[c.topic] = (typ, n + int(c.msgcount))
    return out


def describe_topics(topics: dict[str, tuple[str, int]], only=None) -> str:
    """'/a (sensor_msgs/msg/Image, 40), /b (...)' of ``only`` (default: all topics)."""
    names = sorted(topics if only is None else only)
    return ", ".join(f"{t} ({topics[t][0]}, {topics[t][1]})" for t in names) or "no topics"


def choose_topic(path, topics, types: tuple[str, ...], chosen: str | None, what: str,
                 option: str) -> str | None:
    """The topic of one of ``types``: ``chosen`` (which must exist and have such a type), else
    the only such topic; None if there is none; several: a FormatError listing them."""
    if chosen is not None:
        if chosen not in topics:
            raise FormatError(path, chosen, f"a topic of the recording for {what}",
                              f"no such topic; the recording has {describe_topics(topics)}")
        if short_type(topics[chosen][0]) not in types:
            raise FormatError(path, chosen, f"a topic of type {' or '.join(types)} for {what}",
                              f"{topics[chosen][0]}")
        return chosen
    found = [t for t in topics if short_type(topics[t][0]) in types]
    if len(found) > 1:
        raise FormatError(path, None, f"one {what} topic, or {option} choosing one",
                          f"{len(found)}: {describe_topics(topics, found)}")
    return found[0] if found else None


def stamp_ns(header) -> int:
    """A header stamp in integer nanoseconds (ROS 1 and ROS 2 stamps alike)."""
    s = header.stamp
    return int(s.sec) * 1_000_000_000 + int(s.nanosec)


def yaw_of(q) -> float:
    """Heading (rad) of a quaternion with fields x, y, z, w."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


# ------------------------------------------------------------------------------- the drive
@dataclass(eq=False)
class RecordingDrive(Drive):
    """A drive read from a recording; the same interface as a drive folder's ``Drive``.

    folder:       the recording (file or bag folder); ``image_paths`` is empty.
    image_topic:  the topic the frames come from; ``image_type`` its short message type.
    odom_topic:   the odometry's topic (``/tf`` for the transform odom -> base_link).
    receive_ns:   (N,) int64 the frames' receive times in the recording (they find the messages).
    image_sizes:  (N, 2) int (width, height) of each frame, from the message (not decoded).
    """

    image_topic: str = ""
    image_type: str = IMAGE
    odom_topic: str = ""
    receive_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    image_sizes: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), int))

    def odometry_source(self) -> tuple[Path, str]:
        return self.folder, self.odom_topic

    def frame_name(self, i: int) -> str:
        return f"frame {i} of {self.image_topic}"

    def debug_name(self, i: int) -> str:
        """The file stem of frame i's debug image."""
        return f"frame_{i:06d}"

    def load_image(self, i: int) -> np.ndarray:
        """Frame i as a (H, W) grey uint8 array."""
        return next(self.load_images([i]))[1]

    def load_images(self, indices):
        """(i, image) for frame indices ``indices`` (ascending), read in one pass over the
        recording from the first to the last of them."""
        indices = [int(i) for i in indices]
        if not indices:
            return
        want = set(indices)
        path = Path(self.folder)
        reader = _reader(path)
        conns = [c for c in reader.connections if c.topic == self.image_topic]
        lo, hi = indices[0], indices[-1]
        t0, t1 = int(self.receive_ns[lo]), int(self.receive_ns[hi])
        # frames are numbered in receive order; the first message at t0 is frame k
        k = int(np.searchsorted(self.receive_ns, t0, side="left"))
        for _, _, msg in _messages(path, reader, conns, self.image_topic, t0, t1 + 1):
            if k in want:
                yield k, self._decode(k, msg)
            k += 1
            if k > hi:
                return
        raise FormatError(path, self.image_topic, f"the {len(self)} frames read before",
                          f"the recording ends before frame {k} (changed since?)")

    def _decode(self, i: int, msg) -> np.ndarray:
        where = f"{self.image_topic}: message {i}"
        if self.image_type == COMPRESSED:
            img = compressed_to_grey(msg.data)
            if img is None:
                raise FormatError(self.folder, where, "a JPEG or PNG image OpenCV can decode",
                                  "an unreadable or corrupt image")
            return img
        try:
            return raw_to_grey(msg.encoding, msg.height, msg.width, msg.step,
                               bool(msg.is_bigendian), msg.data)
        except ValueError as e:
            raise FormatError(self.folder, where, str(e), repr(msg.encoding)) from None

    def check_image_sizes(self, want=None, ref: str | None = None) -> None:
        """Every frame has the size ``want`` (width, height) (default: the first frame's); a
        FormatError naming the first that does not."""
        sizes = self.image_sizes  # (N, 2)
        if want is None:
            want, ref = tuple(int(s) for s in sizes[0]), "the first frame's"
        bad = np.flatnonzero(np.any(sizes != np.asarray(want), axis=1))
        if len(bad):
            i = int(bad[0])
            raise FormatError(self.folder, f"{self.image_topic}: message {i}",
                              f"an image of {want[0]}x{want[1]} pixels ({ref or 'the camera'})",
                              f"{sizes[i][0]}x{sizes[i][1]}")


def read_recording(path, image_topic: str | None = None,
                   odom_topic: str | None = None) -> RecordingDrive:
    """Read a recording's frames and odometry (see the module docstring)."""
    path = Path(path)
    reader = _reader(path)
    topics = topic_table(reader)
    img_topic = choose_topic(path, topics, (IMAGE, COMPRESSED), image_topic, "camera image",
                             "--image-topic")
    if img_topic is None:
        raise FormatError(path, None, f"a camera topic ({IMAGE} or {COMPRESSED})",
                          describe_topics(topics))
    odo_topic = choose_topic(path, topics, (ODOMETRY, TF), odom_topic, "odometry",
                             "--odom-topic") if odom_topic is not None else \
        choose_topic(path, topics, (ODOMETRY,), None, "odometry", "--odom-topic")
    if odo_topic is None:
        odo_topic = choose_topic(path, topics, (TF,), "/tf", "odometry", "--odom-topic") \
            if "/tf" in topics and short_type(topics["/tf"][0]) == TF else None
    if odo_topic is None:
        raise FormatError(path, None, f"odometry: a {ODOMETRY} topic or the {TF} transform "
                          f"{ODOM_FRAME} -> {BASE_FRAME} on /tf", describe_topics(topics))
    img_type = short_type(topics[img_topic][0])
    odo_type = short_type(topics[odo_topic][0])

    recv, stamps, sizes, odo_rows = [], [], [], []
    conns = [c for c in reader.connections if c.topic in (img_topic, odo_topic)]
    n_odo = 0
    for conn, t_ns, msg in _messages(path, reader, conns, f"{img_topic} or {odo_topic}"):
        if conn.topic == img_topic:
            i = len(stamps)
            where = f"{img_topic}: message {i}"
            s = stamp_ns(msg.header)
            if stamps and s <= stamps[-1]:
                raise FormatError(path, where, "header stamps that increase",
                                  f"{s / 1e9!r} s after {stamps[-1] / 1e9!r} s")
            sizes.append(_frame_size(path, where, img_type, msg))
            recv.append(t_ns)
            stamps.append(s)
        else:
            for s, pose in _odometry_samples(msg, odo_type):
                where = f"{odo_topic}: message {n_odo}"
                if odo_rows and s <= odo_rows[-1][0]:
                    if s == odo_rows[-1][0] and pose == odo_rows[-1][1:]:
                        continue  # the same sample twice (tf republished)
                    raise FormatError(path, where, "odometry stamps that increase",
                                      f"{s / 1e9!r} s after {odo_rows[-1][0] / 1e9!r} s")
                odo_rows.append((s, *pose))
            n_odo += 1
    if not stamps:
        raise FormatError(path, img_topic, "at least one image message", "none")
    if not odo_rows:
        what = (f"no {ODOM_FRAME} -> {BASE_FRAME} transform in its {n_odo} messages"
                if odo_type == TF else "no messages")
        raise FormatError(path, odo_topic, "odometry samples", what)
    odometry = np.array([(_seconds(s), x, y, th)
                         for s, x, y, th in odo_rows], float)  # (M, 4)
    jump = odometry_jump(odometry)
    if jump is not None:
        i, what = jump
        raise FormatError(path, f"{odo_topic}: sample {i}", SMOOTH_ODOMETRY,
                          f"{what} since sample {i - 1}")
    return RecordingDrive(folder=path, frame_times=np.array([_seconds(s) for s in stamps]),
                          image_paths=[], odometry=odometry, image_topic=img_topic,
                          image_type=img_type, odom_topic=odo_topic,
                          receive_ns=np.array(recv, np.int64),
                          image_sizes=np.array(sizes, int).reshape(-1, 2))


def _seconds(ns: int) -> float:
    """Integer nanoseconds to float seconds, correctly rounded (Python's int true division)."""
    return ns / 1_000_000_000


def _frame_size(path, where: str, img_type: str, msg) -> tuple[int, int]:
    """(width, height) of an image message, checking its encoding (not decoding the pixels)."""
    if img_type == COMPRESSED:
        kind = compressed_kind(msg.data)
        size = compressed_size(msg.data) if kind else None
        if size is None:
            got = f"format {msg.format!r}, " + (f"a damaged {kind.upper()} header" if kind else
                                                "bytes that are neither")
            raise FormatError(path, where, "a JPEG or PNG compressed image", got)
        return size
    try:
        check_raw(msg.encoding, int(msg.height), int(msg.width), int(msg.step), len(msg.data))
    except ValueError as e:
        raise FormatError(path, where, str(e), repr(msg.encoding)) from None
    return int(msg.width), int(msg.height)


def _odometry_samples(msg, odo_type: str):
    """[(stamp ns, (x, y, yaw))] of an Odometry message, or of a TFMessage's odom -> base_link
    transforms."""
    if odo_type == ODOMETRY:
        p = msg.pose.pose
        return [(stamp_ns(msg.header), (float(p.position.x), float(p.position.y),
                                        yaw_of(p.orientation)))]
    out = []
    for tr in msg.transforms:
        if (tr.header.frame_id.strip("/") == ODOM_FRAME
                and tr.child_frame_id.strip("/") == BASE_FRAME):
            v = tr.transform.translation
            out.append((stamp_ns(tr.header), (float(v.x), float(v.y),
                                              yaw_of(tr.transform.rotation))))
    return out
