"""Cross candidates: where a cross may be, roughly (centre, arm angle, width, length).

On an image where the markers are bright (a dark-polarity image is inverted first), reduced by
``config.scale`` (box average):

1. white top-hat ``I - open(I, K)`` with a square K of 1.5 x the widest arm + 1: no cross fits
   in it (a cross at 45 degrees holds a square of sqrt(2) W at its centre), so crosses, lines and
   small blobs keep their contrast while light panels, walls and anything wider vanish, with the
   lighting gradient and vignetting under them; a cross touching a panel comes out cut free
   of it (a bright cross on a brighter panel loses the part on the panel);
2. threshold ``top-hat > threshold_offset``, opening with a square of 0.6 x the smallest arm
   width: tile-grid lines and cables thinner than that vanish (``binary_open``: the true opening,
   which for an even square OpenCV's ``MORPH_OPEN`` is not: it moves the mask one pixel right
   and down);
3. blobs (8-connected, from the mask's runs in one compiled call): one of cross size, square
   bounding box (a cross is symmetric under a quarter turn) and cross shape is a candidate. Any
   other one with something as thick as a cross centre in it (a cross crossed by a cable or tile
   lines wider than the opening, or joined to a fixture) is split at full resolution: openings
   with 0.6 x its own widest width and with 0.85 x the smallest arm width, and the blob at half
   its top-hat contrast (the blurred bridge to a dimmer fixture breaks); the parts of cross shape
   are candidates (duplicates are suppressed after refinement).

For each candidate: the deepest point of the blob (distance transform), and the arm angle as a
circular mean of 4 phi over its pixels
(weights r^2; a cross's second moments are isotropic and tell nothing). The width and length come
from the area ``A = 2 L W - W^2`` and the extent along the arms. Refinement (refine.py) does the rest.

The blob work is compiled (``ceilnav.detect._kernels``). At full resolution (scale 1) everything
after the image-wide top-hat, threshold and opening (OpenCV's, vectorised) is one call,
``candidate_search``: ``mask_blobs`` scans the mask for runs (8 zero bytes at a time), labels them
by union-find (8-connected) and gives every blob of cross extent its box, pixel count, pixels,
distances (the exact values of ``cv2.distanceTransform(DIST_L2, 5)``) and, for a
lone-cross-shaped blob only, its estimate; ``split_estimates`` splits the others
(``_kernels.binary_open``, bit for bit this module's ``binary_open``;
``component_estimates`` labels the opened masks and estimates their parts of cross size;
``half_level_mask`` gives the half-contrast mask). The candidates are those of the plain Python
loop with OpenCV openings and labelling that is the kernels' specification, in the same order
(tests/test_detect_search.py). Dark markers take the black-hat ``close(I) - I``, which is the
top-hat of the inverted image, without inverting it. At scale > 1 the blob loop stays in Python
(the split needs a full-resolution top-hat around the blob).

Example:
    >>> import numpy as np, cv2
    >>> img = np.full((120, 160), 200, np.uint8)
    >>> cv2.rectangle(img, (60, 55), (100, 63), 40, -1); cv2.rectangle(img, (76, 39), (84, 79), 40, -1)
    ... # doctest: +ELLIPSIS
    array(...)
    >>> from ceilnav.detect.config import DetectorConfig
    >>> c = find_candidates(255 - img, DetectorConfig(arm_length_px=(30, 60)))
    >>> c.centre.tolist(), c.width.tolist(), c.length.tolist()  # a symmetric blob: its centre
    ([[80.0, 59.0]], [9.0], [41.0])
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import cv2
import numpy as np

from ceilnav.detect import _kernels as _k
from ceilnav.detect.config import DetectorConfig, per_config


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


@dataclass(frozen=True)
class SearchParams:
    """What the candidate search derives from a DetectorConfig (``search_params``), in the
    reduced image's pixels: scale s; the smallest arm width; the blob area and extent limits;
    the plausible size limits (L, W and W / L ranges); the structuring elements of the top-hat
    and the mask's opening; the full-resolution opening size of a split."""

    s: int
    Wmin: float
    a_lo: float
    a_hi: float
    side_lo: float
    side_hi: float
    lim: tuple
    k_top: np.ndarray
    k_open: np.ndarray
    k2_f: int


@per_config
def search_params(config: DetectorConfig) -> SearchParams:
    """The candidate search's parameters for a config (computed once per config)."""
    s = config.scale
    Lmin, Lmax = config.arm_length_px[0] / s, config.arm_length_px[1] / s
    Wmin, Wmax = config.width_px[0] / s, config.width_px[1] / s
    rlo, rhi = config.width_ratio
    return SearchParams(
        s, Wmin,
        a_lo=float(0.5 * max(_cross_area(Lmin, rlo), Wmin * (2 * Lmin - Wmin))),
        a_hi=float(1.6 * min(_cross_area(Lmax, rhi), Wmax * (2 * Lmax - Wmax))),
        side_lo=float(0.55 * Lmin), side_hi=float(1.5 * Lmax),
        lim=(0.6 * Lmin, 1.4 * Lmax, 0.6 * Wmin, 1.5 * Wmax, 0.6 * rlo, 1.5 * rhi),
        # a square no cross fits in (a 45-degree cross holds a sqrt(2) W square)
        k_top=_rect(int(np.ceil(1.5 * Wmax + 1)) | 1),
        # 0.6 x the smallest arm width: tile-grid lines and cables thinner than that vanish
        k_open=_rect(max(2, int(round(0.6 * Wmin)))),
        k2_f=max(3, int(round(0.85 * config.width_px[0]))))


