"""The compiled candidate search and refinement loop against their OpenCV / numpy specifications.

``ceilnav.detect._kernels.binary_open`` is the opening by a square written with ``cv2.erode`` and
``cv2.dilate`` (``_open``), and it does not move the mask; ``split_estimates`` and
``candidate_search`` are the candidate search of candidates.py written with OpenCV openings and
Python loops (``_reference_split``, ``_reference_search``); ``pass_update`` is refine.py's
between-pass bookkeeping in numpy; ``suppress`` is detector.py's duplicate suppression as a
Python loop. Rendered frames with cables and fixtures touching crosses give the split blobs.
"""

from __future__ import annotations

import math
from dataclasses import replace

import cv2
import numpy as np
import pytest

from ceilnav.detect import _kernels as _dk
from ceilnav.detect import DetectorConfig
from ceilnav.detect import candidates as _cand
from ceilnav.sim.frames import random_camera, random_frame


def _rect(k):
    return cv2.getStructuringElement(cv2.MORPH_RECT, (int(k), int(k)))


def _open(m, k):
    """The opening by a k x k square with OpenCV: erosion at its anchor a = k // 2, dilation at
    the reflected one (for odd k, cv2.morphologyEx(MORPH_OPEN))."""
    a, b = k // 2, k - 1 - k // 2
    return cv2.dilate(cv2.erode(m, _rect(k), anchor=(a, a)), _rect(k), anchor=(b, b))


def test_binary_open_matches_opencv_and_does_not_move_the_mask():
    """Bit for bit, odd and even sizes, thin and empty masks; the opening of a mask with a zero
    border commutes with a half turn (it is the union of the squares that fit: nothing moves),
    which
    cv2.morphologyEx(MORPH_OPEN) with an even square does not: it moves the mask by (+1, +1)."""
    rng = np.random.default_rng(0)
    n = moved = 0
    for t in range(150):
        h, w = (int(x) for x in rng.integers(1, 70, 2))
        m = (rng.random((h, w)) < rng.uniform(0.3, 0.95)).astype(np.uint8)
        if t % 7 == 0:
            m[:] = 0
        for k in (2, 3, 4, 5, 8, 11):
            want = _open(m, k)
            got = _dk.binary_open(m, k)
            assert np.array_equal(got, want), (h, w, k)
            mp = np.pad(m, k)  # (at the image border the squares hanging out differ by side)
            assert np.array_equal(_dk.binary_open(mp[::-1, ::-1].copy(), k)[::-1, ::-1],
                                  _dk.binary_open(mp, k))
            assert np.array_equal(_cand.binary_open(m, _rect(k)), want)
            if k % 2:
                assert np.array_equal(cv2.morphologyEx(m, cv2.MORPH_OPEN, _rect(k)), want)
            else:
                moved += not np.array_equal(cv2.morphologyEx(m, cv2.MORPH_OPEN, _rect(k)), want)
            n += int(want.any())
    assert n > 300 and moved > 100  # not all empty; OpenCV's even opening moves most masks


def _frames(n, seed=3):
    """Rendered 640x480 frames with crosses touching cables and fixtures, and their configs."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        cam = random_camera(rng, (640, 480), distortion=bool(i % 2), mirrored=False, tilt_deg=2.0,
                            hfov_deg=(50.0, 70.0))
        pol = ("dark", "bright")[i % 2]
        fr = random_frame(rng, cam, polarity=pol, n_touching=2, noise_sigma=2.0, blur_px=0.8,
                          step=i % 3 == 0)
        out.append((fr.image, DetectorConfig.for_camera(cam, 0.20, 0.04, polarity=pol),
                     1 if pol == "bright" else -1))
    return out


@pytest.fixture(scope="module")
def frames():
    return _frames(12)


def _search_inputs(img, cfg, sign):
    """The candidate search's full-resolution inputs (candidates.py at scale 1, which
    ``candidate_search`` serves): the top-hat, the mask, and the limits."""
    Lmin, Lmax = cfg.arm_length_px
    Wmin, Wmax = cfg.width_px
    rlo, rhi = cfg.width_ratio
    bright = img if sign > 0 else 255 - img
    top = cv2.morphologyEx(bright, cv2.MORPH_TOPHAT, _rect(int(np.ceil(1.5 * Wmax + 1)) | 1))
    _, mask = cv2.threshold(top, float(cfg.threshold_offset), 1, cv2.THRESH_BINARY)
    mask = _open(mask, max(2, int(round(0.6 * Wmin))))
    area = lambda L, r: L * L * (2 * r - r * r)  # noqa: E731
    a_lo = 0.5 * max(area(Lmin, rlo), Wmin * (2 * Lmin - Wmin))
    a_hi = 1.6 * min(area(Lmax, rhi), Wmax * (2 * Lmax - Wmax))
    lim = (0.6 * Lmin, 1.4 * Lmax, 0.6 * Wmin, 1.5 * Wmax, 0.6 * rlo, 1.5 * rhi)
    k_min = max(3, int(round(0.85 * Wmin)))
    return top, mask, a_lo, a_hi, 0.55 * Lmin, 1.5 * Lmax, 0.5 * Wmin, k_min, lim


def _reference_split(m0, dt, top, k_min, a_lo, a_hi, side_lo, side_hi):
    """The split with OpenCV's openings (candidates.py before it was compiled)."""
    kcs = {int(round(0.6 * float(dt.max()) / 0.71)), int(k_min)}
    masks = [_open(m0, kc) for kc in sorted(kcs) if kc >= 2]
    hi = _dk.half_level_mask(np.ascontiguousarray(top), m0)
    masks.append(_open(hi, max(2, int(k_min))))
    parts = [_dk.component_estimates(m, 0.6 * a_lo, a_hi, 0.7 * side_lo, side_hi) for m in masks]
    return np.concatenate(parts) if parts else np.zeros((0, 5))


