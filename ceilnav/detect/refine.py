"""Sub-pixel cross centres from the arm edges, and the checks that a candidate is a cross.

For every candidate (centre c, arm angle phi, width W, length L, raw pixels), all at once:

1. Side-edge profiles: along each of the 4 arms (direction d_k = phi + k pi/2) at T positions
   between the inner corner and the tip (kept clear of both by a margin), a profile across each
   side, from the arm's midline outward past the expected edge, sampled every <= 0.4 px (at most
   25 samples; bilinear).
   The edge point is the 50 % crossing between the inner level (first samples) and the outer level
   (last samples), linearly interpolated: unbiased for any symmetric blur. An edge point further
   than max(1.5 px, 0.2 W) from the median of its side of its arm is dropped (a cable or a panel
   corner in the profile: a centre or angle error moves a whole side, an outlier alone).
2. The edge points go to the fit space (fitspace.py) and are grouped into the two bars' four side
   lines. A bar is fitted as two parallel lines with a common normal n (smallest eigenvector of the
   pooled scatter about each line's mean): offsets c+ and c-, midline (c+ + c-)/2, width c+ - c-.
   Points further than max(3 sigma_MAD, 0.15) from their line are dropped and the fit redone (a cable
   across an arm, a light next to a tip); sigma_MAD is pooled over the cross, except for a bar
   that would keep under a quarter of its points, which uses its own. The centre is the
   intersection of the two midlines; the
   angle: the circular mean of 4 alpha of the two bars gives the arm directions in fit space,
   both are mapped to raw image directions (central differences of the back mapping) and combined
   as the camera model does (``camera.symmetric_arm_angle``: four-fold mean of the two arms' raw
   image angles; under a lens the two arms are not perpendicular in the raw image).
3. Tips: a profile along each arm's midline outward gives the half-length (50 % crossing). An arm
   whose profile never falls below the 50 % level out to its end (inside the image) runs into
   something at least as bright as the marker (a bright cross on a brighter light panel): it has
   no tip, but does not contradict.

Passes: the first from the rough candidate with half the profiles, then full passes around the
latest estimate; a candidate is final once a pass moved it by less than CONVERGED_PX, failed the
checks after the second pass, or is at least MORE_PASSES_BELOW_PX long after the second pass, or
after ``config.iterations`` passes. After the first pass, estimates within half an arm width of a
better-scored one (several candidates of one split blob) are dropped. A pass costs about the same
whatever the number of candidates (its numpy calls dominate), so passes, not candidates, are
what the time is made of.

A candidate is a cross when: enough side profiles give inlier edges, the fit residual is small, the
two bars are perpendicular and equally wide, at least 3 tips agree on the length (or 2, the other
two arms running into something brighter), width and length are in the configured ranges, and
all four tips are inside the image.

sigma_px: per-axis standard deviation of the centre from the residuals,
``var(midline) = s^2 / 4 (1/n+ + 1/n-)`` per bar, averaged over the two bars, in raw pixels, with
a floor of 0.005 px.
"""

from __future__ import annotations

from dataclasses import dataclass

import warnings

import cv2
import numpy as np

from ceilnav.angles import quarter_diff
from ceilnav.camera import symmetric_arm_angle
from ceilnav.detect.candidates import Candidates
from ceilnav.detect.config import DetectorConfig
from ceilnav.detect.fitspace import FitSpace

QUARTER = np.pi / 2


@dataclass
class Refined:
    """uv (K, 2), theta (K,), sigma_px (K,), score (K,), width (K,), length (K,), ok (K,) bool."""

    uv: np.ndarray
    theta: np.ndarray
    sigma_px: np.ndarray
    score: np.ndarray
    width: np.ndarray
    length: np.ndarray
    ok: np.ndarray


SIGMA_INFLATION = 2.5