def find_candidates(image: np.ndarray, config: DetectorConfig, polarity: int = 1) -> Candidates:
    """Candidates in a uint8 image (h, w) whose markers are brighter (polarity +1) or darker (-1)
    than the ceiling."""
    sp = search_params(config)
    s, Wmin, lim, k2_f = sp.s, sp.Wmin, sp.lim, sp.k2_f
    a_lo, a_hi, side_lo, side_hi = sp.a_lo, sp.a_hi, sp.side_lo, sp.side_hi
    thr = float(config.threshold_offset)
    if s == 1:
        top, mask = _top_hat_mask(image, polarity, sp, thr)
        arr = _k.candidate_search(mask, top, a_lo, side_lo, a_hi, side_hi, 0.5 * Wmin, k2_f,
                                  lim)
        return Candidates(arr[:, :2].copy(), arr[:, 2].copy(), arr[:, 3].copy(),
                          arr[:, 4].copy())
    bright = image if polarity > 0 else cv2.bitwise_not(image, dst=_buffers(image.shape, 1)[0])
    full_h, full_w = bright.shape
    kt_f = int(np.ceil(1.5 * config.width_px[1] + 1)) | 1
    top, mask = _top_hat_mask(_reduce(bright, s), 1, sp, thr)
    out = []
    for roi, dt, dmax, area, est, x, y in _blobs(mask, a_lo, side_lo, a_hi, side_hi):
        bh, bw = roi.shape
        if dmax < 0.5 * Wmin:  # nothing in it is as thick as a cross's centre (0.71 W)
            continue
        # a lone cross has a square bounding box (it is symmetric under a quarter turn): the
        # blobs that _blobs estimated
        if est[0] == est[0]:
            e = (est[0] + x, est[1] + y, est[2], est[3], est[4])
            if _plausible(e, lim):
                out.append(e)
                continue
        # not a lone cross: a cross crossed by a cable or tile lines, several merged, or
        # nothing. Split it at full resolution, around the blob.
        X0, Y0 = max(0, x * s - kt_f), max(0, y * s - kt_f)
        X1, Y1 = min(full_w, (x + bw) * s + kt_f), min(full_h, (y + bh) * s + kt_f)
        sub = cv2.morphologyEx(bright[Y0:Y1, X0:X1], cv2.MORPH_TOPHAT, _rect(kt_f))
        _, m = cv2.threshold(sub, thr, 1, cv2.THRESH_BINARY)
        near = np.zeros_like(m)
        near[y * s - Y0:(y + bh) * s - Y0, x * s - X0:(x + bw) * s - X0] = cv2.resize(
            roi, (bw * s, bh * s), interpolation=cv2.INTER_NEAREST)
        m &= cv2.dilate(near, _rect(2 * s + 1))
        for e in _k.split_estimates(m, _dist(m), sub, k2_f, s * s * a_lo, s * s * a_hi,
                                    s * side_lo, s * side_hi).tolist():
            e = ((e[0] + X0 + 0.5) / s - 0.5, (e[1] + Y0 + 0.5) / s - 0.5, e[2], e[3] / s,
                 e[4] / s)
            if _plausible(e, lim):
                out.append(e)
    if not out:
        z = np.zeros(0)
        return Candidates(np.zeros((0, 2)), z, z, z)
    arr = np.array(out)
    # back to full-resolution pixel coordinates (pixel centres at integers)
    centre = (arr[:, :2] + 0.5) * s - 0.5
    return Candidates(centre, arr[:, 2], arr[:, 3] * s, arr[:, 4] * s)


def _top_hat_mask(image: np.ndarray, polarity: int, sp: SearchParams, thr: float) -> tuple:
    """(top-hat, candidate mask) of a uint8 image (h, w), both (h, w) uint8 in this thread's
    reused buffers: the white top-hat ``I - open(I)`` of bright markers or, for dark ones, the
    black-hat ``close(I) - I`` (the top-hat of the inverted image, without inverting it), with
    the square sp.k_top; the mask: the top-hat above thr, opened with sp.k_open (tile-grid lines
    and cables thinner than 0.6 x the smallest arm width vanish)."""
    bg, top, above, mask = _buffers(image.shape, 4)
    if polarity > 0:
        cv2.subtract(image, cv2.morphologyEx(image, cv2.MORPH_OPEN, sp.k_top, dst=bg), dst=top)
    else:
        cv2.subtract(cv2.morphologyEx(image, cv2.MORPH_CLOSE, sp.k_top, dst=bg), image, dst=top)
    cv2.threshold(top, thr, 1, cv2.THRESH_BINARY, dst=above)
    binary_open(above, sp.k_open, dst=mask, tmp=bg)
    return top, mask


