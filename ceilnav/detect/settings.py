"""The detector's settings file (``format: ceilnav.detector-config``), read without click.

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

Every key is optional; unknown keys are an error. The file is one of the settings files of
``ceilnav.formats.settings`` (``SETTINGS`` describes it); the commands that run the detector
read it with ``--detector-config``. Without one they measure the size ranges and the polarity on
a sample of the drive's frames (``ceilnav.detect.autosize``);
``survey detect --drive DIR --print-detector-config`` prints them as a file in this form.

Example:
    >>> cfg = config_from_settings({"arm_length_px": (30.0, 90.0), "polarity": "dark"})
    >>> cfg.arm_length_px, cfg.polarity
    ((30.0, 90.0), 'dark')
    >>> config_to_settings(cfg)["arm_length_px"]
    (30.0, 90.0)
"""

from __future__ import annotations

from dataclasses import fields

from ceilnav.detect.config import POLARITY, DetectorConfig
from ceilnav.errors import FormatError
from ceilnav.formats.settings import (Choice, Number, Numbers, SettingsFormat, dump_settings,
                                      read_settings)

FORMAT = "ceilnav.detector-config"
_SCALARS = ("threshold_offset", "min_contrast", "max_residual_px", "min_edge_fraction",
            "border_margin_px")
_PAIRS = ("arm_length_px", "width_ratio", "arm_width_px")
_pos = Number(min=0, min_open=True)
SETTINGS = SettingsFormat(FORMAT, 1, {None: {
    "polarity": Choice(POLARITY), "arm_length_m": _pos, "arm_width_m": _pos,
    **{k: _pos for k in _SCALARS}, **{k: Numbers(2, _pos) for k in _PAIRS}}})
KEYS = tuple(SETTINGS.sections[None])


def config_from_settings(values: dict, camera=None, path="detector settings") -> DetectorConfig:
    """DetectorConfig from checked settings ({key: value}); sizes in metres need the camera
    (with its h_m). ``path`` names the file in the errors."""
    kw = {k: v for k, v in values.items() if k in ("polarity",) + _SCALARS + _PAIRS}
    has_m = [k for k in ("arm_length_m", "arm_width_m") if k in values]
    try:
        if has_m:
            if len(has_m) != 2:
                raise FormatError(path, has_m[0], "arm_length_m and arm_width_m together", None)
            if camera is None:
                raise FormatError(path, "arm_length_m", "a calibration (--calib) to turn metres "
                                  "into pixels, or arm_length_px instead", None)
            return DetectorConfig.for_camera(camera, values["arm_length_m"],
                                             values["arm_width_m"], **kw)
        return DetectorConfig(**kw)
    except ValueError as e:
        raise FormatError(path, None, f"consistent detector settings ({e})", None) from None


def read_detector_config(path, camera=None) -> DetectorConfig:
    """DetectorConfig from a settings file; sizes in metres need the camera (with its h_m)."""
    return config_from_settings(read_settings(path, SETTINGS)[None], camera, path)


def config_to_settings(cfg: DetectorConfig) -> dict:
    """The effective settings, {key: value} in the file's form (pixel ranges)."""
    out = {"polarity": cfg.polarity}
    names = {f.name for f in fields(cfg)}
    for k in _SCALARS:
        if k in names:
            out[k] = float(getattr(cfg, k))
    for k in _PAIRS:
        if getattr(cfg, k) is not None:  # arm_width_px None: length times ratio
            out[k] = tuple(float(x) for x in getattr(cfg, k))
    return out


def dump_detector_config(cfg: DetectorConfig) -> str:
    """cfg as a settings file's text (``read_detector_config`` reads it back)."""
    return dump_settings(SETTINGS, {None: config_to_settings(cfg)})
