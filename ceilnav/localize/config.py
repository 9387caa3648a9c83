"""The localizer's settings file (``format: ceilnav.localizer-config``), read without click.

    format: ceilnav.localizer-config
    version: 1
    sigma_px: 0.3                 # detection centre sigma, pixels
    sigma_theta_deg: 0.5          # detection angle sigma, degrees
    odometry_alpha: [0.002, 0.0005, 0.0004, 0.0001]   # Probabilistic Robotics a1..a4
    gate_p: 1.0e-4                # association gate (chi-square tail, 3 dof)
    kidnap_frames: 3
    ambiguity_ratio: 100          # a rival this close (likelihood ratio) makes 'ambiguous'
    lost_sigma_xy: 0.5            # m
    no_odometry_sigma_speed: 0.5  # m/s: without odometry, sigma of the unknown velocity
    no_odometry_sigma_turn_deg: 30  # deg/s: and of the unknown turn rate

Without odometry the pose sigma grows linearly with the time since the last odometry reading or
update from crosses: ``sigma = no_odometry_sigma_speed * tau`` (an unknown velocity, constant
over the gap; docs/localization.md).

Every key is optional; unknown keys are an error. The file is one of the settings files of
``ceilnav.formats.settings`` (``SETTINGS`` describes it), and ``localize --config`` reads it.

Example:
    >>> cfg = config_from_settings({"sigma_px": 0.2, "ambiguity_ratio": 100.0})
    >>> cfg.sigma_px, round(float(np.exp(cfg.ambiguity_log_ratio)), 6)
    (0.2, 100.0)
    >>> config_to_settings(LocalizerConfig())["kidnap_frames"]
    3
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ceilnav.formats.settings import (Integer, Number, Numbers, SettingsFormat, dump_settings,
                                      read_settings)
from ceilnav.localize.localizer import LocalizerConfig
from ceilnav.model.odometry import OdometryNoise

FORMAT = "ceilnav.localizer-config"
_pos = dict(min=0, min_open=True)


def config_to_settings(cfg: LocalizerConfig) -> dict:
    """{key: value} of the settings file for cfg (degrees, the ratio rather than its log;
    quantities converted back from radians or a log to 12 significant digits, so the defaults
    print as 0.5 and 100 rather than 0.49999999999999994)."""
    def back(x):
        return float(f"{float(x):.12g}")

    return {"sigma_px": float(cfg.sigma_px),
            "sigma_theta_deg": back(np.degrees(cfg.sigma_theta)),
            "odometry_alpha": tuple(float(a) for a in cfg.odometry_noise.alpha),
            "gate_p": float(cfg.gate_p), "kidnap_frames": int(cfg.kidnap_frames),
            "ambiguity_ratio": back(np.exp(cfg.ambiguity_log_ratio)),
            "lost_sigma_xy": float(cfg.lost_sigma_xy),
            "no_odometry_sigma_speed": float(cfg.no_odometry_sigma_speed),
            "no_odometry_sigma_turn_deg": back(np.degrees(cfg.no_odometry_sigma_turn))}


_DEFAULTS = config_to_settings(LocalizerConfig())
_TYPES = {
    "sigma_px": Number(**_pos), "sigma_theta_deg": Number(**_pos),
    "odometry_alpha": Numbers(4, Number(min=0)),
    "gate_p": Number(0, 1, min_open=True, max_open=True),
    "kidnap_frames": Integer(min=1),
    "ambiguity_ratio": Number(min=1, min_open=True),
    "lost_sigma_xy": Number(**_pos), "no_odometry_sigma_speed": Number(**_pos),
    "no_odometry_sigma_turn_deg": Number(**_pos)}
SETTINGS = SettingsFormat(FORMAT, 1, {None: {k: replace(t, default=_DEFAULTS[k])
                                             for k, t in _TYPES.items()}})
KEYS = tuple(_TYPES)


def config_from_settings(values: dict, base: LocalizerConfig = LocalizerConfig()
                         ) -> LocalizerConfig:
    """base with the settings of ``values`` ({key: value}, checked values) applied."""
    conv = {"sigma_px": ("sigma_px", float),
            "sigma_theta_deg": ("sigma_theta", lambda v: float(np.radians(v))),
            "odometry_alpha": ("odometry_noise", lambda v: OdometryNoise(alpha=tuple(v))),
            "gate_p": ("gate_p", float), "kidnap_frames": ("kidnap_frames", int),
            "ambiguity_ratio": ("ambiguity_log_ratio", lambda v: float(np.log(v))),
            "lost_sigma_xy": ("lost_sigma_xy", float),
            "no_odometry_sigma_speed": ("no_odometry_sigma_speed", float),
            "no_odometry_sigma_turn_deg": ("no_odometry_sigma_turn",
                                           lambda v: float(np.radians(v)))}
    kw = {}
    for key, value in values.items():
        if value is not None:
            name, f = conv[key]
            kw[name] = f(value)
    return replace(base, **kw)


def read_localizer_config(path, base: LocalizerConfig = LocalizerConfig()) -> LocalizerConfig:
    """LocalizerConfig from a settings file, starting from ``base``; FormatError naming the
    file and the key for a bad one."""
    return config_from_settings(read_settings(path, SETTINGS)[None], base)


def dump_localizer_config(cfg: LocalizerConfig) -> str:
    """cfg as a settings file's text (``read_localizer_config`` reads it back)."""
    return dump_settings(SETTINGS, {None: config_to_settings(cfg)})
