"""The detector's settings file (YAML, ``format: ceilnav.detector-config``).

    format: ceilnav.detector-config
    version: 1
    polarity: auto            # dark, bright or auto
    arm_length_m: 0.25        # the crosses' size on the ceiling: with a calibration, the
    arm_width_m: 0.05         # pixel size ranges follow from the camera (DetectorConfig.for_camera)
    # or, without sizes in metres, the ranges in pixels:
    # arm_length_px: [24, 320]
    # width_ratio: [0.12, 0.35]
    # arm_width_px: [4, 40]   # (default: arm_length_px times width_ratio)
    threshold_offset: 30      # grey levels beyond the local background
    min_contrast: 35
    max_residual_px: 0.4
    min_edge_fraction: 0.6
    border_margin_px: 2

Every key is optional; unknown keys are an error. Without a settings file the tools that run the
detector measure the size ranges and the polarity on a sample of the drive's frames
(``ceilnav.detect.autosize``); ``survey detect --drive DIR --print-config`` prints them as a file
in this form.
"""

from __future__ import annotations

from dataclasses import fields

from ceilnav.detect.config import DetectorConfig
from ceilnav.errors import FormatError
from ceilnav.formats.validate import (check_format, check_known_keys, expect_number,
                                      load_yaml_mapping)

FORMAT = "ceilnav.detector-config"
_SCALARS = ("threshold_offset", "min_contrast", "max_residual_px", "min_edge_fraction",
            "border_margin_px")
_PAIRS = ("arm_length_px", "width_ratio", "arm_width_px")
KEYS = ("polarity", "arm_length_m", "arm_width_m") + _SCALARS + _PAIRS


def read_detector_config(path, camera=None) -> DetectorConfig:
    """DetectorConfig from a settings file; sizes in metres need the camera (with its h_m)."""
    doc = load_yaml_mapping(path)
    check_format(doc, path, FORMAT)
    check_known_keys(doc, path, KEYS)
    kw = {}
    if "polarity" in doc:
        if doc["polarity"] not in ("dark", "bright", "auto"):
            raise FormatError(path, "polarity", "dark, bright or auto", repr(doc["polarity"]))
        kw["polarity"] = doc["polarity"]
    for k in _SCALARS:
        if k in doc:
            kw[k] = expect_number(doc[k], path, k, positive=True)
    for k in _PAIRS:
        if k in doc:
            v = doc[k]
            if not isinstance(v, list) or len(v) != 2:
                raise FormatError(path, k, "a list [min, max]", repr(v))
            kw[k] = tuple(expect_number(x, path, f"{k}[{i}]", positive=True)
                          for i, x in enumerate(v))
    has_m = [k for k in ("arm_length_m", "arm_width_m") if k in doc]
    try:
        if has_m:
            if len(has_m) != 2:
                raise FormatError(path, has_m[0], "arm_length_m and arm_width_m together", None)
            if camera is None:
                raise FormatError(path, "arm_length_m", "a calibration (--calib) to turn metres "
                                  "into pixels, or arm_length_px instead", None)
            length = expect_number(doc["arm_length_m"], path, "arm_length_m", positive=True)
            width = expect_number(doc["arm_width_m"], path, "arm_width_m", positive=True)
            return DetectorConfig.for_camera(camera, length, width, **kw)
        return DetectorConfig(**kw)
    except ValueError as e:
        raise FormatError(path, None, f"consistent detector settings ({e})", None) from None


def config_to_dict(cfg: DetectorConfig) -> dict:
    """The effective settings, in the file's form (pixel ranges)."""
    out = {"format": FORMAT, "version": 1, "polarity": cfg.polarity}
    names = {f.name for f in fields(cfg)}
    for k in _SCALARS:
        if k in names:
            out[k] = float(getattr(cfg, k))
    for k in _PAIRS:
        if getattr(cfg, k) is not None:  # arm_width_px None: length times ratio
            out[k] = [float(x) for x in getattr(cfg, k)]
    return out
