"""The camera calibration (YAML, ``format: ceilnav.calib``): lens, mirroring, mount, f and h.

    format: ceilnav.calib
    version: 1
    image_size: [640, 480]            # w, h pixels
    intrinsics:                       # OpenCV form; or {cameramodel: cam.cameramodel}
      model: opencv
      fx: 500.0                       # pixels
      fy: 500.0
      cx: 319.5
      cy: 239.5
      distortion: [-0.1, 0.01, 0.0, 0.0, 0.0]   # k1, k2, p1, p2, k3, ... (0, 4, 5, 8 or 12)
    mirrored: false                   # true: the image is a reflection of the ceiling
    mount: {x: 0.1, y: 0.0, theta: 0.0, z: 0.35}   # optical centre in the robot frame (m, rad)
    tilt: {roll: 0.0, pitch: 0.0}     # optional, radians
    h_m: 2.5                          # optical centre to ceiling, m; null when not observable
    f_px: 500.0                       # mean focal length, px; null when not observable
    k_px_per_m: 200.0                 # f / h
    sigmas: {h_m: 0.01, cx: 0.3}      # optional standard deviations (numbers or null)
    notes: free text                  # optional

The distortion length picks the mrcal lens model: 0 LENSMODEL_PINHOLE, 4/5/8/12
LENSMODEL_OPENCV4/5/8/12 (mrcal evaluates them as OpenCV's projectPoints does). Any other mrcal
model is given as ``intrinsics: {cameramodel: PATH}``, PATH relative to this file.

Depth: when ``h_m`` is null but ``k_px_per_m`` is given, only the ratio f/h is known; the camera
then gets the nominal ``h_m = focal_px / k_px_per_m``, which reproduces every pixel exactly (only
the split of f and h is nominal). One of the two must be given; when both are, they must agree
with the focal length to 1e-6 relative, as must ``f_px`` with the mean of fx and fy.

Example:
    >>> import tempfile, pathlib
    >>> from ceilnav.model.camera import Camera
    >>> p = pathlib.Path(tempfile.mkdtemp()) / "calib.yaml"
    >>> write_calib(p, Camera.pinhole(500.0, 320.0, 240.0, (640, 480), h_m=2.5))
    >>> c = read_calib(p)
    >>> c.camera.lensmodel, c.camera.k_px_per_m, c.h_m
    ('LENSMODEL_PINHOLE', 200.0, 2.5)
"""

from __future__ import annotations

import io
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from ceilnav.model.camera import Camera, Mount
from ceilnav.errors import FormatError
from ceilnav.formats.atomic import atomic_write_text, check_writable
from ceilnav.formats.validate import (MISSING, check_format, describe, expect_bool, expect_int,
                                      expect_list, expect_mapping, expect_number, expect_str,
                                      load_yaml_mapping)

CALIB_FORMAT = "ceilnav.calib"
CALIB_VERSION = 1
LENS_BY_NDIST = {0: "LENSMODEL_PINHOLE", 4: "LENSMODEL_OPENCV4", 5: "LENSMODEL_OPENCV5",
                 8: "LENSMODEL_OPENCV8", 12: "LENSMODEL_OPENCV12"}
NDIST_BY_LENS = {v: k for k, v in LENS_BY_NDIST.items()}
REL_TOL = 1e-6  # agreement of f_px, h_m and k_px_per_m with the intrinsics
_RESERVED = ("format", "version", "image_size", "intrinsics", "mirrored", "mount", "tilt",
             "h_m", "f_px", "k_px_per_m", "sigmas")


@dataclass(eq=False)
class Calibration:
    """A calibration file, read.

    camera:           the Camera; its h_m is always set (nominal when only k is known).
    f_px, h_m:        as in the file (None when not observable).
    k_px_per_m:       as in the file, else computed f/h.
    sigmas:           parameter name -> standard deviation (float or None).
    cameramodel_path: the referenced mrcal .cameramodel, or None for the OpenCV form.
    extra:            ``notes`` and any other top-level keys, written back by write_calib.
    """

    camera: Camera
    f_px: float | None = None
    h_m: float | None = None
    k_px_per_m: float | None = None
    sigmas: dict = field(default_factory=dict)
    cameramodel_path: Path | None = None
    extra: dict = field(default_factory=dict)

    @property
    def notes(self):
        return self.extra.get("notes")


