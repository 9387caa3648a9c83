"""After each solve: no wrong association may survive into the map.

With the bundle adjustment's poses and crosses, every associated detection's whitened residual
``|r_k|^2`` (pixels and angle, 3 dof) is tested against ``chi2(3).ppf(1 - outlier_p)``:

- outliers leave their cross. When a cross loses ``min_observations`` or more detections that
  way, and they are at least ``split_fraction`` of it, they are a different cross that was
  wrongly merged into it: they are *split* off as a new cross (started at the mean of their
  ceiling points) and judged again after the next solve;
- crosses left with fewer than ``min_observations`` detections are dropped (false detections,
  which do not repeat at a fixed place on the ceiling);
- two crosses closer than ``merge_m`` with orientations within ``merge_rad`` (modulo pi/2) that
  no frame sees together are one cross seen twice (a duplicate started before a loop closed):
  they are merged.

Anything changed means another solve. The per-cross residual statistics come from here too.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree
from scipy.stats import chi2

from ceilnav.model import se2
from ceilnav.model.angles import QUARTER, quarter_diff


def check_associations(det_lm, det_frame, res_norm2, poses, lms, obs_p, obs_phi, *,
                       outlier_p=1e-4, min_observations=3, split_fraction=0.3, merge_m=0.05,
                       merge_rad=np.radians(2.0), protected=None):
    """One verification pass. Returns (det_lm (K,), lms (M', 3), changed, stats dict).

    det_lm (K,): cross per detection (-1 none); det_frame (K,); res_norm2 (K,) squared whitened
    residual norms (NaN for unassociated); poses (N, 3), lms (M, 3); obs_p (K, 2), obs_phi (K,)
    the detections on the ceiling in the robot frame (for split-off crosses). ``protected`` (M,)
    bool: crosses never dropped or merged away (anchors, an existing map).
    """
    det_lm = det_lm.copy()
    lms = lms.copy()
    m = len(lms)
    protected = np.zeros(m, bool) if protected is None else np.asarray(protected, bool)
    gate = chi2.ppf(1 - outlier_p, 3)
    stats = {"outliers": 0, "split": 0, "dropped": 0, "merged": 0}
    bad = (det_lm >= 0) & (res_norm2 > gate)
    stats["outliers"] = int(bad.sum())
    n_all = np.bincount(det_lm[det_lm >= 0], minlength=m)
    n_bad = np.bincount(det_lm[bad], minlength=m)
    new_lms = []
    for j in np.flatnonzero((n_bad >= min_observations) & (n_bad >= split_fraction * n_all)):
        rows = np.flatnonzero(bad & (det_lm == j))
        w = se2.transform_points(poses[det_frame[rows]], obs_p[rows])
        th = np.angle(np.exp(4j * (obs_phi[rows] + poses[det_frame[rows], 2])).sum()) / 4 % QUARTER
        new_lms.append(np.r_[w.mean(0), th])
        det_lm[rows] = m + len(new_lms) - 1
        bad[rows] = False
        stats["split"] += 1
    det_lm[bad] = -1
    if new_lms:
        lms = np.vstack([lms, new_lms])
        protected = np.r_[protected, np.zeros(len(new_lms), bool)]
    m = len(lms)
    # merge duplicates
    alive = np.bincount(det_lm[det_lm >= 0], minlength=m) > 0
    target = np.arange(m)
    ids = np.flatnonzero(alive)
    if len(ids) >= 2:
        pairs = cKDTree(lms[ids, :2]).query_pairs(merge_m, output_type="ndarray")
        frames_of = {}
        for a, b in ids[pairs] if len(pairs) else []:
            if protected[a] and protected[b]:
                continue
            if abs(quarter_diff(lms[a, 2], lms[b, 2])) > merge_rad:
                continue
            a, b = _root(target, a), _root(target, b)
            if a == b:
                continue
            for x in (a, b):
                if x not in frames_of:
                    frames_of[x] = set(det_frame[det_lm == x].tolist())
            if frames_of[a] & frames_of[b]:
                continue  # seen together: two crosses
            keep, gone = (a, b) if (protected[a] or (not protected[b] and
                                                     len(frames_of[a]) >= len(frames_of[b]))) else (b, a)
            target[gone] = keep
            det_lm[det_lm == gone] = keep
            frames_of[keep] |= frames_of.pop(gone)
            stats["merged"] += 1
    # drop thin crosses
    counts = np.bincount(det_lm[det_lm >= 0], minlength=m)
    thin = (counts < min_observations) & (counts > 0) & ~protected
    stats["dropped"] = int(thin.sum())
    det_lm[(det_lm >= 0) & thin[np.maximum(det_lm, 0)]] = -1
    changed = any(stats[k] for k in ("outliers", "split", "merged", "dropped"))
    return det_lm, lms, protected, changed, stats


def _root(target, a):
    while target[a] != a:
        a = target[a]
    return a


def compact(det_lm, lms, protected, keep_unused=None):
    """Renumber the crosses that have detections (or ``keep_unused``): (det_lm, lms, old index)."""
    m = len(lms)
    used = np.bincount(det_lm[det_lm >= 0], minlength=m) > 0
    if keep_unused is not None:
        used |= keep_unused
    old = np.flatnonzero(used)
    new_of = np.full(m, -1)
    new_of[old] = np.arange(len(old))
    out = np.where(det_lm >= 0, new_of[np.maximum(det_lm, 0)], -1)
    return out, lms[old], protected[old], old
