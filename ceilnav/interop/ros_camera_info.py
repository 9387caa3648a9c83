"""The lens as a ROS ``camera_info`` YAML, the layout of ROS camera_calibration_parsers.

    image_width: 640
    image_height: 480
    camera_name: ceilnav
    camera_matrix: {rows: 3, cols: 3, data: [fx, 0, cx, 0, fy, cy, 0, 0, 1]}
    distortion_model: plumb_bob          # 5 coefficients; rational_polynomial: 8
    distortion_coefficients: {rows: 1, cols: 5, data: [k1, k2, p1, p2, k3]}
    rectification_matrix: {rows: 3, cols: 3, data: [1, 0, 0, 0, 1, 0, 0, 0, 1]}
    projection_matrix: {rows: 3, cols: 4, data: [fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0]}

(The writer emits the matrices in block style, ``data`` as a flow list, like the ROS writer.)
``K`` is the raw image's camera matrix and ``D`` its OpenCV distortion: exactly mrcal's
``LENSMODEL_OPENCV5`` (plumb_bob) or ``LENSMODEL_OPENCV8`` (rational_polynomial) with intrinsics
``fx, fy, cx, cy, D...``. ``R`` and ``P`` describe a rectified image; for an unrectified
monocular camera ceilnav writes ``R = I`` and ``P = [K | 0]``. On reading they are checked
(shape, finite) but not used: ceilnav works on raw pixels, which K and D alone describe.

Only the lens travels. The mount on the robot, the tilt, the mirroring and the ceiling depth h_m
are not representable (ROS puts extrinsics in TF, and TF cannot hold a reflection); the writer
records them in a YAML comment, and ``camera_info_to_camera`` takes them as arguments.

Lens models: PINHOLE, OPENCV4 and OPENCV5 are written as plumb_bob (missing coefficients are 0),
OPENCV8 as rational_polynomial; other lenses (OPENCV12, splined, ...) raise a CeilnavError. On
reading, the lens is the smallest of PINHOLE, OPENCV4, OPENCV5, OPENCV8 whose dropped
coefficients are all exactly zero: the same projection, bit for bit, with fewer parameters.

Example:
    >>> from ceilnav.model.camera import Camera, Mount
    >>> cam = Camera.pinhole(500.0, 320.0, 240.0, (640, 480), h_m=2.5)
    >>> doc = calib_to_camera_info(cam)
    >>> doc["distortion_model"], doc["projection_matrix"]["data"][:4]
    ('plumb_bob', [500.0, 0.0, 320.0, 0.0])
    >>> back = camera_info_to_camera(camera_info_text(cam), mount=Mount(0.1, 0.0, 0.0), h_m=2.5)
    >>> back.lensmodel, back.intrinsics.tolist()
    ('LENSMODEL_PINHOLE', [500.0, 500.0, 320.0, 240.0])
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from ceilnav.model.camera import Camera, Mount
from ceilnav.errors import CeilnavError, FormatError
from ceilnav.formats.atomic import atomic_write_text
from ceilnav.formats.calib import LENS_BY_NDIST, NDIST_BY_LENS, Calibration
from ceilnav.formats.validate import (MISSING, describe, expect_int, expect_list, expect_mapping,
                                      expect_number, load_yaml_mapping, parse_yaml)

# ROS distortion model -> number of coefficients (sensor_msgs/distortion_models.h)
ROS_NDIST = {"plumb_bob": 5, "rational_polynomial": 8}
# mrcal lens -> the ROS distortion model that carries it
ROS_MODEL_BY_LENS = {"LENSMODEL_PINHOLE": "plumb_bob", "LENSMODEL_OPENCV4": "plumb_bob",
                     "LENSMODEL_OPENCV5": "plumb_bob", "LENSMODEL_OPENCV8": "rational_polynomial"}
_NDIST_CHOICES = (0, 4, 5, 8)  # the lenses a camera_info can give, smallest first


@dataclass(frozen=True, eq=False)
class CameraInfo:
    """A camera_info file, read: the lens and what else the file said.

    lensmodel, intrinsics: mrcal lens name and (Nintrinsics,) ``fx, fy, cx, cy, dist...``.
    image_size:   (width, height) px.
    camera_name:  the file's camera_name ("unknown" when absent, as ROS reads it).
    distortion_model: as in the file (``plumb_bob`` when absent, as ROS assumes).
    R_rect (3, 3), P_rect (3, 4): rectification and projection matrices (not used by ceilnav).
    """

    lensmodel: str
    intrinsics: np.ndarray
    image_size: tuple[int, int]
    camera_name: str
    distortion_model: str
    R_rect: np.ndarray
    P_rect: np.ndarray


# ------------------------------------------------------------------------------------- writing
def _camera_of(calib_or_camera) -> Camera:
    if isinstance(calib_or_camera, Calibration):
        return calib_or_camera.camera
    if isinstance(calib_or_camera, Camera):
        return calib_or_camera
    raise TypeError(f"need a Calibration or a Camera, got {type(calib_or_camera).__name__}")


def _matrix_doc(rows: int, cols: int, data) -> dict:
    return {"rows": rows, "cols": cols, "data": [float(x) for x in data]}


def calib_to_camera_info(calib_or_camera, camera_name: str = "ceilnav", source=None) -> dict:
    """The camera_info document (a dict in the ROS key order) of a calibration's lens.

    ``K = [fx 0 cx; 0 fy cy; 0 0 1]``, ``D`` padded with zeros to the ROS model's length,
    ``R = I``, ``P = [K | 0]`` (an unrectified monocular camera). Raises CeilnavError for a lens
    camera_info cannot carry (anything but PINHOLE, OPENCV4/5/8), naming ``source`` (the
    calibration file) when given.
    """
    cam = _camera_of(calib_or_camera)
    model = ROS_MODEL_BY_LENS.get(cam.lensmodel)
    if model is None:
        where = f"{source}: " if source else ""
        raise CeilnavError(f"{where}the lens {cam.lensmodel} cannot be written as a ROS "
                           f"camera_info, which carries only OpenCV lenses (PINHOLE, OPENCV4, "
                           f"OPENCV5, OPENCV8 as plumb_bob / rational_polynomial)")
    fx, fy, cx, cy = (float(v) for v in cam.intrinsics[:4])
    dist = [float(v) for v in cam.intrinsics[4:]]
    dist += [0.0] * (ROS_NDIST[model] - len(dist))
    K = [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0]
    P = [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0]
    return {
        "image_width": int(cam.image_size[0]),
        "image_height": int(cam.image_size[1]),
        "camera_name": str(camera_name),
        "camera_matrix": _matrix_doc(3, 3, K),
        "distortion_model": model,
        "distortion_coefficients": _matrix_doc(1, len(dist), dist),
        "rectification_matrix": _matrix_doc(3, 3, np.eye(3).reshape(-1)),
        "projection_matrix": _matrix_doc(3, 4, P),
    }


def _not_carried_comment(calib_or_camera, source) -> str:
    cam = _camera_of(calib_or_camera)
    m = cam.mount
    h = calib_or_camera.h_m if isinstance(calib_or_camera, Calibration) else cam.h_m
    src = f" from {source}" if source else ""

    def r(x):
        return "null" if x is None else repr(float(x))

    return (f"# ROS camera_info (camera_calibration_parsers layout), written by ceilnav{src}.\n"
            "# Lens only. Not representable here, so not carried over: the mount on the robot,\n"
            "# the tilt, the mirroring and the ceiling depth. For the record:\n"
            f"#   ceilnav mount: x={r(m.x)} y={r(m.y)} theta={r(m.theta)} z={r(m.z)}\n"
            f"#   ceilnav tilt: roll={r(cam.tilt[0])} pitch={r(cam.tilt[1])}; "
            f"mirrored: {str(bool(cam.mirrored)).lower()}; h_m: {r(h)}\n")


def camera_info_text(calib_or_camera, camera_name: str = "ceilnav", source=None) -> str:
    """The camera_info YAML text: a comment naming what is not carried over, then the keys.

    Floats are written at full precision (PyYAML writes ``repr``), so reading gives the same bits.
    """
    doc = calib_to_camera_info(calib_or_camera, camera_name, source)
    body = yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=100)
    return _not_carried_comment(calib_or_camera, source) + body


def write_camera_info(path, calib_or_camera, force: bool = False, camera_name: str = "ceilnav",
                      source=None) -> None:
    """Write the camera_info YAML atomically; ``source`` (the calib path) goes in the comment."""
    atomic_write_text(path, camera_info_text(calib_or_camera, camera_name, source), force=force)


# ------------------------------------------------------------------------------------- reading
def _read_matrix(doc: dict, path, key: str, rows=None, cols=None) -> np.ndarray:
    """A ``{rows, cols, data}`` mapping as a (rows, cols) array; rows/cols checked if given."""
    m = expect_mapping(doc.get(key, MISSING), path, key)
    r = expect_int(m.get("rows", MISSING), path, f"{key}.rows", minimum=1)
    c = expect_int(m.get("cols", MISSING), path, f"{key}.cols", minimum=1)
    if rows is not None and r != rows:
        raise FormatError(path, f"{key}.rows", str(rows), describe(r))
    if cols is not None and c != cols:
        raise FormatError(path, f"{key}.cols", str(cols), describe(c))
    data = expect_list(m.get("data", MISSING), path, f"{key}.data", [r * c])
    vals = [expect_number(x, path, f"{key}.data[{i}]") for i, x in enumerate(data)]
    return np.array(vals, float).reshape(r, c)


def lens_for_distortion(dist) -> str:
    """The smallest OpenCV lens whose dropped distortion coefficients are all exactly zero.

    dist: (n,) OpenCV coefficients k1, k2, p1, p2, k3, k4, k5, k6 (n <= 8).
    """
    dist = np.asarray(dist, float)
    for n in _NDIST_CHOICES:
        if n >= len(dist) or not np.any(dist[n:]):
            return LENS_BY_NDIST[n]
    raise ValueError(f"no OpenCV lens takes {len(dist)} distortion coefficients")


def parse_camera_info(doc: dict, path) -> CameraInfo:
    """Validate a parsed camera_info document; errors name ``path`` and the key."""
    path = Path(path)
    w = expect_int(doc.get("image_width", MISSING), path, "image_width", minimum=1)
    h = expect_int(doc.get("image_height", MISSING), path, "image_height", minimum=1)
    name = doc.get("camera_name", "unknown")
    name = "unknown" if name is None else str(name)

    K = _read_matrix(doc, path, "camera_matrix", 3, 3)
    for (i, j), want in {(0, 1): 0.0, (1, 0): 0.0, (2, 0): 0.0, (2, 1): 0.0, (2, 2): 1.0}.items():
        if K[i, j] != want:
            why = " (ceilnav's lenses have no skew)" if (i, j) == (0, 1) else ""
            raise FormatError(path, f"camera_matrix.data[{3 * i + j}]",
                              f"{want!r} in K = [fx 0 cx; 0 fy cy; 0 0 1]{why}", repr(K[i, j]))
    for k, (i, j) in (("fx", (0, 0)), ("fy", (1, 1))):
        if not K[i, j] > 0:
            raise FormatError(path, f"camera_matrix.data[{3 * i + j}]",
                              f"a positive focal length {k}", repr(K[i, j]))

    model = doc.get("distortion_model", "plumb_bob")  # ROS assumes plumb_bob when absent
    if not isinstance(model, str) or model not in ROS_NDIST:
        raise FormatError(path, "distortion_model",
                          "'plumb_bob' or 'rational_polynomial' (the OpenCV models ceilnav reads)",
                          describe(model))
    D = _read_matrix(doc, path, "distortion_coefficients")
    if min(D.shape) != 1 or D.size != ROS_NDIST[model]:
        raise FormatError(path, "distortion_coefficients",
                          f"1 x {ROS_NDIST[model]} coefficients for {model}",
                          f"{D.shape[0]} x {D.shape[1]}")
    R = _read_matrix(doc, path, "rectification_matrix", 3, 3)
    P = _read_matrix(doc, path, "projection_matrix", 3, 4)

    dist = D.reshape(-1)
    lens = lens_for_distortion(dist)
    n = NDIST_BY_LENS[lens]
    intrinsics = np.concatenate([[K[0, 0], K[1, 1], K[0, 2], K[1, 2]], dist[:n]])
    return CameraInfo(lensmodel=lens, intrinsics=intrinsics, image_size=(w, h), camera_name=name,
                      distortion_model=model, R_rect=R, P_rect=P)


def read_camera_info(path) -> CameraInfo:
    """Read and validate a camera_info YAML file."""
    return parse_camera_info(load_yaml_mapping(path), path)


def camera_info_from_text(text: str, name: str = "camera_info.yaml") -> CameraInfo:
    """Parse camera_info YAML text; errors name ``name`` as the file."""
    if not text.strip():
        raise FormatError(name, None, "a YAML mapping", "an empty text")
    doc = parse_yaml(text, name)
    if not isinstance(doc, dict):
        raise FormatError(name, None, "a YAML mapping at the top level", describe(doc))
    return parse_camera_info(doc, name)


def camera_info_to_camera(path_or_text, *, mount: Mount, h_m: float, mirrored: bool = False,
                          tilt=(0.0, 0.0)) -> Camera:
    """A Camera from a camera_info's lens plus what camera_info cannot hold.

    path_or_text: a ``Path``, a path string, or YAML text (a ``str`` holding a newline).
    mount:    where the optical centre sits on the robot (``Mount(x, y, theta, z)``).
    h_m:      optical centre to reference ceiling, metres (> 0).
    mirrored: whether the image is a reflection of the ceiling.
    tilt:     (roll, pitch) radians.
    """
    if isinstance(path_or_text, str) and "\n" in path_or_text:
        info = camera_info_from_text(path_or_text)
    else:
        info = read_camera_info(path_or_text)
    h_m = float(h_m)
    if not (np.isfinite(h_m) and h_m > 0):
        raise CeilnavError(f"h_m: expected a positive number of metres, got {h_m!r}")
    if not isinstance(mount, Mount):
        raise TypeError(f"mount must be a ceilnav.model.camera.Mount, got {type(mount).__name__}")
    return Camera(info.lensmodel, info.intrinsics, info.image_size, mirrored=bool(mirrored),
                  mount=mount, tilt=(float(tilt[0]), float(tilt[1])), h_m=h_m)
