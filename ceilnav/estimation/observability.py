"""What the data determine: marginal covariances of calibration parameters, greedy fixing.

Given the calibration's marginal information ``S`` (P, P) -- the Schur complement of the
calibration columns of a whitened Jacobian, with every nuisance variable (poses, crosses,
depths) marginalised, ``S = H_cc - H_cx H_xx^-1 H_xc`` -- the covariance is ``S^-1``. No prior
enters, so a direction the data do not constrain shows up as a (near) zero eigenvalue of S and a
huge marginal sigma. Each parameter has a scale (ceilnav.model.calib_params.SCALE: 2 cm for the mount
offset, 1 degree for its yaw, 1 % for f and h, ...); a marginal sigma above it means "not
determined". Such parameters are fixed one at a time in the order calib_params.FIX_ORDER (the
principal point before the mount offset, f before h: when two trade off exactly, the one with a
natural default goes) and the rest re-examined, which only deletes a row and column of S.
``EXPLAIN`` says, for `calib ceiling`, what data would determine each one.

Used by `calib ceiling` (calib/ceiling/observability.py computes S with its block solver) and
`survey solve --refine-calib` (survey/solve/refine_calib.py).

Example:
    >>> import numpy as np
    >>> S = np.diag([1e6, 1e-8])              # f determined, cx not
    >>> undetermined(S, ["f_px", "cx"], {"f_px": 600.0, "cx": 320.0})
    ['cx']
"""

from __future__ import annotations

import numpy as np

from ceilnav.model.calib_params import FIX_ORDER, scale_of


def _normalized_cov(S, scales):
    """Covariance of the parameters divided by their scales, robust to a singular S."""
    Sn = S * np.outer(scales, scales)
    lam, V = np.linalg.eigh(Sn)
    floor = max(lam.max(), 1.0) * 1e-14
    return (V / np.maximum(lam, floor)) @ V.T


def marginal_covariance(S, names, values):
    """Covariance (P, P) of the named parameters and their sigmas, from information S."""
    scales = np.array([scale_of(n, values[n]) for n in names])
    cov = _normalized_cov(S, scales) if len(names) else np.zeros((0, 0))
    cov = cov * np.outer(scales, scales)
    return cov, {n: float(np.sqrt(max(cov[i, i], 0.0))) for i, n in enumerate(names)}


def undetermined(S, names, values) -> list[str]:
    """Parameters to fix, in the order they were fixed (greedy over params.FIX_ORDER)."""
    names = list(names)
    keep = list(range(len(names)))
    fixed = []
    while keep:
        sub = S[np.ix_(keep, keep)]
        scales = np.array([scale_of(names[i], values[names[i]]) for i in keep])
        sig_n = np.sqrt(np.maximum(np.diag(_normalized_cov(sub, scales)), 0.0))
        bad = [names[i] for i, s in zip(keep, sig_n) if s > 1.0]
        if not bad:
            break
        first = min(bad, key=FIX_ORDER.index)
        fixed.append(first)
        keep = [i for i in keep if names[i] != first]
    return fixed


EXPLAIN = {
    "f_px": "f and h are not separable with one ceiling height and no intrinsics (only k = f/h "
            "is): pass --intrinsics or survey crosses at two or more heights",
    "h_m": "the ceiling distance is not determined: it needs the focal length (--intrinsics) "
           "or crosses at two or more heights",
    "cx": "fixed at the image centre: with one ceiling height the principal point trades off "
          "exactly against the mount offset (mount.x, y is the effective offset, exact for "
          "localization); pass --intrinsics or use crosses at two heights",
    "cy": "fixed at the image centre: with one ceiling height the principal point trades off "
          "exactly against the mount offset (mount.x, y is the effective offset, exact for "
          "localization); pass --intrinsics or use crosses at two heights",
    "mount.x": "not observable: without rotations in place the camera's offset on the robot is "
               "indistinguishable from the robot's position; rotate the robot in place under "
               "known crosses",
    "mount.y": "not observable: without rotations in place the camera's offset on the robot is "
               "indistinguishable from the robot's position; rotate the robot in place under "
               "known crosses",
    "mount.theta": "not observable: the camera's yaw on the robot needs the robot to drive "
                   "straight under known crosses (with odometry)",
    "mount.z": "the camera height is not determined: it needs the focal length (--intrinsics) or "
               "crosses at two or more heights",
    "tilt.roll": "fixed at 0: the data do not resolve the tilt (it needs a lens with a wide view "
                 "and known intrinsics, or crosses at two or more heights)",
    "tilt.pitch": "fixed at 0: the data do not resolve the tilt (it needs a lens with a wide view "
                  "and known intrinsics, or crosses at two or more heights)",
    "odometry_scale": "fixed at 1: the odometry scale needs driving (translation) under known "
                      "crosses",
}