def _plausible(e, lim):
    W, L = e[3], e[4]
    return lim[0] <= L <= lim[1] and lim[2] <= W <= lim[3] and lim[4] <= W / L <= lim[5]


def _reference_search(mask, top, a_lo, a_hi, side_lo, side_hi, min_depth, k_min, lim):
    """The candidate search's blob loop as Python over ``_blobs`` (last blob first)."""
    out, n_split = [], 0
    for roi, dt, dmax, area, est, x, y in _cand._blobs(mask, a_lo, side_lo, a_hi, side_hi):
        bh, bw = roi.shape
        if dmax < min_depth:
            continue
        if est[0] == est[0]:
            e = (est[0] + x, est[1] + y, *est[2:])
            if _plausible(e, lim):
                out.append(e)
                continue
        n_split += 1
        for e in _reference_split(roi, dt, top[y:y + bh, x:x + bw], k_min, a_lo, a_hi, side_lo,
                                  side_hi):
            e = (e[0] + x, e[1] + y, *e[2:])
            if _plausible(e, lim):
                out.append(e)
    return np.array(out).reshape(-1, 5), n_split


@pytest.mark.slow
def test_candidate_search_matches_the_python_search(frames):
    """candidate_search (blobs, lone crosses, splits) gives the Python search's estimates, in its
    order; split_estimates gives the OpenCV split's on every split blob."""
    n_split = n_parts = 0
    for img, cfg, sign in frames:
        cfg = replace(cfg, downsample=1)
        top, mask, a_lo, a_hi, side_lo, side_hi, depth, k_min, lim = _search_inputs(img, cfg, sign)
        got = _dk.candidate_search(mask, top, a_lo, side_lo, a_hi, side_hi, depth, k_min, lim)
        want, n = _reference_search(mask, top, a_lo, a_hi, side_lo, side_hi, depth, k_min, lim)
        assert got.shape == want.shape
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
        n_split += n
        for roi, dt, dmax, _, est, x, y in _cand._blobs(mask, a_lo, side_lo, a_hi, side_hi):
            if dmax >= depth and est[0] != est[0]:
                sub = np.ascontiguousarray(top[y:y + roi.shape[0], x:x + roi.shape[1]])
                a = _dk.split_estimates(roi, dt, sub, k_min, a_lo, a_hi, side_lo, side_hi)
                b = _reference_split(roi, dt, sub, k_min, a_lo, a_hi, side_lo, side_hi)
                np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
                n_parts += len(a)
    assert n_split >= 5 and n_parts >= 5  # the frames do exercise the split


@pytest.mark.slow
def test_dark_markers_by_black_hat_equal_the_inverted_image(frames):
    """find_candidates on a dark-marker image (black-hat) is find_candidates on its inverse."""
    n, scales = 0, set()
    for img, cfg, sign in frames:
        scales.add(cfg.scale)
        a = _cand.find_candidates(img, cfg, sign)
        b = _cand.find_candidates(255 - img, cfg, -sign)
        for f in ("centre", "phi", "width", "length"):
            assert np.array_equal(getattr(a, f), getattr(b, f))
        n += len(a)
    assert n > 30 and scales == {1, 2}  # the compiled search and the reduced one


