"""calib.yaml from a CeilingCalibration, with ceilnav.formats.write_calib (atomic, --force).

Besides the calibration proper it keeps, as extra top-level keys (read back as
``Calibration.extra``): ``odometry_scale`` (null when not determined), ``not_observable``
(parameter -> one-line explanation; such parameters are fixed at their documented default and
have a null sigma), ``mirror_cost_ratio`` and ``sigma_px`` / ``sigma_theta`` (the detection
noise estimated from the residuals).
"""

from __future__ import annotations

from ceilnav.formats import Calibration, write_calib

from calib.ceiling.calibrate import CeilingCalibration


def to_calibration(cal: CeilingCalibration, notes: str | None = None) -> Calibration:
    """The Calibration that write_calib writes (f_px / h_m None when not determined)."""
    extra = {"odometry_scale": cal.odometry_scale,
             "not_observable": dict(cal.not_observable) or None,
             "mirror_cost_ratio": float(min(cal.mirror_cost_ratio, 1e12)),
             "sigma_px": cal.sigma_px, "sigma_theta": cal.sigma_theta}
    if notes:
        extra["notes"] = notes
    sig = {k: (None if v is None else float(v)) for k, v in cal.sigmas.items()}
    return Calibration(camera=cal.camera, f_px=cal.f_px, h_m=cal.h_m,
                       k_px_per_m=cal.k_px_per_m, sigmas=sig, extra=extra)


def write_calibration(path, cal: CeilingCalibration, force: bool = False,
                      notes: str | None = None) -> None:
    """Write calib.yaml atomically; refuses to replace an existing file without ``force``."""
    write_calib(path, to_calibration(cal, notes), force=force)
