"""Angle helpers: wrapping to a full turn and to the quarter turn of a cross's symmetry.

Every angle in ceilnav is in radians, counter-clockwise seen from above (docs/conventions.md).
A cross looks the same after a quarter turn, so its orientation lives modulo pi/2.

Example:
    >>> round(float(wrap_quarter(-0.1)), 4)
    1.4708
    >>> round(float(quarter_diff(1.5, 0.05)), 4)
    -0.1208
"""

from __future__ import annotations

import numpy as np

QUARTER = np.pi / 2


def wrap_pi(a):
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def wrap_quarter(a):
    """Wrap angles to [0, pi/2): the stored form of a cross's orientation."""
    return np.asarray(a) % QUARTER


def quarter_diff(a, b):
    """Smallest signed difference a - b modulo pi/2, in [-pi/4, pi/4)."""
    return (np.asarray(a) - np.asarray(b) + QUARTER / 2) % QUARTER - QUARTER / 2
