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
better-scored one (several candidates of one split blob) are dropped. The per-candidate loops
(profile sampling and edge search, bar fits, centres, tips) are compiled kernels
(``ceilnav._detect_kernels``, numba); the lens mapping between them stays fitspace.py (mrcal).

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

import numpy as np

from ceilnav import _detect_kernels as _k
from ceilnav.camera import symmetric_arm_angle
from ceilnav.detect.candidates import Candidates
from ceilnav.detect.config import DetectorConfig
from ceilnav.detect.fitspace import FitSpace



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


def _finite(x: np.ndarray, fill: float) -> np.ndarray:
    """x with non-finite entries replaced by fill."""
    return np.where(np.isfinite(x), x, fill)


def refine(img: np.ndarray, sign: float, cand: Candidates, config: DetectorConfig,
           space: FitSpace) -> Refined:
    """Refine and verify candidates on a uint8 image; sign +1 for bright markers, -1 for dark."""
    if len(cand) == 0:
        z = np.zeros(0)
        return Refined(np.zeros((0, 2)), z, z, z, z, z, np.zeros(0, bool))
    img = np.ascontiguousarray(img, np.uint8)  # one compiled signature for the kernels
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
    s_len = 0.9 * W + 2.5  # from 0.5 px outside the midline to 0.4 W + 2 px outside the edge
    S = min(int(np.ceil(s_len.max() / SAMPLE_STEP_PX)) + 1, 25)  # samples every <= step, or 24 steps
    E, valid, lin, lout = _k.edge_points(img, float(sign), c, phi, W, L, int(T), int(S),
                                         float(config.min_contrast))  # (K, 4, 2, T, 2), (K, 4, 2, T)
    X = space.to_fit(E.reshape(-1, 2)).reshape(E.shape)
    n, off, cnt, ssr = _k.fit_bars(X, valid)  # (K, 2, 2), (K, 2, 2), (K, 2, 2), (K,)
    xc, u1, perp, det = _k.bar_centres(n, off)  # (K, 2), (K, 2), (K,), (K,)
    u2 = np.stack([-u1[:, 1], u1[:, 0]], -1)
    eps = 0.5
    raw = space.to_raw(np.concatenate([xc, xc + eps * u1, xc - eps * u1, xc + eps * u2,
                                       xc - eps * u2], 0)).reshape(5, K, 2)
    uv = raw[0]
    d1, d2 = (raw[1] - raw[2]) / (2 * eps), (raw[3] - raw[4]) / (2 * eps)  # raw arm directions
    theta = symmetric_arm_angle(d1, d2)  # the camera model's image angle of a cross
    # The edge profiles are not independent samples (the blur correlates neighbours, and the
    # sub-pixel edge estimator has a small bias), so the propagated sigma is inflated by a factor
    # measured on rendered frames: actual per-axis error / propagated sigma = 2.4 to 2.6 at
    # noise 1, 2 and 4 grey levels (docs/detector.md).
    scale, resid, sigma, width, r_min, r_max, n_in = _k.pass_scales(
        d1, d2, cnt, ssr, det, off, SIGMA_INFLATION, 0.6 * config.arm_length_px[1],
        config.width_ratio[0])
    # tips along each arm's midline
    R = min(int(np.ceil(np.max(r_max - r_min) / 0.5)) + 2, 64)  # tips: to about a pixel
    thr_t = _finite(0.5 * (lin + lout), 1e9)
    half, tfound, cont, tip_raw = _k.tip_profiles(img, float(sign), uv, theta, r_min, r_max,
                                                  int(R), thr_t)  # (K, 4) x 3, (K, 4, 2)
    # half-lengths compared in fit space, where the four arms are equal whatever the lens
    half_fit = np.linalg.norm(space.to_fit(tip_raw.reshape(-1, 2)).reshape(K, 4, 2) - xc[:, None], axis=-1)
    half_px = half_fit * scale[:, None]
    # cont: an arm that runs into something at least as bright as the marker (a bright cross on
    # a brighter light panel) has no tip: it never falls below the threshold out to r_max, inside
    # the image (so an arm cut by the border is not one); reach: a tip lost in a panel: the median
    hmed, n_agree, n_ends, reach = _k.arm_lengths(half_px, half, tfound, cont)
    length = 2 * hmed
    ok, score = _k.pass_checks(
        uv, theta, reach, n_in, cnt, resid, perp, off, width, hmed, n_agree, n_ends, int(T),
        img.shape, float(config.max_residual_px),
        float(np.deg2rad(4.0 if space.camera is not None else 8.0)), float(config.min_edge_fraction), tuple(map(float, config.width_px)),
        tuple(map(float, config.arm_length_px)), tuple(map(float, config.width_ratio)),
        float(config.border_margin_px))
    return Refined(uv, theta, sigma, score, width, length, ok)
