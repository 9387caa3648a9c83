"""Sizes and thresholds of the cross detector.

A cross of tip-to-tip length L and arm width W (pixels) has area ``A = 2 L W - W^2`` and the width
ratio ``r = W / L``. The detector looks for crosses with L in ``arm_length_px`` and r in
``width_ratio``; everything else (thresholding window, morphological kernels, profile lengths) is
derived from these two ranges.

Example:
    >>> cfg = DetectorConfig(arm_length_px=(40.0, 80.0))
    >>> cfg.width_px
    (4.8, 28.0)
    >>> from ceilnav.model.camera import Camera
    >>> cam = Camera.pinhole(500.0, 319.5, 239.5, (640, 480), h_m=2.5)
    >>> c = DetectorConfig.for_camera(cam, 0.20, 0.04)
    >>> [round(x, 1) for x in c.arm_length_px], [round(x, 3) for x in c.width_ratio]
    ([33.3, 48.0], [0.167, 0.24])
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, replace

import numpy as np

POLARITY = ("dark", "bright", "auto")


@dataclass(frozen=True)
class DetectorConfig:
    """Detector settings (pixels and grey levels unless stated).

    polarity:          "dark" crosses on a light ceiling, "bright" on dark, or "auto" (both).
    arm_length_px:     (min, max) tip-to-tip length of a cross in the image.
    width_ratio:       (min, max) arm width / arm length. Tile-grid crossings (lines of ~1 % of a
                       tile) are far below the minimum.
    arm_width_px:      (min, max) arm width; None: arm_length_px times width_ratio.
    threshold_offset:  a pixel is marker when it is this much beyond its local background (grey
                       levels; white top-hat with a square wider than any cross).
    min_contrast:      minimum marker-to-background step on an edge profile (grey levels).
    max_residual_px:   maximum RMS distance of edge points from the fitted cross outline.
    min_edge_fraction: fraction of the side-edge profiles that must give an inlier edge point.
    border_margin_px:  every arm tip must be this far inside the image.
    downsample:        candidate search on an image reduced by this factor; None: chosen from the
                       smallest expected arm width (about 4 pixels left per arm width).
    profiles_per_side: edge profiles along each of the 8 long sides of a cross.
    iterations:        at most this many refinement passes (edge sampling around the latest
                       estimate; a candidate stops earlier once a pass moves it < 0.05 px).
    """

    polarity: str = "auto"
    arm_length_px: tuple[float, float] = (24.0, 320.0)
    width_ratio: tuple[float, float] = (0.12, 0.35)
    arm_width_px: tuple[float, float] | None = None
    threshold_offset: float = 30.0
    min_contrast: float = 35.0
    max_residual_px: float = 0.4
    min_edge_fraction: float = 0.6
    border_margin_px: float = 2.0
    downsample: int | None = None
    profiles_per_side: int = 10
    iterations: int = 3

    def __post_init__(self):
        if self.polarity not in POLARITY:
            raise ValueError(f"polarity must be one of {POLARITY}, got {self.polarity!r}")
        lo, hi = self.arm_length_px
        if not 4 <= lo <= hi:
            raise ValueError(f"arm_length_px must be (min, max) with 4 <= min <= max, got {self.arm_length_px}")
        rlo, rhi = self.width_ratio
        if not 0 < rlo <= rhi < 1:
            raise ValueError(f"width_ratio must be (min, max) in (0, 1), got {self.width_ratio}")
        if self.downsample is not None and self.downsample < 1:
            raise ValueError(f"downsample must be >= 1 or None, got {self.downsample}")

    @property
    def width_px(self) -> tuple[float, float]:
        """(min, max) arm width in pixels: arm_width_px, else implied by length and ratio ranges."""
        if self.arm_width_px is not None:
            return (float(self.arm_width_px[0]), float(self.arm_width_px[1]))
        return (round(self.arm_length_px[0] * self.width_ratio[0], 6),
                round(self.arm_length_px[1] * self.width_ratio[1], 6))

    @property
    def scale(self) -> int:
        """Downsampling factor of the candidate search (about 4 px left per smallest arm width)."""
        if self.downsample is not None:
            return int(self.downsample)
        w = self.width_px[0]
        return int(max(1, 2 ** np.floor(np.log2(max(w / 4.0, 1.0)))))

    @classmethod
    def for_camera(cls, camera, arm_length_m: float, arm_width_m: float, depth_m=None,
                   tolerance: float = 0.2, **kw) -> "DetectorConfig":
        """Ranges for crosses of a known size seen by a camera at depth(s) depth_m (default h_m).

        The local image scale (pixels per metre on the ceiling) is evaluated over a grid of the
        image with mrcal; the ranges are widened by ``tolerance`` (fraction) either side.
        """
        if not 0 < arm_width_m < arm_length_m:
            raise ValueError(f"need 0 < arm_width_m < arm_length_m, got {arm_width_m}, {arm_length_m}")
        depths = np.atleast_1d(camera.h_m if depth_m is None else np.asarray(depth_m, float))
        if depths.size == 0 or not np.all(np.isfinite(depths)) or np.any(depths <= 0):
            raise ValueError("for_camera needs a positive depth: give depth_m or a camera with h_m")
        w, h = camera.image_size
        uu, vv = np.meshgrid(np.linspace(0, w - 1, 9), np.linspace(0, h - 1, 7))
        q = np.stack([uu.ravel(), vv.ravel()], -1)
        rays = camera.unproject(q, np.zeros(len(q)))
        # |da/dq| singular values: metres per pixel per metre of depth
        sv = np.linalg.svd(rays.da_dq, compute_uv=False)  # (P, 2)
        px_per_m_lo = 1.0 / (sv.max() * depths.max())
        px_per_m_hi = 1.0 / (sv.min() * depths.min())
        t = 1.0 + tolerance
        ratio = arm_width_m / arm_length_m
        aniso = np.sqrt(sv.max() / sv.min())  # the lens stretches arms unequally
        ratio_rng = (ratio / (t * aniso), min(0.95, ratio * t * aniso))
        cfg = cls(arm_length_px=(float(arm_length_m * px_per_m_lo / t),
                                 float(arm_length_m * px_per_m_hi * t)),
                  width_ratio=(float(ratio_rng[0]), float(ratio_rng[1])),
                  arm_width_px=(float(arm_width_m * px_per_m_lo / t), float(arm_width_m * px_per_m_hi * t)),
                  **kw)
        return cfg

    def with_(self, **kw) -> "DetectorConfig":
        """A copy with some fields changed."""
        return replace(self, **kw)


def per_config(fn):
    """``fn(config, *args)`` computed once per config and arguments (an LRU cache; a
    DetectorConfig is frozen), or on every call for a config that cannot be hashed (one holding
    lists); for what the detector derives from its settings on every frame."""
    cached = functools.lru_cache(maxsize=64)(fn)

    @functools.wraps(fn)
    def wrapper(*args):
        try:
            return cached(*args)
        except TypeError:  # unhashable arguments (fn's own TypeError comes again from here)
            return fn(*args)

    return wrapper
