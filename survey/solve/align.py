"""Find the surveyed crosses among known ones (anchors, an earlier map): a rigid transform.

The survey is solved first in the frame of its first pose. Known crosses (in the building's
frame) are then found in it without IDs: each pairing of a seed known cross k with a surveyed
cross i, in each of its four quarter-turn orientations, fixes a planar transform
``T = (R(a), t)`` with ``a = theta_k - theta_i + q pi/2`` and ``t = m_k - R(a) m_i``. Each
candidate is scored by how many known crosses land, within ``tol_m`` and ``tol_rad``, on a
surveyed cross (a k-d tree, all candidates at once); the best is refined by least squares on its
pairs (Procrustes) and re-scored. Two or more known crosses must agree, and no distinct
candidate may score as well (else the alignment is ambiguous and an error).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ceilnav.model import se2
from ceilnav.model.angles import QUARTER, quarter_diff, wrap_pi
from ceilnav.errors import CeilnavError


@dataclass
class Alignment:
    T: np.ndarray  # (3,) survey frame -> known frame
    pairs: np.ndarray  # (P, 2) (survey index, known index)
    n_candidates: int


def _transform_xyt(T, xyt):
    """Crosses or poses xyt (..., 3) moved by the planar transform T (..., 3) (broadcast)."""
    T, xyt = np.broadcast_arrays(np.asarray(T, float), np.asarray(xyt, float))
    out = np.empty(xyt.shape)
    out[..., :2] = se2.transform_points(T, xyt[..., :2])
    out[..., 2] = xyt[..., 2] + T[..., 2]
    return out


def _pairs_for(T, survey, known, tree, tol_m, tol_rad):
    moved = _transform_xyt(T, survey)
    tree_s = cKDTree(moved[:, :2])
    d, i = tree_s.query(known[:, :2], distance_upper_bound=tol_m)
    ok = np.isfinite(d)
    ok[ok] &= np.abs(quarter_diff(moved[i[ok], 2], known[ok, 2])) <= tol_rad
    return np.c_[i[ok], np.flatnonzero(ok)]


def align_to_known(survey_xyt, known_xyt, tol_m: float = 0.25, tol_rad: float = np.radians(3.0),
                   max_seeds: int = 6, name: str = "anchors") -> Alignment:
    """The transform taking the surveyed crosses (S, 3) onto the known ones (K, 3)."""
    survey, known = np.asarray(survey_xyt, float), np.asarray(known_xyt, float)
    if len(known) < 2:
        raise CeilnavError(f"{name}: at least 2 known crosses are needed to place the survey, "
                           f"got {len(known)}")
    if len(survey) < 2:
        raise CeilnavError(f"{name}: the survey found fewer than 2 crosses to match")
    # seeds: known crosses spread out (farthest-point order)
    seeds = [0]
    dmin = np.hypot(*(known[:, :2] - known[0, :2]).T)
    while len(seeds) < min(max_seeds, len(known)):
        seeds.append(int(np.argmax(dmin)))
        dmin = np.minimum(dmin, np.hypot(*(known[:, :2] - known[seeds[-1], :2]).T))
    ks, ii, qq = np.meshgrid(seeds, np.arange(len(survey)), np.arange(4), indexing="ij")
    ks, ii, qq = ks.ravel(), ii.ravel(), qq.ravel()
    a = known[ks, 2] - survey[ii, 2] + qq * QUARTER
    c, s = np.cos(a), np.sin(a)
    tx = known[ks, 0] - (c * survey[ii, 0] - s * survey[ii, 1])
    ty = known[ks, 1] - (s * survey[ii, 0] + c * survey[ii, 1])
    T = np.c_[tx, ty, a]  # (C, 3)
    # score: known crosses mapped back into the survey frame, near a surveyed cross
    tree = cKDTree(survey[:, :2])
    back = _transform_xyt(se2.inverse(T)[:, None, :], known[None, :, :])  # (C, K, 3)
    d, j = tree.query(back[..., :2].reshape(-1, 2), distance_upper_bound=tol_m)
    d, j = d.reshape(len(T), -1), j.reshape(len(T), -1)
    hit = np.isfinite(d)
    jj = np.minimum(j, len(survey) - 1)
    hit &= np.abs(quarter_diff(survey[jj, 2], back[..., 2])) <= tol_rad
    score = hit.sum(1) - 1e-3 * np.where(hit, d, 0).sum(1) / tol_m
    order = np.argsort(-score)
    best = T[order[0]]
    pairs = _pairs_for(best, survey, known, tree, tol_m, tol_rad)
    if len(pairs) < 2:
        raise CeilnavError(f"{name}: no placement of the survey puts 2 or more known crosses on "
                           f"surveyed ones (within {tol_m} m)")
    best = _procrustes(survey[pairs[:, 0], :2], known[pairs[:, 1], :2])
    pairs = _pairs_for(best, survey, known, tree, tol_m, tol_rad)
    best = _procrustes(survey[pairs[:, 0], :2], known[pairs[:, 1], :2])
    # a rival: a clearly different transform with as many pairs
    for k in order[1:50]:
        t = T[k]
        far = (np.hypot(*(se2.between(best, t)[:2])) > tol_m
               or abs(wrap_pi(t[2] - best[2])) > tol_rad)
        if far and hit[k].sum() >= len(pairs):
            raise CeilnavError(f"{name}: the survey fits the known crosses in two different "
                               f"placements ({len(pairs)} crosses each); add more known crosses")
    return Alignment(best, pairs, len(T))


def _procrustes(src, dst) -> np.ndarray:
    """Least-squares rigid transform (3,) taking points src (P, 2) onto dst (P, 2)."""
    ms, md = src.mean(0), dst.mean(0)
    a, b = src - ms, dst - md
    sxx = np.sum(a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1])
    sxy = np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])
    th = np.arctan2(sxy, sxx)
    c, s = np.cos(th), np.sin(th)
    t = md - np.array([c * ms[0] - s * ms[1], s * ms[0] + c * ms[1]])
    return np.array([t[0], t[1], th])