# ------------------------------------------------------------------------------------- reading
def _read_cameramodel(cm_path: Path, calib_path, rel: str):
    """(lensmodel, intrinsics (n,), (w, h)) of an mrcal .cameramodel file."""
    import mrcal

    if not cm_path.is_file():
        raise FormatError(calib_path, "intrinsics.cameramodel",
                          "the path (relative to this file) of an mrcal .cameramodel file",
                          f"{describe(rel)} ({'a directory' if cm_path.is_dir() else 'missing'})")
    try:
        model = mrcal.cameramodel(str(cm_path))
        lensmodel, intr = model.intrinsics()
        size = tuple(int(s) for s in model.imagersize())
    except Exception as e:  # mrcal raises plain Exception for unparseable files
        msg = (str(e).splitlines() or [type(e).__name__])[0][:200]
        raise FormatError(cm_path, None, "an mrcal .cameramodel file", msg) from None
    intr = np.asarray(intr, float)
    if not np.all(np.isfinite(intr)) or not (intr[0] > 0 and intr[1] > 0):
        raise FormatError(cm_path, "intrinsics", "finite intrinsics with fx, fy > 0",
                          np.array2string(intr[:4]))
    return lensmodel, intr, size


def _read_opencv(intr: dict, path):
    model = intr.get("model", MISSING)
    if model != "opencv":
        raise FormatError(path, "intrinsics.model", "'opencv'", describe(model))
    vals = [expect_number(intr.get(k, MISSING), path, f"intrinsics.{k}", positive=k in ("fx", "fy"))
            for k in ("fx", "fy", "cx", "cy")]
    dist = expect_list(intr.get("distortion", MISSING), path, "intrinsics.distortion",
                       sorted(LENS_BY_NDIST))
    vals += [expect_number(d, path, f"intrinsics.distortion[{i}]") for i, d in enumerate(dist)]
    return LENS_BY_NDIST[len(dist)], np.array(vals, float)


def _parse(doc: dict, path, lens=None) -> Calibration:
    """Validate a calib document; ``lens`` = (lensmodel, intrinsics, size, cm_path) skips loading
    the .cameramodel (used when writing)."""
    path = Path(path)
    check_format(doc, path, CALIB_FORMAT, CALIB_VERSION)
    intr = expect_mapping(doc.get("intrinsics", MISSING), path, "intrinsics")
    cm_path, cm_size = None, None
    if "cameramodel" in intr:
        if "model" in intr:
            raise FormatError(path, "intrinsics", "either 'model: opencv' or 'cameramodel: PATH'",
                              "both")
        rel = expect_str(intr["cameramodel"], path, "intrinsics.cameramodel")
        if lens is None:
            cm_path = path.parent / rel
            lensmodel, intrinsics, cm_size = _read_cameramodel(cm_path, path, rel)
        else:
            lensmodel, intrinsics, cm_size, cm_path = lens
    else:
        lensmodel, intrinsics = _read_opencv(intr, path)

    size = doc.get("image_size", MISSING)
    if size is MISSING and cm_size is not None:
        size = list(cm_size)
    size = expect_list(size, path, "image_size", [2])
    size = tuple(expect_int(s, path, f"image_size[{i}]", minimum=1) for i, s in enumerate(size))
    if cm_size is not None and tuple(cm_size) != size:
        raise FormatError(path, "image_size", f"the cameramodel's imagersize {list(cm_size)}",
                          str(list(size)))

    mirrored = expect_bool(doc.get("mirrored", MISSING), path, "mirrored")
    mount = expect_mapping(doc.get("mount", MISSING), path, "mount")
    mx, my, mt = (expect_number(mount.get(k, MISSING), path, f"mount.{k}")
                  for k in ("x", "y", "theta"))
    mz = expect_number(mount.get("z"), path, "mount.z", allow_null=True)
    tilt = doc.get("tilt")
    roll = pitch = 0.0
    if tilt is not None:
        tilt = expect_mapping(tilt, path, "tilt")
        roll = expect_number(tilt.get("roll", MISSING), path, "tilt.roll")
        pitch = expect_number(tilt.get("pitch", MISSING), path, "tilt.pitch")

    h_m = expect_number(doc.get("h_m"), path, "h_m", positive=True, allow_null=True)
    f_px = expect_number(doc.get("f_px"), path, "f_px", positive=True, allow_null=True)
    k = expect_number(doc.get("k_px_per_m"), path, "k_px_per_m", positive=True, allow_null=True)
    focal = float(0.5 * (intrinsics[0] + intrinsics[1]))
    if f_px is not None and abs(f_px - focal) > REL_TOL * focal:
        raise FormatError(path, "f_px", f"the mean focal length of the intrinsics, {focal!r} px "
                          f"(within {REL_TOL:g} relative)", repr(f_px))
    if h_m is None and k is None:
        raise FormatError(path, "h_m", "a number: the calibration needs h_m or k_px_per_m",
                          "null for both")
    if h_m is not None and k is not None and abs(focal / h_m - k) > REL_TOL * k:
        raise FormatError(path, "k_px_per_m", f"focal/h_m = {focal / h_m!r} (within {REL_TOL:g} "
                          f"relative; focal {focal!r} px, h_m {h_m!r} m)", repr(k))
    h_cam = h_m if h_m is not None else focal / k
    if not np.isfinite(h_cam):
        raise FormatError(path, "k_px_per_m", "a value giving a finite depth focal/k", repr(k))

    sig = doc.get("sigmas")
    sigmas = {}
    if sig is not None:
        for name, s in expect_mapping(sig, path, "sigmas").items():
            sigmas[name] = expect_number(s, path, f"sigmas.{name}", nonnegative=True,
                                         allow_null=True)
    try:
        camera = Camera(lensmodel, intrinsics, size, mirrored=mirrored,
                        mount=Mount(mx, my, mt, mz), tilt=(roll, pitch), h_m=h_cam)
    except ValueError as e:
        raise FormatError(path, "intrinsics", "intrinsics that make a camera", str(e)) from None
    extra = {k_: v for k_, v in doc.items() if k_ not in _RESERVED}
    return Calibration(camera=camera, f_px=f_px, h_m=h_m, k_px_per_m=k, sigmas=sigmas,
                       cameramodel_path=cm_path, extra=extra)


