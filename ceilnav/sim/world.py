"""Simulated buildings: where the crosses are.

Example:
    >>> import numpy as np
    >>> xyt = jittered_grid(np.random.default_rng(0), nx=4, ny=3, spacing=1.5, jitter=0.2)
    >>> xyt.shape
    (12, 3)
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ceilnav.model.angles import QUARTER


def jittered_grid(rng, nx: int, ny: int, spacing: float, jitter: float = 0.2,
                  origin=(0.0, 0.0), random_theta: bool = True) -> np.ndarray:
    """(nx * ny, 3) crosses on a grid with uniform jitter (+-jitter * spacing) and orientations."""
    gx, gy = np.meshgrid(np.arange(nx) * spacing, np.arange(ny) * spacing)
    xy = np.c_[gx.ravel(), gy.ravel()] + np.asarray(origin, float)
    xy = xy + rng.uniform(-jitter, jitter, xy.shape) * spacing
    theta = rng.uniform(0, QUARTER, len(xy)) if random_theta else np.zeros(len(xy))
    return np.c_[xy, theta]


def random_crosses(rng, n: int, size, min_dist: float, max_tries: int = 50) -> np.ndarray:
    """(n, 3) crosses placed uniformly in a rectangle ``size = (w, h)`` at least min_dist apart."""
    w, h = size
    pts = rng.uniform([0, 0], [w, h], (n, 2))
    for _ in range(max_tries):
        d, _ = cKDTree(pts).query(pts, k=2)
        bad = d[:, 1] < min_dist
        if not bad.any():
            break
        # redraw one of each too-close pair
        bad &= np.arange(n) % 2 == 0 if bad.sum() > 1 else bad
        pts[bad] = rng.uniform([0, 0], [w, h], (int(bad.sum()), 2))
    return np.c_[pts, rng.uniform(0, QUARTER, n)]


def map_for_area(rng, n: int, density: float = 0.4, min_dist: float = 0.6) -> np.ndarray:
    """n random crosses at ``density`` crosses per square metre, in a square building."""
    side = np.sqrt(n / density)
    return random_crosses(rng, n, (side, side), min_dist)
