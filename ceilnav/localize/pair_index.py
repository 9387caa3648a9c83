"""An index of a map's pairs of nearby crosses by distance and relative angle.

Two crosses ``i, j`` a distance ``d_ij`` apart with relative angle
``dtheta_ij = theta_j - theta_i (mod pi/2)`` look, from any pose, like two detections ``a, b``
with ``|p_b - p_a| = d_ij`` and ``phi_b - phi_a = dtheta_ij (mod pi/2)``: both are invariant to the
robot's pose. Indexing every ordered pair closer than the camera's footprint by these two numbers
(a k-d tree with the angle axis periodic) finds the map pairs a detection pair can be, in time that
grows with the logarithm of the map, not with the map.

Example:
    >>> import numpy as np
    >>> xyt = np.array([[0.0, 0.0, 0.1], [1.0, 0.0, 0.5], [0.0, 2.0, 0.2]])
    >>> idx = PairIndex(xyt, max_dist=1.5)
    >>> idx.query(1.0, 0.4, tol_d=0.01, tol_theta=0.01).tolist()
    [[0, 1]]
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ceilnav.model.angles import QUARTER, quarter_diff, wrap_quarter


class PairIndex:
    """Ordered pairs (i, j) of crosses with ``0 < d_ij <= max_dist``, keyed by (d, dtheta).

    xyt: (N, 3) crosses. ``scale_d`` (m) and ``scale_theta`` (rad) set the k-d tree's units: use
    the typical query tolerances.
    """

    def __init__(self, xyt, max_dist: float, scale_d: float = 0.01,
                 scale_theta: float = np.radians(0.5), subset=None):
        xyt = np.asarray(xyt, float)
        self.max_dist = float(max_dist)
        self.scale_d, self.scale_theta = float(scale_d), float(scale_theta)
        ids = np.arange(len(xyt)) if subset is None else np.asarray(subset)
        pts = xyt[ids]
        if len(pts) >= 2:
            und = cKDTree(pts[:, :2]).query_pairs(self.max_dist, output_type="ndarray")
        else:
            und = np.zeros((0, 2), int)
        pairs = ids[np.concatenate([und, und[:, ::-1]])] if len(und) else np.zeros((0, 2), int)
        self.pairs = pairs  # (P, 2) map indices
        d = np.linalg.norm(xyt[pairs[:, 1], :2] - xyt[pairs[:, 0], :2], axis=1)
        dth = wrap_quarter(xyt[pairs[:, 1], 2] - xyt[pairs[:, 0], 2])
        self.d, self.dtheta = d, dth
        box_theta = QUARTER / self.scale_theta
        keys = np.c_[d / self.scale_d, np.minimum(dth / self.scale_theta, np.nextafter(box_theta, 0))]
        self._box = np.array([2.0 * self.max_dist / self.scale_d + 10.0, box_theta])
        self._tree = cKDTree(keys, boxsize=self._box) if len(keys) else None

    def __len__(self) -> int:
        return len(self.pairs)

    def query(self, d: float, dtheta: float, tol_d: float, tol_theta: float) -> np.ndarray:
        """Map pairs (M, 2) with |d_ij - d| <= tol_d and |dtheta_ij - dtheta| <= tol_theta (mod pi/2)."""
        return self.query_many([d], [dtheta], [tol_d], [tol_theta])[0]

    def query_many(self, d, dtheta, tol_d, tol_theta) -> tuple[np.ndarray, np.ndarray]:
        """Q queries at once (each argument (Q,)): the map pairs hit (H, 2) and the query of
        each (H,), in query order."""
        d, dtheta, tol_d, tol_theta = (np.asarray(v, float) for v in (d, dtheta, tol_d, tol_theta))
        live = np.flatnonzero(d <= self.max_dist + tol_d)
        if self._tree is None or len(live) == 0:
            return np.zeros((0, 2), int), np.zeros(0, int)
        key = np.c_[d[live] / self.scale_d,
                    np.minimum(wrap_quarter(dtheta[live]) / self.scale_theta,
                               np.nextafter(self._box[1], 0))]
        r = np.maximum(tol_d[live] / self.scale_d, tol_theta[live] / self.scale_theta)
        found = self._tree.query_ball_point(key, r, p=np.inf)  # (L,) lists
        q = np.repeat(live, [len(f) for f in found])
        hits = np.fromiter((h for f in found for h in f), int, len(q))
        keep = ((np.abs(self.d[hits] - d[q]) <= tol_d[q])
                & (np.abs(quarter_diff(self.dtheta[hits], dtheta[q])) <= tol_theta[q]))
        return self.pairs[hits[keep]], q[keep]