def read_calib(path) -> Calibration:
    """Read and validate a calibration file and build its Camera (see the module docstring)."""
    return _parse(load_yaml_mapping(path), path)


# ------------------------------------------------------------------------------------- writing
def _num(x):
    return None if x is None else float(x)


def write_calib(path, calib_or_camera, force: bool = False, f_px=..., h_m=..., sigmas=...,
                notes=...) -> None:
    """Write a calibration atomically; ``...`` means "from the Calibration, or the Camera".

    From a bare Camera the defaults are ``f_px = camera.focal_px``, ``h_m = camera.h_m`` and
    ``k_px_per_m = camera.k_px_per_m``; pass ``f_px=None`` / ``h_m=None`` for "not observable".
    PINHOLE and OPENCV4/5/8/12 lenses are written in the OpenCV form; any other mrcal lens model
    goes to ``<stem>.cameramodel`` beside the YAML (mrcal's writer keeps 10 significant digits)
    and is referenced from it. Existing outputs are only replaced with ``force``.
    """
    path = Path(path)
    if isinstance(calib_or_camera, Calibration):
        calib = calib_or_camera
        cam = calib.camera
        d_f, d_h, d_sig, extra = calib.f_px, calib.h_m, calib.sigmas, dict(calib.extra)
        k = calib.k_px_per_m if calib.k_px_per_m is not None else cam.k_px_per_m
    elif isinstance(calib_or_camera, Camera):
        cam = calib_or_camera
        d_f, d_h, d_sig, extra = cam.focal_px, cam.h_m, {}, {}
        k = cam.k_px_per_m
    else:
        raise TypeError(f"write_calib needs a Calibration or a Camera, got {type(calib_or_camera)}")
    f_px = d_f if f_px is ... else f_px
    h_m = d_h if h_m is ... else h_m
    sigmas = d_sig if sigmas is ... else (sigmas or {})
    if notes is not ...:
        extra.pop("notes", None)
        if notes is not None:
            extra["notes"] = notes
    clash = [key for key in extra if key in _RESERVED]
    if clash:
        raise ValueError(f"extra keys may not be {clash}")

    intr = [float(v) for v in cam.intrinsics]
    cm_path = None
    if cam.lensmodel in NDIST_BY_LENS:
        intr_doc = {"model": "opencv", "fx": intr[0], "fy": intr[1], "cx": intr[2],
                    "cy": intr[3], "distortion": intr[4:]}
    else:
        cm_path = path.with_name(path.stem + ".cameramodel")
        intr_doc = {"cameramodel": cm_path.name}
    mount = cam.mount
    doc = {
        "format": CALIB_FORMAT,
        "version": CALIB_VERSION,
        "image_size": [int(s) for s in cam.image_size],
        "intrinsics": intr_doc,
        "mirrored": bool(cam.mirrored),
        "mount": {"x": float(mount.x), "y": float(mount.y), "theta": float(mount.theta),
                  "z": _num(mount.z)},
        "tilt": {"roll": float(cam.tilt[0]), "pitch": float(cam.tilt[1])},
        "h_m": _num(h_m),
        "f_px": _num(f_px),
        "k_px_per_m": _num(k),
    }
    if sigmas:
        doc["sigmas"] = {str(n): _num(s) for n, s in sigmas.items()}
    doc.update(extra)
    lens = (cam.lensmodel, cam.intrinsics, tuple(cam.image_size), cm_path)
    try:
        _parse(doc, path, lens=lens if cm_path is not None else None)
    except FormatError as e:
        raise ValueError(f"refusing to write an invalid calibration: {e}") from None
    text = yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=100)

    check_writable(path, force)
    if cm_path is not None:
        import mrcal

        check_writable(cm_path, force)
        buf = io.StringIO()
        mrcal.cameramodel(intrinsics=(cam.lensmodel, cam.intrinsics),
                          imagersize=tuple(int(s) for s in cam.image_size)).write(buf)
        atomic_write_text(cm_path, buf.getvalue(), force=force)
    atomic_write_text(path, text, force=force)
