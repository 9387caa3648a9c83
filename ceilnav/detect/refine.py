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
better-scored one (several candidates of one split blob) are dropped. A pass is three compiled
calls (``ceilnav.detect._kernels``, numba): ``pass_fit`` (profile sampling and edge search, the
raw -> fit table, bar fits, centre) and ``pass_finish`` (angle, scales, tips, checks), around
fitspace.py's exact fit -> raw mapping (mrcal.project) of the centre and of the points 0.5 fit
units either side of it along each arm, then ``pass_update`` (which candidates are final, and what
the others start the next pass from). The result lists the candidates by the pass that finished
them, then in candidate order. A profile samples its first and last 3 points (the
levels), then only up to its first sample below the 50 % level (the rest would not be used).

A candidate is a cross when: enough side profiles give inlier edges, the fit residual is small, the
two bars are perpendicular and equally wide, at least 3 tips agree on the length (or 2, the other
two arms running into something brighter), width and length are in the configured ranges, and
all four tips are inside the image.

sigma_px: per-axis standard deviation of the centre from the residuals,
``var(midline) = s^2 / 4 (1/n+ + 1/n-)`` per bar, averaged over the two bars, in raw pixels, with
a floor of 0.005 px.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ceilnav.detect import _kernels as _k
from ceilnav.detect.candidates import Candidates
from ceilnav.detect.config import DetectorConfig, per_config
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


def refine(img: np.ndarray, sign: float, cand: Candidates, config: DetectorConfig,
           space: FitSpace) -> Refined:
    """Refine and verify candidates on a uint8 image; sign +1 for bright markers, -1 for dark."""
    K0 = len(cand)
    if K0 == 0:
        z = np.zeros(0)
        return Refined(np.zeros((0, 2)), z, z, z, z, z, np.zeros(0, bool))
    img = np.ascontiguousarray(img, np.uint8)  # one compiled signature for the kernels
    w_lo, w_hi = config.width_px
    l_lo, l_hi = config.arm_length_px
    c = np.ascontiguousarray(cand.centre, float)
    phi = np.ascontiguousarray(cand.phi, float)
    W = np.minimum(np.maximum(cand.width.astype(float), w_lo), w_hi)  # np.clip, without its overhead
    L = np.minimum(np.maximum(cand.length.astype(float), l_lo), l_hi)
    T = config.profiles_per_side
    n_it = max(1, config.iterations)
    checks = _checks(config, space.camera is not None)
    # the final candidates, by the pass that finished them, then in candidate order
    out, out_ok, n_out = np.empty((K0, 7)), np.empty(K0, bool), np.zeros(1, np.int64)
    for it in range(n_it):
        # the first pass from the rough candidate only has to get close: half the profiles
        T_it = max(4, T // 2) if it == 0 < n_it - 1 else T
        res = _pass(img, sign, c, phi, W, L, T_it, config, space, checks)
        # final after the last pass, or once a pass moved it by less than CONVERGED_PX (another
        # pass would sample the same profiles); hopeless ones are dropped (pass_update)
        c, phi, W, L = _k.pass_update(
            it, n_it, c, phi, W, L, *res, out, out_ok, n_out, 0.4 * config.min_edge_fraction,
            CONVERGED_PX, MORE_PASSES_BELOW_PX, w_lo, w_hi)
        if len(c) == 0:
            break
    n = int(n_out[0])
    return Refined(out[:n, :2], out[:n, 2], out[:n, 3], out[:n, 4], out[:n, 5], out[:n, 6],
                   out_ok[:n])


CONVERGED_PX = 0.05
SAMPLE_STEP_PX = 0.4
# after the second pass only crosses shorter than this go on (the profiles of a small cross are
# few pixels long, so they depend more on where they are placed; larger ones moved < 0.02 px by a
# third pass on the benchmark's frames)
MORE_PASSES_BELOW_PX = 30.0


@per_config
def _checks(config: DetectorConfig, with_camera: bool) -> tuple:
    """``pass_finish``'s arguments after T: the sigma inflation, the tip profiles' reach and the
    checks' limits (refine.py's docstring); computed once per config."""
    return (SIGMA_INFLATION, 0.6 * config.arm_length_px[1], float(config.width_ratio[0]),
            float(config.max_residual_px), float(np.deg2rad(4.0 if with_camera else 8.0)),
            float(config.min_edge_fraction), tuple(map(float, config.width_px)),
            tuple(map(float, config.arm_length_px)), tuple(map(float, config.width_ratio)),
            float(config.border_margin_px))


def _pass(img, sign, c, phi, W, L, T, config: DetectorConfig, space: FitSpace, checks):
    """One pass: edge profiles around the current estimate, line fits, tips and checks.

    Two compiled calls (``_kernels.pass_fit``: profiles, raw -> fit table, bar fits,
    centre; ``pass_finish``: angle, scales, tips, checks) around the exact fit -> raw mapping of
    the centre and of two points either side of it along each arm (``FitSpace.to_raw``, mrcal).
    Returns ``pass_finish``'s uv (K, 2), theta, sigma, score, width, length (K,), ok (K,).
    """
    # profiles from 0.5 px outside the midline to 0.4 W + 2 px outside the edge (0.9 W + 2.5),
    # samples every <= SAMPLE_STEP_PX, or 24 steps
    S = min(math.ceil((0.9 * float(W.max()) + 2.5) / SAMPLE_STEP_PX) + 1, 25)
    P, xc, perp, det, off, cnt, ssr, lin, lout = _k.pass_fit(
        img, float(sign), c, phi, W, L, int(T), int(S), float(config.min_contrast), space.table,
        space.table_step, EPS)
    raw = space.to_raw(P)  # (5K, 2): centre, then +- EPS along each arm
    # The edge profiles are not independent samples (the blur correlates neighbours, and the
    # sub-pixel edge estimator has a small bias), so the propagated sigma is inflated by a factor
    # measured on rendered frames: actual per-axis error / propagated sigma = 2.4 to 2.6 at
    # noise 1, 2 and 4 grey levels (docs/detector.md).
    # Tips: 50 % crossings along each arm's midline; their half-lengths are compared in fit space,
    # where the four arms are equal whatever the lens; an arm that never falls below the threshold
    # out to the end of its profile, inside the image, runs into something at least as bright as
    # the marker (a bright cross on a brighter light panel) and has no tip (an arm cut by the
    # border is not one).
    return _k.pass_finish(img, float(sign), raw, xc, perp, det, off, cnt, ssr, lin, lout,
                          space.table, space.table_step, EPS, int(T), *checks)


EPS = 0.5  # fit-space step of the central differences giving the raw arm directions
