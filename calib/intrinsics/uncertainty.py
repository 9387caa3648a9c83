"""mrcal's projection uncertainty over the image, on a grid of pixels.

For each grid pixel q, the point ``p = d * unproject(q)`` (or the direction alone at infinity) is
projected through the uncertain solve: mrcal propagates the observation noise (sigma px, per
coordinate, estimated from the inlier residuals) through the optimum to ``Var(q)`` (2, 2) and we
keep the worst-direction standard deviation ``sqrt(max eigenvalue)``, in pixels.

Example:
    >>> # grid = uncertainty_grid(result.model, 3.0, (16, 13), observed_pixel_uncertainty=0.05)
    >>> # grid.stdev_px.shape  -> (13, 16)
"""

from __future__ import annotations

from dataclasses import dataclass

import mrcal
import numpy as np


@dataclass(frozen=True)
class UncertaintyGrid:
    """q_px (Gh, Gw, 2) grid pixels; stdev_px (Gh, Gw) worst-direction 1-sigma; distance_m (inf ok)."""

    q_px: np.ndarray
    stdev_px: np.ndarray
    distance_m: float
    observed_pixel_uncertainty: float


def uncertainty_grid(model: mrcal.cameramodel, distance_m: float = np.inf,
                     grid_n: tuple[int, int] = (16, 13), *,
                     observed_pixel_uncertainty: float | None = None) -> UncertaintyGrid:
    """Worst-direction projection uncertainty (pixels) on a (Gh, Gw) grid over the imager."""
    lensmodel, intrinsics = model.intrinsics()
    w, h = model.imagersize()
    q = mrcal.sample_imager(grid_n[0], grid_n[1], w, h)  # (Gh, Gw, 2)
    v = mrcal.unproject(np.ascontiguousarray(q), lensmodel, intrinsics, normalize=True)
    at_inf = not np.isfinite(distance_m)
    p = v if at_inf else v * float(distance_m)
    stdev = mrcal.projection_uncertainty(p, model, atinfinity=at_inf, what="worstdirection-stdev",
                                         observed_pixel_uncertainty=observed_pixel_uncertainty)
    return UncertaintyGrid(q_px=np.asarray(q, float), stdev_px=np.asarray(stdev, float),
                           distance_m=float(distance_m),
                           observed_pixel_uncertainty=float(observed_pixel_uncertainty or np.nan))
