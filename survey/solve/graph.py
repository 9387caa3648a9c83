"""The survey's factor graph: robot poses and crosses, linked by detections, odometry and priors.

Variables: robot poses ``T_world_robot[i] = (x, y, theta)`` (N, 3), crosses
``m[j] = (x_m, y_m, theta_m)`` (M, 3) and, optionally, the ceiling depths ``d_j`` of the crosses
marked ``depth_var`` (D,), stacked as ``[poses.ravel(), crosses.ravel(), depths]``. Crosses
without a depth variable sit at ``depth[j]`` (or the calibration's h_m).

Factors (all residuals whitened, so the cost is a plain sum of squares, robust where stated):

- detection k of cross j from pose i, through the one measurement model ``Camera.project``:
  ``r_k = [(q(x_i, m_j) - q_k) / sigma_px, quarter_diff(theta_i(x_i, m_j), theta_k) / sigma_theta]``
  (3,), with the Huber loss on ``|r_k|``;
- odometry between consecutive frames i -> i', motion ``d = relative_motion(odo_i, odo_i')``:
  ``e = [R(theta_i)^T (t_i' - t_i) - d_xy, wrap_pi(theta_i' - theta_i - d_theta)]`` whitened by
  ``S`` with ``S^T S = Q(d)^-1`` (``ceilnav.model.odometry.OdometryNoise.covariance``), squared loss
  (``ceilnav.estimation.residuals``: ``odometry_residual``, ``odometry_factors``);
- priors on crosses (anchors, existing maps): ``S (m_j - mu)``, theta wrapped modulo pi/2;
- with depth variables, a prior toward the nominal depth (the calibration's h_m):
  ``(d_j - depth_prior[j]) / depth_prior_sigma``, with the Huber loss at ``depth_prior_k``. Tight
  and robust: crosses on the reference ceiling hold the map's scale (the calibration's), while a
  cross whose detections say it is elsewhere pays only a linear, bounded pull (docs/survey.md).

Example:
    >>> g = Graph.empty(2, 1)
    >>> g.n_poses, g.n_landmarks, g.n_detections
    (2, 1, 0)
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np


@dataclass
class Graph:
    """Factor graph arrays. K detections, E odometry factors, P priors.

    det_pose (K,), det_lm (K,): variable indices; det_uv (K, 2) px; det_theta (K,) rad;
    det_sigma_px (K,); det_sigma_theta (K,).
    odo_i, odo_j (E,); odo_delta (E, 3) motion in frame i; odo_sqrt_info (E, 3, 3).
    prior_lm (P,); prior_mean (P, 3); prior_sqrt_info (P, 3, 3).
    fixed_pose (N,) bool, fixed_lm (M,) bool: variables held at their value (the gauge).
    depth (M,) ceiling depth of each cross above the optical centre, or None for h_m (the
    start value of the crosses whose depth is a variable).
    depth_var (M,) bool or None: crosses whose depth is a variable; depth_prior (M,) the prior's
    mean; depth_prior_sigma (m) and depth_prior_k (Huber threshold, whitened) of that prior.
    huber_k: Huber threshold on the whitened detection residual norm.
    """

    n_poses: int
    n_landmarks: int
    det_pose: np.ndarray
    det_lm: np.ndarray
    det_uv: np.ndarray
    det_theta: np.ndarray
    det_sigma_px: np.ndarray
    det_sigma_theta: np.ndarray
    odo_i: np.ndarray
    odo_j: np.ndarray
    odo_delta: np.ndarray
    odo_sqrt_info: np.ndarray
    prior_lm: np.ndarray
    prior_mean: np.ndarray
    prior_sqrt_info: np.ndarray
    fixed_pose: np.ndarray
    fixed_lm: np.ndarray
    depth: np.ndarray | None = None
    huber_k: float = 3.0
    depth_var: np.ndarray | None = None
    depth_prior: np.ndarray | None = None
    depth_prior_sigma: float = 0.002
    depth_prior_k: float = 2.0

    @classmethod
    def empty(cls, n_poses: int, n_landmarks: int) -> "Graph":
        z = np.zeros(0, int)
        return cls(n_poses, n_landmarks, z, z, np.zeros((0, 2)), np.zeros(0), np.zeros(0),
                   np.zeros(0), z, z, np.zeros((0, 3)), np.zeros((0, 3, 3)), z, np.zeros((0, 3)),
                   np.zeros((0, 3, 3)), np.zeros(n_poses, bool), np.zeros(n_landmarks, bool))

    @property
    def n_detections(self) -> int:
        return len(self.det_pose)

    @property
    def n_depths(self) -> int:
        """D: the number of depth variables."""
        return 0 if self.depth_var is None else int(np.count_nonzero(self.depth_var))

    @property
    def depth_crosses(self) -> np.ndarray:
        """(D,) the crosses whose depth is a variable, in parameter order."""
        return np.zeros(0, int) if self.depth_var is None else np.flatnonzero(self.depth_var)

    def depth_param(self) -> np.ndarray:
        """(M,) index of each cross's depth in the parameter vector, -1 where it has none."""
        out = np.full(self.n_landmarks, -1)
        out[self.depth_crosses] = 3 * (self.n_poses + self.n_landmarks) + np.arange(self.n_depths)
        return out

    @property
    def n_params(self) -> int:
        return 3 * (self.n_poses + self.n_landmarks) + self.n_depths

    def free_params(self) -> np.ndarray:
        """Indices of the parameters that move (not fixed by the gauge)."""
        fixed = np.r_[np.repeat(self.fixed_pose, 3), np.repeat(self.fixed_lm, 3),
                      np.zeros(self.n_depths, bool)]
        return np.flatnonzero(~fixed)

    def with_detections(self, keep) -> "Graph":
        """A copy keeping only the detections ``keep`` (bool mask or indices)."""
        return replace(self, det_pose=self.det_pose[keep], det_lm=self.det_lm[keep],
                       det_uv=self.det_uv[keep], det_theta=self.det_theta[keep],
                       det_sigma_px=self.det_sigma_px[keep],
                       det_sigma_theta=self.det_sigma_theta[keep])