def binary_open(m: np.ndarray, kernel: np.ndarray, dst=None, tmp=None) -> np.ndarray:
    """The opening of a 0/1 uint8 mask (h, w) by a k x k kernel, not moved: erosion anchored at
    (a, a), a = k // 2 (OpenCV's), then dilation at the reflected anchor (k - 1 - a, k - 1 - a).
    ``cv2.morphologyEx(MORPH_OPEN)`` dilates at the same anchor as it erodes, which for an even k
    moves the result by one pixel right and down, and every candidate with it. dst, tmp: (h, w)
    uint8 outputs to reuse (tmp is overwritten).

    Example:
        >>> m = np.zeros((8, 8), np.uint8); m[2:6, 3:5] = 1
        >>> bool((binary_open(m, np.ones((2, 2), np.uint8)) == m).all())
        True
    """
    k = kernel.shape[0]
    a, b = k // 2, k - 1 - k // 2
    if a == b:
        return cv2.morphologyEx(m, cv2.MORPH_OPEN, kernel, dst=dst)
    eroded = cv2.erode(m, kernel, dst=tmp, anchor=(a, a))
    return cv2.dilate(eroded, kernel, dst=dst, anchor=(b, b))


_BUFFERS = threading.local()


def _buffers(shape, n: int) -> list:
    """n uint8 images of this shape, the same ones on this thread's later calls (per shape and
    count; at most 8 kept). Fresh 0.3 MB arrays per 640x480 frame come from mmap and are faulted
    in and zeroed page by page, which cost about as much as the work on them."""
    cache = getattr(_BUFFERS, "images", None)
    if cache is None:
        cache = _BUFFERS.images = {}
    key = (tuple(shape), n)
    if key not in cache:
        if len(cache) >= 8:
            cache.clear()
        cache[key] = [np.empty(shape, np.uint8) for _ in range(n)]
    return cache[key]


def _plausible(e, lim) -> bool:
    """``_kernels._plausible``: an estimate (cx, cy, phi, W, L) of plausible size."""
    W, L = e[3], e[4]
    return lim[0] <= L <= lim[1] and lim[2] <= W <= lim[3] and lim[4] <= W / L <= lim[5]


def _blobs(mask: np.ndarray, a_lo: float, side_lo: float, a_hi: float = np.inf,
           side_hi: float = np.inf):
    """(roi 0/1, dt, deepest dt, area, estimate, x, y) of each 8-connected blob of a 0/1 mask with
    at least this area (pixels) and extent; the estimate (NaN otherwise) of those with at most
    a_hi pixels, a bounding box within side_hi and square to a factor 1.67 (what a lone cross
    looks like).

    One compiled call (``_kernels.mask_blobs``): the mask's runs, labelled by union-find
    (8-connected), give each blob's box and pixels; then its distances (``_dist``) and
    ``blob_estimate`` (ROI coordinates). Blobs in reverse raster order of their first pixel, the
    order of the outer outlines of ``cv2.findContours`` (the specification's: the same candidates
    in the same order).
    """
    mask = np.ascontiguousarray(mask, np.uint8)
    box, est, dmax, roi_flat, dt_flat, off = _k.mask_blobs(mask, float(a_lo), float(side_lo),
                                                           float(a_hi), float(side_hi))
    off, est, dmax = off.tolist(), est.tolist(), dmax.tolist()
    for i, (x, y, bw, bh, area) in reversed(list(enumerate(box.tolist()))):
        roi = roi_flat[off[i]:off[i + 1]].reshape(bh, bw)  # (bh, bw)
        dt = dt_flat[off[i]:off[i + 1]].reshape(bh, bw)  # (bh, bw)
        yield roi, dt, dmax[i], area, tuple(est[i]), x, y


def _reduce(img: np.ndarray, s: int) -> np.ndarray:
    """img reduced by an integer factor s (box average, INTER_AREA): by halvings when s is a power
    of 2 (OpenCV's fast path; the rounding of each step differs by at most one grey level from a
    single s x s average, 6 times faster at s = 4)."""
    h, w = img.shape
    if s & (s - 1) == 0 and h % s == 0 and w % s == 0:
        while s > 1:
            h, w, s = h // 2, w // 2, s // 2
            img = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
        return img
    return cv2.resize(img, (w // s, h // s), interpolation=cv2.INTER_AREA)


def _dist(m: np.ndarray) -> np.ndarray:
    """Euclidean distance (5x5 mask) of each pixel of a 0/1 mask to the nearest 0 outside it."""
    p = cv2.copyMakeBorder(m, 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=0)
    return cv2.distanceTransform(p, cv2.DIST_L2, 5)[1:-1, 1:-1]


def _rect(k: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_RECT, (int(k), int(k)))
