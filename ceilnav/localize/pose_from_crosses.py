"""Robot pose from crosses with known positions: one cross, two crosses, N crosses.

Observations are ``PlanarObs`` (robot-frame, metres; ceilnav.model.observations), so these solvers hold
for any lens, mount and tilt; with the seed's camera they are exactly the seed's 1.3 and 1.4.

- One cross: four candidate poses (1.3), a quarter turn apart, each reproducing the observation.
- Two crosses, association unknown: both assignments are tested with the scale check
  ``|p_1 - p_2| = |m_1 - m_2|``, the relative angle ``phi_1 - phi_2 = theta_m1 - theta_m2`` and the
  agreement of the heading of 1.4 (from the baseline, unique modulo 2 pi) with the heading from the
  arms (modulo pi/2), all judged by a chi-square gate on the detection noise. The relative angle
  alone (the seed's test) cannot tell the assignments apart when the map's relative angle is near
  a multiple of pi/4; the heading test separates the pi/4 case (the swapped assignment's baseline
  heading then disagrees with its arms by pi/4), and only a relative angle near 0 modulo pi/2,
  where the pair looks the same after a half turn, stays ambiguous. Then both hypotheses are
  returned, never a silent guess.
- N crosses: weighted Gauss-Newton on ``ceilnav.model.factors.cross_residual``, with the covariance.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import permutations

import numpy as np
from scipy.stats import chi2

from ceilnav.model import seed
from ceilnav.model.angles import wrap_pi
from ceilnav.model.factors import cross_residual, observation_information
from ceilnav.model.observations import PlanarObs


@dataclass
class PoseEstimate:
    """A pose (3,) with covariance (3, 3), the chi-square of its residuals and their count."""

    pose: np.ndarray
    cov: np.ndarray
    chi2: float
    n_obs: int
    assignment: tuple = field(default_factory=tuple)  # map index per observation

    @property
    def dof(self) -> int:
        return max(3 * self.n_obs - 3, 0)


@dataclass
class PairResult:
    """Outcome of the two-cross solve: status 'ok', 'ambiguous' or 'inconsistent'."""

    status: str
    hypotheses: list[PoseEstimate]

    @property
    def pose(self):
        return self.hypotheses[0].pose if self.status == "ok" else None


def poses_from_one_cross(marker, obs: PlanarObs, i: int = 0) -> np.ndarray:
    """1.3: the four poses (4, 3) that see ``marker`` (3,) as observation i."""
    return seed.poses_from_one_cross(marker, obs.xyt[i], k=1.0)


def refine_pose(pose0, markers, obs: PlanarObs, iterations: int = 5,
                marker_cov=None) -> PoseEstimate:
    """Weighted least squares pose from crosses ``markers`` (N, 3) matched to ``obs`` (N).

    Gauss-Newton on cross_residual; the covariance is the inverse of the Gauss-Newton information.
    marker_cov (N, 3, 3), when given, adds the map's uncertainty to the residuals' covariance.
    """
    markers = np.asarray(markers, float)
    pose = np.array(pose0, float)
    for it in range(iterations + 1):
        r, J, J_m = cross_residual(pose, markers, obs.p, obs.phi)
        W = _information(obs, J_m, marker_cov)
        JtW = np.einsum("nji,njk->nik", J, W)
        H = np.einsum("nij,njk->ik", JtW, J)
        if it == iterations:
            break
        g = np.einsum("nij,nj->i", JtW, r)
        step = np.linalg.solve(H + 1e-12 * np.eye(3), -g)
        pose = pose + step
        pose[2] = wrap_pi(pose[2])
        if np.abs(step).max() < 1e-12:
            r, J, J_m = cross_residual(pose, markers, obs.p, obs.phi)
            W = _information(obs, J_m, marker_cov)
            H = np.einsum("nji,njk,nkl->il", J, W, J)
            break
        # (at the last iteration H, r and W belong to the final pose)
    chi = float(np.einsum("ni,nij,nj->", r, W, r))
    return PoseEstimate(pose, np.linalg.inv(H), chi, len(r))


def _information(obs: PlanarObs, J_m, marker_cov):
    if marker_cov is None:
        return observation_information(obs.cov_p, obs.sigma_phi)
    n = len(obs)
    C = np.zeros((n, 3, 3))
    C[:, :2, :2] = obs.cov_p
    C[:, 2, 2] = obs.sigma_phi ** 2
    return np.linalg.inv(C + J_m @ marker_cov @ np.swapaxes(J_m, 1, 2))


def pose_from_two_crosses(markers, obs: PlanarObs, p_value: float = 1e-3) -> PairResult:
    """Pose from two identical crosses ``markers`` (2, 3) seen as ``obs`` (2), association unknown.

    Each assignment is solved by 1.4 then refined; it survives when its residuals pass a
    chi-square test at ``p_value`` with 3 degrees of freedom (6 residuals, 3 pose parameters).
    One survivor: 'ok'; two: 'ambiguous' (both returned, best first); none: 'inconsistent'.
    """
    markers = np.asarray(markers, float)
    gate = chi2.ppf(1 - p_value, 3)
    hyps = []
    for perm in permutations(range(2)):
        m = markers[list(perm)]
        theta, _ = seed.heading_from_two_crosses(m, obs.xyt, k=1.0)
        c, s = np.cos(theta), np.sin(theta)
        R = np.array([[c, -s], [s, c]])
        xy = np.mean(m[:, :2] - obs.p @ R.T, axis=0)
        est = refine_pose(np.r_[xy, theta], m, obs)
        est.assignment = perm
        if est.chi2 <= gate:
            hyps.append(est)
    hyps.sort(key=lambda e: e.chi2)
    status = {0: "inconsistent", 1: "ok"}.get(len(hyps), "ambiguous")
    return PairResult(status, hyps)
