"""Localize a whole drive with the runtime localizer: the plain API behind ``localize``.

Example (a robot's own code does the same frame by frame with ``Localizer.step``):

    from ceilnav.formats import read_calib, read_detections, read_drive, read_map
    poses = localize_drive(read_drive("drive"), read_calib("calib.yaml"), read_map("map.yaml"),
                           read_detections("det.csv"))
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from ceilnav.errors import CeilnavError
from ceilnav.formats import Calibration, Detections, Drive, Map, Poses, to_symmetric
from ceilnav.localize.localizer import Localizer, LocalizerConfig, LocalizerOutput


@dataclass
class DriveLocalization:
    """Poses per frame plus what the localizer said along the way."""

    poses: Poses
    outputs: list[LocalizerOutput]
    warnings: list[str] = field(default_factory=list)  # the input looked off (Localizer.monitor)

    @property
    def counts(self) -> dict[str, int]:
        return {s: self.poses.status.count(s) for s in ("ok", "ambiguous", "lost")}

    @property
    def relocalizations(self) -> int:
        return sum(o.event == "relocalized" for o in self.outputs)


def make_localizer(calib: Calibration, lmap: Map,
                   config: LocalizerConfig = LocalizerConfig()) -> Localizer:
    """The runtime localizer for a calibration and a map; the map's covariances and the
    calibration's mount sigmas go into the reported covariances."""
    if len(lmap) == 0:
        raise CeilnavError("the map has no crosses: nothing to localize against")
    cov = lmap.cov if np.any(np.isfinite(lmap.cov)) else None
    sd = [calib.sigmas.get(k) for k in ("mount.x", "mount.y", "mount.theta")]
    mount_cov = np.diag([0.0 if v is None else float(v) ** 2 for v in sd]) if any(sd) else None
    try:
        return Localizer(lmap.xyt, calib.camera, lmap.z, cov, config, mount_cov=mount_cov)
    except ValueError as e:  # e.g. crosses with heights but no camera height
        raise CeilnavError(f"map and calibration do not fit together: {e}") from None


def localize_drive(drive: Drive, calib: Calibration, lmap: Map, detections: Detections,
                   config: LocalizerConfig = LocalizerConfig(),
                   progress: Callable[[int], None] | None = None) -> DriveLocalization:
    """Run the localizer over every frame of a drive.

    detections: per-frame crosses (from ``survey detect`` or the detector); a ``sigma_px``
    column, when present, gives each detection's centre sigma. Odometry, when the drive has it,
    is interpolated at the frame times. ``progress(n)`` is called after each frame. One-arm
    angles (``Detections.angle_convention``) are converted with the calibration's camera first.
    """
    detections = to_symmetric(detections, calib.camera)
    rows = detections.group_by_frame(drive.frame_times)
    odo = drive.odometry_at(drive.frame_times) if drive.odometry is not None else None
    sigma = detections.extra.get("sigma_px")
    if sigma is not None:
        sigma = np.asarray(sigma, float)
    loc = make_localizer(calib, lmap, config)
    poses = Poses.lost_like(drive.frame_times)
    outputs = []
    for i, t in enumerate(drive.frame_times):
        r = rows[i]
        out = loc.step(float(t), None if odo is None else odo[i], detections.uv[r],
                       detections.theta[r], None if sigma is None else sigma[r])
        outputs.append(out)
        poses.status[i] = out.status
        poses.reason[i] = out.reason
        if out.status != "lost":
            poses.xyt[i], poses.cov[i] = out.pose, out.cov
        if progress:
            progress(1)
    return DriveLocalization(poses, outputs, loc.monitor.summary() + _lost_warning(outputs))


def _lost_warning(outputs) -> list[str]:
    """A warning when most frames with crosses in view were placed nowhere: the input matches
    no part of the map (the consistency tests never ran then)."""
    seen = [o for o in outputs if o.n_detections >= 2]
    lost = sum(o.status == "lost" for o in seen)
    if not seen or lost <= 0.5 * len(seen):
        return []
    return [f"nothing matches: {lost} of {len(seen)} frames with two or more crosses in view "
            "were placed nowhere on the map (the wrong map, or the calibration's scale f/h or "
            "mirroring?)"]


def with_detection_noise(config: LocalizerConfig, sigma_px: float | None,
                         sigma_theta: float | None) -> LocalizerConfig:
    """A copy of config with the detection noise replaced where given."""
    kw = {}
    if sigma_px is not None:
        kw["sigma_px"] = sigma_px
    if sigma_theta is not None:
        kw["sigma_theta"] = sigma_theta
    return replace(config, **kw)
