"""Cross candidates: where a cross may be, roughly (centre, arm angle, width, length).

On an image where the markers are bright (a dark-polarity image is inverted first), reduced by
``config.scale``:

1. adaptive threshold: marker where ``I > local_mean + threshold_offset``, the mean over a window
   about one arm length wide (a lighting gradient or vignetting moves the mean, not the decision);
2. opening with a square of 0.6 x the smallest arm width: tile-grid lines and cables thinner
   than that vanish, so a cross touching them is cut free;
3. connected components; a component of cross size and shape is a candidate. Any other large one
   (a cross touching a bright light panel in bright polarity, or a cable or tile line wider than
   the first opening) is cleaned in its bounding box: an opening with 0.85 x the smallest arm
   width cuts the wider lines; holes are filled (a panel thresholds as a ring: its inside is its
   own local mean) and an opening with a kernel wider than the widest arm keeps only the panels,
   which are removed (dilated by one pixel); what is left is split again.

For each candidate: the deepest point of the blob (distance transform), and the arm angle as a
circular mean of 4 phi over its pixels
(weights r^2; a cross's second moments are isotropic and tell nothing). The width and length come
from the area ``A = 2 L W - W^2`` and the extent along the arms. Refinement (refine.py) does the rest.

Example:
    >>> import numpy as np, cv2
    >>> img = np.full((120, 160), 200, np.uint8)
    >>> cv2.rectangle(img, (60, 55), (100, 63), 40, -1); cv2.rectangle(img, (76, 39), (84, 79), 40, -1)
    ... # doctest: +ELLIPSIS
    array(...)
    >>> from ceilnav.detect.config import DetectorConfig
    >>> c = find_candidates(255 - img, DetectorConfig(arm_length_px=(30, 60)))
    >>> len(c), bool(np.abs(c.centre - [80, 59]).max() <= 1.0)  # rough: refine.py does the rest
    (1, True)
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ceilnav.detect.config import DetectorConfig


@dataclass
class Candidates:
    """centre (K, 2) raw pixels, phi (K,) arm angle in [0, pi/2), width (K,), length (K,) pixels."""

    centre: np.ndarray
    phi: np.ndarray
    width: np.ndarray
    length: np.ndarray

    def __len__(self):
        return len(self.phi)


def _cross_area(L, r):
    return L * L * (2 * r - r * r)


def find_candidates(bright: np.ndarray, config: DetectorConfig) -> Candidates:
    """Candidates in a uint8 image where markers are brighter than the ceiling."""
    s = config.scale
    img = bright
    if s > 1:
        h, w = bright.shape
        img = cv2.resize(bright, (w // s, h // s), interpolation=cv2.INTER_AREA)
    Lmin, Lmax = config.arm_length_px[0] / s, config.arm_length_px[1] / s
    Wmin, Wmax = config.width_px[0] / s, config.width_px[1] / s
    rlo, rhi = config.width_ratio
    block = int(np.clip(round(Lmax), 15, 255)) | 1
    mask = cv2.adaptiveThreshold(img, 255, cv2.ADAPTIVE_THRESH_MEAN_C, cv2.THRESH_BINARY, block,
                                 -float(config.threshold_offset))
    k = max(2, int(round(0.6 * Wmin)))
    mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, _rect(k))
    a_lo = 0.5 * max(_cross_area(Lmin, rlo), Wmin * (2 * Lmin - Wmin))
    a_hi = 1.6 * min(_cross_area(Lmax, rhi), Wmax * (2 * Lmax - Wmax))
    side_lo, side_hi = 0.55 * Lmin, 1.5 * Lmax
    k2 = max(k + 1, int(round(0.85 * Wmin)))  # second opening, for blobs that are not crosses
    kb = int(np.ceil(1.4 * Wmax)) | 1  # wider than any arm: what survives it is a panel

    def plausible(e):
        W, L = e[3], e[4]
        return (0.6 * Lmin <= L <= 1.4 * Lmax and 0.6 * Wmin <= W <= 1.5 * Wmax
                and 0.6 * rlo <= W / L <= 1.5 * rhi)

    out = []
    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    big = np.flatnonzero((stats[:, 4] >= a_lo) & (np.maximum(stats[:, 2], stats[:, 3]) >= side_lo))
    for i in big[big > 0]:
        x, y, bw, bh, area = stats[i]
        roi = lab[y:y + bh, x:x + bw] == i
        if area <= a_hi and max(bw, bh) <= side_hi:
            e = _estimate(roi, x, y)
            if plausible(e):
                out.append(e)
                continue
        # not a lone cross: a cross merged with a panel, a cable or tile lines, or nothing
        m = cv2.morphologyEx(roi.astype(np.uint8), cv2.MORPH_OPEN, _rect(k2))
        if kb < min(bw, bh):
            # a panel thresholds as a ring (its inside is its own local mean): fill, then find it
            solid = np.zeros_like(m)
            cs, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
            cv2.drawContours(solid, cs, -1, 1, -1)
            wide = cv2.morphologyEx(solid, cv2.MORPH_OPEN, _rect(kb))
            if wide.any():
                m &= ~cv2.dilate(wide, np.ones((3, 3), np.uint8)) & 1
                m = cv2.morphologyEx(m, cv2.MORPH_OPEN, _rect(k))
        n2, lab2, st2, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
        for j in range(1, n2):
            x2, y2, bw2, bh2, a2 = st2[j]
            if 0.6 * a_lo <= a2 <= a_hi and side_lo * 0.7 <= max(bw2, bh2) <= side_hi:
                e = _estimate(lab2[y2:y2 + bh2, x2:x2 + bw2] == j, x + x2, y + y2)
                if plausible(e):
                    out.append(e)
    if not out:
        z = np.zeros(0)
        return Candidates(np.zeros((0, 2)), z, z, z)
    arr = np.array(out)
    # back to full-resolution pixel coordinates (pixel centres at integers)
    centre = (arr[:, :2] + 0.5) * s - 0.5
    return Candidates(centre, arr[:, 2], arr[:, 3] * s, arr[:, 4] * s)


def _rect(k: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_RECT, (int(k), int(k)))


def _estimate(roi: np.ndarray, x0: int, y0: int):
    """(cx, cy, phi, W, L) of a blob given as a boolean ROI at offset (x0, y0)."""
    ys, xs = np.nonzero(roi)
    # centre: the deepest point of the blob (a cross's centre is 0.71 W from the background, its
    # arms 0.5 W), robust to an arm trimmed by a panel or a cable stub, unlike the centroid
    m = np.pad(roi.astype(np.uint8), 1)
    dt = cv2.distanceTransform(m, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)[1:-1, 1:-1]
    top = dt >= dt.max() - 0.5
    ty, tx = np.nonzero(top)
    cx, cy = tx.mean(), ty.mean()
    dx, dy = xs - cx, ys - cy
    r2 = dx * dx + dy * dy
    z = np.sum(r2 * np.exp(4j * np.arctan2(dy, dx)))
    phi = (np.angle(z) / 4) % (np.pi / 2)
    c, s = np.cos(phi), np.sin(phi)
    u, v = np.abs(c * dx + s * dy), np.abs(-s * dx + c * dy)
    L = float(np.max(np.maximum(u, v))) * 2 + 1
    A = float(len(xs))
    W = L - np.sqrt(max(L * L - A, 0.0))
    return cx + x0, cy + y0, phi, W, L
