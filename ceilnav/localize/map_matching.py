"""Detections of one frame matched to map crosses projected from a known pose.

``match_projected(q_px, theta_i, uv, theta, max_px, max_rad)``: each detection takes the nearest
projected cross when it is within ``max_px`` pixels and its image angle within ``max_rad``
(modulo pi/2); a cross takes at most one detection, the nearest. Used where the pose is already
known (a survey's report, the COLMAP export), not for localization (the localizer gates with
covariances).

Example:
    >>> import numpy as np
    >>> q = np.array([[100.0, 100.0], [300.0, 100.0]]); th = np.array([0.1, 0.2])
    >>> uv = np.array([[101.0, 100.0], [100.5, 100.0], [300.0, 150.0]])
    >>> match_projected(q, th, uv, np.array([0.1, 0.1, 0.2]), 3.0, 0.05).tolist()
    [-1, 0, -1]
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ceilnav.model.angles import quarter_diff


def match_projected(q_px, theta_i, uv, theta, max_px: float, max_rad: float) -> np.ndarray:
    """(K,) index into the projected crosses q_px (M, 2), theta_i (M,) of each detection
    uv (K, 2), theta (K,), or -1 when none fits."""
    uv = np.asarray(uv, float).reshape(-1, 2)
    out = np.full(len(uv), -1)
    if len(uv) == 0 or len(q_px) == 0:
        return out
    d, k = cKDTree(q_px).query(uv)
    ok = (d <= max_px) & (np.abs(quarter_diff(np.asarray(theta_i)[k], theta)) <= max_rad)
    idx = np.flatnonzero(ok)
    idx = idx[np.lexsort((d[idx], k[idx]))]  # by cross, nearest first
    first = np.ones(len(idx), bool)
    first[1:] = k[idx][1:] != k[idx][:-1]
    out[idx[first]] = k[idx[first]]
    return out
