"""Wheel-odometry motion model (Probabilistic Robotics, sec. 5.4), as used by prediction.

Between two odometry readings the robot's motion in its own frame is ``delta = between(o_prev,
o_now)``; the model splits it into a first rotation, a translation and a second rotation

    rot1 = atan2(dy, dx),  trans = |(dx, dy)|,  rot2 = dtheta - rot1

(for backward motion trans < 0 and rot1 is taken modulo pi), with independent variances

    var(rot1)  = a1 rot1^2 + a2 trans^2
    var(trans) = a3 trans^2 + a4 (rot1^2 + rot2^2)
    var(rot2)  = a1 rot2^2 + a2 trans^2

plus a small floor per step (``floor_xy`` m^2, ``floor_theta`` rad^2) that keeps the covariance
full rank while the robot stands still. The covariance of delta in the robot frame is the
Jacobian of (dx, dy, dtheta) with respect to (rot1, trans, rot2) applied to those variances.
The simulator (ceilnav.sim.odometry) draws its noise from the same model.

Example:
    >>> import numpy as np
    >>> m = OdometryNoise(alpha=(0.002, 0.0005, 0.0004, 0.0001))
    >>> Q = m.covariance(np.array([0.5, 0.0, 0.0]))
    >>> bool(np.isclose(np.sqrt(Q[0, 0]), 0.01, rtol=0.01))   # 2 % of 0.5 m
    True
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ceilnav.angles import wrap_pi


def decompose(delta):
    """(rot1, trans, rot2) of a motion delta = (dx, dy, dtheta) in the robot frame."""
    dx, dy, dth = float(delta[0]), float(delta[1]), float(delta[2])
    trans = float(np.hypot(dx, dy))
    if trans < 1e-9:
        return 0.0, 0.0, float(wrap_pi(dth))
    rot1 = float(np.arctan2(dy, dx))
    if abs(rot1) > np.pi / 2:  # driving backwards
        rot1, trans = float(wrap_pi(rot1 + np.pi)), -trans
    return rot1, trans, float(wrap_pi(dth - rot1))


def compose_motion(rot1, trans, rot2):
    """The motion delta (3,) of (rot1, trans, rot2): inverse of ``decompose``."""
    return np.array([trans * np.cos(rot1), trans * np.sin(rot1), wrap_pi(rot1 + rot2)])


@dataclass(frozen=True)
class OdometryNoise:
    """alpha = (a1 rot/rot, a2 rot/trans [rad^2/m^2], a3 trans/trans, a4 trans/rot [m^2/rad^2])."""

    alpha: tuple[float, float, float, float] = (0.002, 0.0005, 0.0004, 0.0001)
    floor_xy: float = 1e-10  # m^2 per step (10 micrometres): keeps Q full rank
    floor_theta: float = 1e-12  # rad^2 per step

    def variances(self, rot1, trans, rot2):
        a1, a2, a3, a4 = self.alpha
        return np.array([a1 * rot1**2 + a2 * trans**2,
                         a3 * trans**2 + a4 * (rot1**2 + rot2**2),
                         a1 * rot2**2 + a2 * trans**2])

    def covariance(self, delta) -> np.ndarray:
        """(3, 3) covariance of the motion delta (3,) in the robot frame at its start."""
        rot1, trans, rot2 = decompose(delta)
        var = self.variances(rot1, trans, rot2)
        c, s = np.cos(rot1), np.sin(rot1)
        J = np.array([[-trans * s, c, 0.0], [trans * c, s, 0.0], [1.0, 0.0, 1.0]])
        Q = (J * var) @ J.T
        Q[0, 0] += self.floor_xy
        Q[1, 1] += self.floor_xy
        Q[2, 2] += self.floor_theta
        return Q

    def sample(self, delta, rng) -> np.ndarray:
        """A noisy version of the motion delta, drawn from the model."""
        rot1, trans, rot2 = decompose(delta)
        sd = np.sqrt(self.variances(rot1, trans, rot2))
        r1, tr, r2 = np.array([rot1, trans, rot2]) + sd * rng.standard_normal(3)
        return compose_motion(r1, tr, r2)


def predict(pose, cov, delta, Q):
    """EKF prediction: pose (3,) and cov (3, 3) moved by delta (3,) with noise Q (3, 3).

    x' = x (+) delta; F = d x'/d x, G = d x'/d delta; P' = F P F^T + G Q G^T.
    """
    c, s = np.cos(pose[2]), np.sin(pose[2])
    dx, dy = delta[0], delta[1]
    new = np.array([pose[0] + c * dx - s * dy, pose[1] + s * dx + c * dy,
                    wrap_pi(pose[2] + delta[2])])
    F = np.array([[1.0, 0.0, -s * dx - c * dy], [0.0, 1.0, c * dx - s * dy], [0.0, 0.0, 1.0]])
    G = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return new, F @ cov @ F.T + G @ Q @ G.T
