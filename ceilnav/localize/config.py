"""The localizer's settings file (YAML, ``format: ceilnav.localize.localizer-config``).

    format: ceilnav.localize.localizer-config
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

Every key is optional; unknown keys are an error (a typo should not pass silently).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ceilnav.errors import FormatError
from ceilnav.formats.validate import (check_format, check_known_keys, expect_number,
                                      load_yaml_mapping)
from ceilnav.localize.localizer import LocalizerConfig
from ceilnav.model.odometry import OdometryNoise

FORMAT = "ceilnav.localize.localizer-config"
KEYS = ("sigma_px", "sigma_theta_deg", "odometry_alpha", "gate_p", "kidnap_frames",
        "ambiguity_ratio", "lost_sigma_xy", "no_odometry_sigma_speed", "no_odometry_sigma_turn_deg")


def config_to_dict(cfg: LocalizerConfig) -> dict:
    """The settings as they would be written in a settings file."""
    return {"format": FORMAT, "version": 1, "sigma_px": cfg.sigma_px,
            "sigma_theta_deg": float(np.degrees(cfg.sigma_theta)),
            "odometry_alpha": [float(a) for a in cfg.odometry_noise.alpha],
            "gate_p": cfg.gate_p, "kidnap_frames": cfg.kidnap_frames,
            "ambiguity_ratio": float(np.exp(cfg.ambiguity_log_ratio)),
            "lost_sigma_xy": cfg.lost_sigma_xy,
            "no_odometry_sigma_speed": cfg.no_odometry_sigma_speed,
            "no_odometry_sigma_turn_deg": float(np.degrees(cfg.no_odometry_sigma_turn))}


def read_localizer_config(path, base: LocalizerConfig = LocalizerConfig()) -> LocalizerConfig:
    """LocalizerConfig from a settings file, starting from ``base``."""
    doc = load_yaml_mapping(path)
    check_format(doc, path, FORMAT)
    check_known_keys(doc, path, KEYS)
    kw = {}
    pos = dict(positive=True)
    if "sigma_px" in doc:
        kw["sigma_px"] = expect_number(doc["sigma_px"], path, "sigma_px", **pos)
    if "sigma_theta_deg" in doc:
        kw["sigma_theta"] = np.radians(expect_number(doc["sigma_theta_deg"], path,
                                                     "sigma_theta_deg", **pos))
    if "odometry_alpha" in doc:
        a = doc["odometry_alpha"]
        if not isinstance(a, list) or len(a) != 4:
            raise FormatError(path, "odometry_alpha", "a list of 4 numbers", repr(a))
        alpha = tuple(expect_number(x, path, f"odometry_alpha[{i}]") for i, x in enumerate(a))
        if min(alpha) < 0:
            raise FormatError(path, "odometry_alpha", "numbers >= 0", repr(a))
        kw["odometry_noise"] = OdometryNoise(alpha=alpha)
    if "gate_p" in doc:
        g = expect_number(doc["gate_p"], path, "gate_p", **pos)
        if g >= 1:
            raise FormatError(path, "gate_p", "a probability in (0, 1)", repr(g))
        kw["gate_p"] = g
    if "kidnap_frames" in doc:
        k = doc["kidnap_frames"]
        if not isinstance(k, int) or isinstance(k, bool) or k < 1:
            raise FormatError(path, "kidnap_frames", "a whole number >= 1", repr(k))
        kw["kidnap_frames"] = k
    if "ambiguity_ratio" in doc:
        r = expect_number(doc["ambiguity_ratio"], path, "ambiguity_ratio", **pos)
        if r <= 1:
            raise FormatError(path, "ambiguity_ratio", "a number > 1", repr(r))
        kw["ambiguity_log_ratio"] = float(np.log(r))
    if "lost_sigma_xy" in doc:
        kw["lost_sigma_xy"] = expect_number(doc["lost_sigma_xy"], path, "lost_sigma_xy", **pos)
    if "no_odometry_sigma_speed" in doc:
        kw["no_odometry_sigma_speed"] = expect_number(doc["no_odometry_sigma_speed"], path,
                                                      "no_odometry_sigma_speed", **pos)
    if "no_odometry_sigma_turn_deg" in doc:
        kw["no_odometry_sigma_turn"] = np.radians(expect_number(
            doc["no_odometry_sigma_turn_deg"], path, "no_odometry_sigma_turn_deg", **pos))
    return replace(base, **kw)