def _reference_pass_update(it, n_it, c, phi, W, L, uv, theta, sigma, score, width, length, ok,
                           min_score, conv, more_below, w_lo, w_hi):
    """refine.py's bookkeeping between passes in numpy: (the final ones' values and ok, in
    candidate order; the next pass's start)."""
    with np.errstate(all="ignore"):
        hopeless = (score < min_score) | ~np.isfinite(uv).all(1)
        if it == n_it - 1:
            done, final = np.ones(len(c), bool), np.ones(len(c), bool)
        else:
            done = (np.zeros(len(c), bool) if it == 0 else
                    (np.hypot(*(uv - c).T) < conv) | ~ok | (length >= more_below))
            final = done & ~hopeless
        go = ~done & ~hopeless
        if it == 0:
            go &= ~_dk.duplicates(uv, score, width, go)
        vals = np.c_[uv, theta, sigma, score, width, length][final]
        Wn = np.where(np.isfinite(width[go]), width[go], W[go]).clip(w_lo, w_hi)
        Ln = np.where(np.isfinite(length[go]) & (length[go] > 0), length[go],
                      L[go]).clip(Wn * 1.5, None)
    return vals, ok[final], (uv[go], theta[go], Wn, Ln)


def test_pass_update_matches_numpy():
    rng = np.random.default_rng(1)
    n_final = n_go = 0
    for t in range(200):
        K = int(rng.integers(1, 12))
        c = rng.uniform(0, 100, (K, 2))
        uv = c + rng.normal(0, 0.05, (K, 2)) * rng.choice([1, 20], (K, 1))
        uv[rng.random(K) < 0.1] = np.nan
        if t % 5 == 0 and K > 1:
            uv[1] = uv[0] + 0.5  # a duplicate
        phi, W, L = rng.uniform(0, 1.5, K), rng.uniform(4, 12, K), rng.uniform(20, 40, K)
        theta, sigma = rng.uniform(0, 1.5, K), rng.uniform(0.01, 0.1, K)
        score = rng.choice([0.1, 0.5, 0.9, 1.0], K)
        width = np.where(rng.random(K) < 0.2, np.nan, rng.uniform(2, 14, K))
        length = np.where(rng.random(K) < 0.2, rng.choice([np.nan, 0.0]), rng.uniform(15, 45, K))
        ok = rng.random(K) < 0.7
        it, n_it = int(rng.integers(0, 4)), 4
        args = (it, n_it, c, phi, W, L, uv, theta, sigma, score, width, length, ok)
        lims = (0.3, 0.05, 30.0, 3.0, 12.0)
        n0 = int(rng.integers(0, 3))  # rows an earlier pass filled
        out, out_ok = np.full((K + 3, 7), -7.0), np.zeros(K + 3, bool)
        n_out = np.array([n0], np.int64)
        nxt = _dk.pass_update(*args, out, out_ok, n_out, *lims)
        vals, vok, want = _reference_pass_update(*args, *lims)
        assert n_out[0] == n0 + len(vals)
        assert (out[:n0] == -7.0).all() and (out[n_out[0]:] == -7.0).all()
        np.testing.assert_array_equal(out[n0:n_out[0]], vals)
        assert np.array_equal(out_ok[n0:n_out[0]], vok)
        for a, b in zip(nxt, want):
            np.testing.assert_array_equal(a, b)
        n_final, n_go = n_final + len(vals), n_go + len(nxt[0])
    assert n_final > 100 and n_go > 100


def _reference_suppress(uv, score, width):
    order = np.argsort(-score, kind="stable").tolist()
    kept = []
    for i in order:
        if all(math.hypot(*(uv[i] - uv[j])) > max(width[i], width[j]) for j in kept):
            kept.append(i)
    return np.array(sorted(kept), int)


def test_suppress_matches_python():
    rng = np.random.default_rng(2)
    n_dropped = 0
    for t in range(200):
        K = int(rng.integers(1, 15))
        uv = rng.uniform(0, 60, (K, 2))
        score = rng.choice([0.5, 0.8, 1.0], K)  # ties
        width = rng.uniform(3, 12, K)
        got = _dk.suppress(uv, score, width)
        assert np.array_equal(got, _reference_suppress(uv, score, width))
        n_dropped += K - len(got)
    assert n_dropped > 100