def _sample(img: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Bilinear samples of img at points (..., 2) (x, y), as float."""
    shp = pts.shape[:-1]
    p = pts.reshape(-1, 2).astype(np.float32)
    n = len(p)
    cols = 4096  # a remap map is at most 32767 wide: one interleaved (rows, cols, 2) map
    rows = -(-n // cols)
    if rows > 1 or n == 0:
        buf = np.full((max(rows, 1) * cols, 2), -10.0, np.float32)
        buf[:n] = p
        p = buf
    if np.isnan(p).any():  # a degenerate candidate: sample far outside (BORDER_REPLICATE)
        p = np.where(np.isnan(p), np.float32(-10.0), p)
    out = cv2.remap(img, p.reshape(max(rows, 1) if rows > 1 else 1, -1, 2), None, cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(-1)[:n].reshape(shp).astype(np.float32)


def _first_crossing(f: np.ndarray, thr: np.ndarray):
    """Index (float) of the first fall of f (..., S) below thr (...,), and whether there is one."""
    below = f < thr[..., None]
    i = np.argmax(below, -1)
    found = below.any(-1) & (i > 0)
    i = np.maximum(i, 1)
    f1 = np.take_along_axis(f, (i - 1)[..., None], -1)[..., 0]
    f2 = np.take_along_axis(f, i[..., None], -1)[..., 0]
    den = np.where(np.abs(f1 - f2) < 1e-6, 1e-6, f1 - f2)
    frac = np.clip((f1 - thr) / den, 0, 1)
    return i - 1 + frac, found


def _nanmedian_rows(x: np.ndarray) -> np.ndarray:
    """(K,) lower median of each row of x (K, M) ignoring NaN; NaN for an all-NaN row."""
    fin = np.isfinite(x)
    cnt = fin.sum(1)
    srt = np.sort(np.where(fin, x, np.inf), 1)
    med = srt[np.arange(len(x)), np.maximum(cnt - 1, 0) // 2]
    return np.where(cnt > 0, med, np.nan)


def _finite(x: np.ndarray, fill: float) -> np.ndarray:
    """x with non-finite entries replaced by fill."""
    return np.where(np.isfinite(x), x, fill)


def _in_image(pts, shape, margin=0.0):
    h, w = shape
    return ((pts[..., 0] >= margin) & (pts[..., 0] <= w - 1 - margin)
            & (pts[..., 1] >= margin) & (pts[..., 1] <= h - 1 - margin))


def refine(img: np.ndarray, sign: float, cand: Candidates, config: DetectorConfig,
           space: FitSpace) -> Refined:
    """Refine and verify candidates on a uint8 image; sign +1 for bright markers, -1 for dark."""
    if len(cand) == 0:
        z = np.zeros(0)
        return Refined(np.zeros((0, 2)), z, z, z, z, z, np.zeros(0, bool))
    c = cand.centre.astype(float).copy()
    phi = cand.phi.astype(float).copy()
    W = np.clip(cand.width.astype(float), *config.width_px)
    L = np.clip(cand.length.astype(float), *config.arm_length_px)
    T = config.profiles_per_side
    n_it = max(1, config.iterations)
    parts = []
    for it in range(n_it):
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore", RuntimeWarning)
            # the first pass from the rough candidate only has to get close: half the profiles
            first = it == 0 < n_it - 1
            res = _pass(img, sign, c, phi, W, L, max(4, T // 2) if first else T, config, space)
        # a candidate is done after the last pass, or once a pass moved it by less than
        # CONVERGED_PX (another pass would sample the same profiles); hopeless ones are dropped
        hopeless = (res.score < 0.4 * config.min_edge_fraction) | ~np.isfinite(res.uv).all(1)
        if it == n_it - 1:
            done = np.ones(len(c), bool)
        elif it == 0:
            done = np.zeros(len(c), bool)
        else:  # converged, large, or failing the checks after a second pass: final
            done = ((np.hypot(*(res.uv - c).T) < CONVERGED_PX) | ~res.ok
                    | (res.length >= MORE_PASSES_BELOW_PX))
        parts.append(_take(res, done & ~hopeless if it < n_it - 1 else done))
        go = ~done & ~hopeless
        if it == 0:  # several candidates of one cross (a split blob) go on as one
            go &= ~_duplicates(res.uv, res.score, res.width, go)
        if not go.any():
            break
        c, phi = res.uv[go], res.theta[go]
        W = np.where(np.isfinite(res.width[go]), res.width[go], W[go]).clip(*config.width_px)
        L = np.where(np.isfinite(res.length[go]) & (res.length[go] > 0), res.length[go],
                     L[go]).clip(W * 1.5, None)
    return Refined(*(np.concatenate([getattr(p, f) for p in parts]) for f in _FIELDS))


# (2 bars, 2 lines, 2 halves): the arm and side of each half of each side line of a bar
_BAR_ARM = np.array([[[0, 2], [0, 2]], [[1, 3], [1, 3]]])
_BAR_SIDE = np.array([[[0, 1], [1, 0]], [[0, 1], [1, 0]]])

_FIELDS = ("uv", "theta", "sigma_px", "score", "width", "length", "ok")
CONVERGED_PX = 0.05
SAMPLE_STEP_PX = 0.4
# after the second pass only crosses shorter than this go on (the profiles of a small cross are
# few pixels long, so they depend more on where they are placed; larger ones moved < 0.02 px by a
# third pass on the benchmark's frames)
MORE_PASSES_BELOW_PX = 30.0


def _duplicates(uv: np.ndarray, score: np.ndarray, width: np.ndarray, live: np.ndarray):
    """(K,) True for live estimates within half an arm width of a live one with a higher score."""
    d = np.hypot(*(uv[:, None] - uv[None]).transpose(2, 0, 1))  # (K, K)
    order = np.lexsort((np.arange(len(uv)), -score))  # best first, ties by index
    rank = np.empty(len(uv), int)
    rank[order] = np.arange(len(uv))
    near = (d <= 0.5 * np.fmax(width[:, None], width[None])) & live[None] & live[:, None]
    return (near & (rank[None] < rank[:, None])).any(1)


def _take(r: Refined, k: np.ndarray) -> Refined:
    return Refined(*(getattr(r, f)[k] for f in _FIELDS))


def _pass(img, sign, c, phi, W, L, T, config: DetectorConfig, space: FitSpace) -> Refined:
    """One pass: edge profiles around the current estimate, line fits, tips and checks."""
    K = len(c)
    ang = phi[:, None] + QUARTER * np.arange(4)[None]  # (K, 4)
    D = np.stack([np.cos(ang), np.sin(ang)], -1)  # (K, 4, 2) arm directions
    N = np.stack([-D[..., 1], D[..., 0]], -1)  # (K, 4, 2) normals (+ side)
    sides = np.array([1.0, -1.0])
    m = 1.5 + 0.15 * W  # (K,) margin from inner corner and tip
    t0, t1 = W / 2 + m, np.maximum(L / 2 - m, W / 2 + m + 1.0)
    t = t0[:, None] + (t1 - t0)[:, None] * np.linspace(0, 1, T)[None]  # (K, T)
    s_len = 0.9 * W + 2.5  # from 0.5 px outside the midline to 0.4 W + 2 px outside the edge
    S = min(int(np.ceil(s_len.max() / SAMPLE_STEP_PX)) + 1, 25)  # samples every <= step, or 24 steps
    u = np.linspace(0, 1, S)
    s = (-0.5 * W + 0.5)[:, None] + s_len[:, None] * u[None]  # (K, S) offset from expected edge
    # points (K, 4 arms, 2 sides, T, S, 2)
    base = (c[:, None, None, None, :] + t[:, None, None, :, None] * D[:, :, None, None, :]
            + (sides[None, None, :, None, None] * (W / 2)[:, None, None, None, None])
            * N[:, :, None, None, :])
    out_dir = sides[None, None, :, None] * N[:, :, None, :]  # (K, 4, 2, 2) outward normal
    pts = base[:, :, :, :, None, :] + s[:, None, None, None, :, None] * out_dir[:, :, :, None, None, :]
    f = sign * _sample(img, pts)  # (K, 4, 2, T, S): marker high
    inner, outer = f[..., :3].mean(-1), f[..., -3:].mean(-1)
    amp = inner - outer
    idx, found = _first_crossing(f, 0.5 * (inner + outer))
    valid = found & (amp >= config.min_contrast) & _in_image(pts[..., 0, :], img.shape) \
        & _in_image(pts[..., -1, :], img.shape)
    step = (s_len / (S - 1))[:, None, None, None]
    s_edge = s[:, 0][:, None, None, None] + idx * step  # (K, 4, 2, T)
    # edge points far from the median of their side of their arm (a cable or a panel corner in
    # the profile) are dropped before the fit: a centre or angle error moves a side's edges
    # together, an outlier alone
    with np.errstate(all="ignore"):
        med = _nanmedian_rows(np.where(valid, s_edge, np.nan).reshape(K * 8, T)).reshape(K, 4, 2)
    valid &= np.abs(s_edge - med[..., None]) <= np.maximum(1.5, 0.2 * W)[:, None, None, None]
    E = base + s_edge[..., None] * out_dir[:, :, :, None, :]  # (K, 4, 2, T, 2) raw edge points
    X = space.to_fit(E.reshape(-1, 2)).reshape(E.shape)
    # group into bars b (arms b, b+2) and lines + / -
    # bar b, line + : arm b side +, arm b+2 side - ; line - : arm b side -, arm b+2 side +
    V = valid[:, _BAR_ARM, _BAR_SIDE].reshape(K, 2, 2, 2 * T)
    G = np.where(V[..., None], X[:, _BAR_ARM, _BAR_SIDE].reshape(K, 2, 2, 2 * T, 2), 0.0)
    w = V.astype(float)
    for it in range(3):
        cnt = w.sum(-1)  # (K, 2, 2)
        mean = np.einsum("kbli,kbliu->kblu", w, G) / np.maximum(cnt, 1)[..., None]  # (K, 2, 2, 2)
        dG = G - mean[..., None, :]
        C = np.einsum("kbli,kbliu,kbliv->kbuv", w, dG, dG)  # (K, 2, 2, 2) pooled scatter
        # unit normal per bar: the scatter's minor axis, closed form for a symmetric 2x2
        ang_major = 0.5 * np.arctan2(2 * C[..., 0, 1], C[..., 0, 0] - C[..., 1, 1])  # (K, 2)
        n = np.stack([-np.sin(ang_major), np.cos(ang_major)], -1)  # (K, 2, 2)
        off = np.einsum("kbu,kblu->kbl", n, mean)  # (K, 2, 2) line offsets
        flip = off[..., 0] < off[..., 1]
        n = np.where(flip[..., None], -n, n)
        off = np.where(flip[..., None], -off, off)
        r = np.einsum("kbu,kbliu->kbli", n, G) - off[..., None]
        if it == 2:
            break
        # points beyond 3 sigma_MAD (pooled over the cross) are dropped, except that a bar left
        # with under a quarter of its points (tilted by an outlier, e.g. a cable across an edge)
        # uses its own spread instead of losing everything against the other bar's
        ra = np.where(w > 0, np.abs(r), np.nan)
        with np.errstate(all="ignore"):
            mad = 1.4826 * _nanmedian_rows(ra.reshape(K, -1))
            mad_bar = 1.4826 * _nanmedian_rows(ra.reshape(K * 2, -1)).reshape(K, 2)
        thr = np.repeat(np.maximum(3 * _finite(mad, 1.0), 0.15)[:, None], 2, 1)
        kept = (V & (np.abs(r) < thr[:, :, None, None])).sum((2, 3))
        weak = kept < 0.25 * np.maximum(V.sum((2, 3)), 1)
        thr = np.where(weak, np.maximum(3 * _finite(mad_bar, 1.0), 0.15), thr)
        w = (V & (np.abs(r) < thr[:, :, None, None])).astype(float)
    cnt = w.sum(-1)  # (K, 2, 2)
    mid = off.mean(-1)  # (K, 2)
    width_fit = off[..., 0] - off[..., 1]  # (K, 2)
    det = n[:, 0, 0] * n[:, 1, 1] - n[:, 0, 1] * n[:, 1, 0]
    det = np.where(np.abs(det) < 1e-9, 1e-9, det)
    xc = np.stack([(mid[:, 0] * n[:, 1, 1] - mid[:, 1] * n[:, 0, 1]) / det,
                   (n[:, 0, 0] * mid[:, 1] - n[:, 1, 0] * mid[:, 0]) / det], -1)  # (K, 2)
    alpha = np.arctan2(n[..., 0], -n[..., 1])  # (K, 2) bar directions in fit space
    perp = np.abs(quarter_diff(alpha[:, 0], alpha[:, 1]))
    a_mean = np.angle(np.exp(4j * alpha).sum(1)) / 4
    u1 = np.stack([np.cos(a_mean), np.sin(a_mean)], -1)
    u2 = np.stack([-u1[:, 1], u1[:, 0]], -1)
    eps = 0.5
    raw = space.to_raw(np.concatenate([xc, xc + eps * u1, xc - eps * u1, xc + eps * u2,
                                       xc - eps * u2], 0)).reshape(5, K, 2)
    uv = raw[0]
    d1, d2 = (raw[1] - raw[2]) / (2 * eps), (raw[3] - raw[4]) / (2 * eps)  # raw arm directions
    theta = symmetric_arm_angle(d1, d2)  # the camera model's image angle of a cross
    scale = np.sqrt(np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]))  # raw px per fit unit
    resid = np.sqrt((w * r * r).sum((1, 2, 3)) / np.maximum(w.sum((1, 2, 3)), 1)) * scale
    var_mid = 0.25 * (resid[:, None] / scale[:, None]) ** 2 * (1 / np.maximum(cnt[..., 0], 1)
                                                              + 1 / np.maximum(cnt[..., 1], 1))
    sigma = np.sqrt(var_mid.mean(1) / np.maximum(np.abs(det), 0.5)) * scale
    # The edge profiles are not independent samples (the blur correlates neighbours, and the
    # sub-pixel edge estimator has a small bias), so the propagated sigma is inflated by a factor
    # measured on rendered frames: actual per-axis error / propagated sigma = 2.4 to 2.6 at
    # noise 1, 2 and 4 grey levels (docs/detector.md).
    sigma = np.hypot(SIGMA_INFLATION * sigma, 0.005)
    width = width_fit.mean(1) * scale
    # tips along each arm's midline
    ang2 = theta[:, None] + QUARTER * np.arange(4)[None]
    D2 = np.stack([np.cos(ang2), np.sin(ang2)], -1)
    r_max = np.minimum(0.6 * config.arm_length_px[1], 0.6 * width / config.width_ratio[0])
    width = _finite(width, 0.0)
    r_min = 0.5 * width + 1.0
    r_max = _finite(np.maximum(r_max, r_min + 1.0), 2.0)
    R = min(int(np.ceil(np.max(r_max - r_min) / 0.5)) + 2, 64)  # tips: to about a pixel
    rr = r_min[:, None] + (r_max - r_min)[:, None] * np.linspace(0, 1, R)[None]  # (K, R)
    tp = uv[:, None, None, :] + rr[:, None, :, None] * D2[:, :, None, :]  # (K, 4, R, 2)
    ft = sign * _sample(img, tp)
    vin = np.where(valid, inner, np.nan).reshape(K, -1)
    vout = np.where(valid, outer, np.nan).reshape(K, -1)
    with np.errstate(all="ignore"):
        lin, lout = _nanmedian_rows(vin), _nanmedian_rows(vout)
    thr_t = _finite(0.5 * (lin + lout), 1e9)
    ti, tfound = _first_crossing(ft, np.broadcast_to(thr_t[:, None], (K, 4)))
    half = r_min[:, None] + ti * ((r_max - r_min) / (R - 1))[:, None]
    tip_raw = uv[:, None, :] + half[..., None] * D2  # (K, 4, 2)
    tfound &= _in_image(tip_raw, img.shape)
    # half-lengths compared in fit space, where the four arms are equal whatever the lens
    half_fit = np.linalg.norm(space.to_fit(tip_raw.reshape(-1, 2)).reshape(K, 4, 2) - xc[:, None], axis=-1)
    half_px = half_fit * scale[:, None]
    hmed = _finite(_nanmedian_rows(np.where(tfound, half_px, np.nan)), 0.0)
    agree = tfound & (np.abs(half_px - hmed[:, None]) <= 0.12 * hmed[:, None] + 1.5)
    # an arm that runs into something at least as bright as the marker (a bright cross on a
    # brighter light panel) has no tip: it never falls below the threshold out to r_max, inside
    # the image (so an arm cut by the border is not one)
    cont = ~(ft < thr_t[:, None, None]).any(-1) & _in_image(tp[:, :, -1], img.shape)
    length = 2 * hmed
    hmed_raw = _finite(_nanmedian_rows(np.where(tfound, half, np.nan)), 0.0)
    # checks
    frac = w.sum((1, 2, 3)) / (8 * T)
    ok = (frac >= config.min_edge_fraction) & (cnt.min((1, 2)) >= 3)
    ok &= resid <= config.max_residual_px
    ok &= perp <= np.deg2rad(4.0 if space.camera is not None else 8.0)
    wr = width_fit[:, 0] / np.where(width_fit[:, 1] == 0, 1e-9, width_fit[:, 1])
    ok &= (wr > 0.8) & (wr < 1.25)
    n_agree = agree.sum(1)
    ok &= (n_agree >= 3) | ((n_agree == 2) & ((agree | cont).sum(1) == 4))
    lo_w, hi_w = config.width_px
    ok &= (width >= 0.8 * lo_w) & (width <= 1.2 * hi_w)
    ok &= (length >= config.arm_length_px[0]) & (length <= config.arm_length_px[1])
    ratio = width / np.maximum(length, 1e-9)
    ok &= (ratio >= config.width_ratio[0]) & (ratio <= config.width_ratio[1])
    reach = np.where(tfound, half, hmed_raw[:, None])  # a tip lost in a panel: the median
    tips = uv[:, None, :] + (reach[..., None] + config.border_margin_px) * D2
    ok &= _in_image(tips, img.shape).all(1)
    ok &= np.isfinite(uv).all(1)
    score = frac * (agree | cont).sum(1) / 4
    return Refined(uv, theta, sigma, score, width, length, ok)
