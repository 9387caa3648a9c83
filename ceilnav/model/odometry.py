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

import math

import numpy as np


def decompose(delta):
    """(rot1, trans, rot2) of a motion delta = (dx, dy, dtheta) in the robot frame."""
    dx, dy, dth = float(delta[0]), float(delta[1]), float(delta[2])
    trans = math.hypot(dx, dy)
    if trans < 1e-9:
        return 0.0, 0.0, _wrap(dth)
    rot1 = math.atan2(dy, dx)
    if abs(rot1) > math.pi / 2:  # driving backwards
        rot1, trans = _wrap(rot1 + math.pi), -trans
    return rot1, trans, _wrap(dth - rot1)


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def relative_motion(odom_prev, odom_now) -> np.ndarray:
    """The motion delta (3,) between two odometry poses, in the frame of the first (se2.between)."""
    x0, y0, t0 = float(odom_prev[0]), float(odom_prev[1]), float(odom_prev[2])
    dx, dy = float(odom_now[0]) - x0, float(odom_now[1]) - y0
    c, s = math.cos(t0), math.sin(t0)
    return np.array([c * dx + s * dy, -s * dx + c * dy, _wrap(float(odom_now[2]) - t0)])


def compose_motion(rot1, trans, rot2):
    """The motion delta (3,) of (rot1, trans, rot2): inverse of ``decompose``."""
    return np.array([trans * math.cos(rot1), trans * math.sin(rot1), _wrap(rot1 + rot2)])


@dataclass(frozen=True)
class OdometryNoise:
    """alpha = (a1 rot/rot, a2 rot/trans [rad^2/m^2], a3 trans/trans, a4 trans/rot [m^2/rad^2])."""

    alpha: tuple[float, float, float, float] = (0.002, 0.0005, 0.0004, 0.0001)
    floor_xy: float = 1e-10  # m^2 per step (10 micrometres): keeps Q full rank
    floor_theta: float = 1e-12  # rad^2 per step

    def variances(self, rot1, trans, rot2):
        a1, a2, a3, a4 = self.alpha
        return (a1 * rot1 * rot1 + a2 * trans * trans,
                a3 * trans * trans + a4 * (rot1 * rot1 + rot2 * rot2),
                a1 * rot2 * rot2 + a2 * trans * trans)

    def covariance(self, delta) -> np.ndarray:
        """(3, 3) covariance of the motion delta (3,) in the robot frame at its start.

        Q = J diag(var) J^T with J = d(dx, dy, dtheta)/d(rot1, trans, rot2) =
        [[-trans sin rot1, cos rot1, 0], [trans cos rot1, sin rot1, 0], [1, 0, 1]].
        """
        rot1, trans, rot2 = decompose(delta)
        v1, vt, v2 = self.variances(rot1, trans, rot2)
        c, s = math.cos(rot1), math.sin(rot1)
        ts, tc = trans * s, trans * c
        qxx = ts * ts * v1 + c * c * vt + self.floor_xy
        qxy = -ts * tc * v1 + c * s * vt
        qyy = tc * tc * v1 + s * s * vt + self.floor_xy
        qxt, qyt = -ts * v1, tc * v1
        return np.array([[qxx, qxy, qxt], [qxy, qyy, qyt], [qxt, qyt, v1 + v2 + self.floor_theta]])

    def sample(self, delta, rng) -> np.ndarray:
        """A noisy version of the motion delta, drawn from the model."""
        rot1, trans, rot2 = decompose(delta)
        sd = np.sqrt(np.array(self.variances(rot1, trans, rot2)))
        r1, tr, r2 = np.array([rot1, trans, rot2]) + sd * rng.standard_normal(3)
        return compose_motion(r1, tr, r2)


def predict(pose, cov, delta, Q):
    """EKF prediction: pose (3,) and cov (3, 3) moved by delta (3,) with noise Q (3, 3).

    x' = x (+) delta; F = d x'/d x, G = d x'/d delta; P' = F P F^T + G Q G^T, with
    ``F = [[1, 0, a], [0, 1, b], [0, 0, 1]]`` (a, b: the derivatives of the new position by the
    heading) and ``G = blockdiag(R(theta), 1)``, multiplied out (3x3 numpy products cost more than
    the arithmetic).
    """
    x, y, th = float(pose[0]), float(pose[1]), float(pose[2])
    dx, dy = float(delta[0]), float(delta[1])
    c, s = math.cos(th), math.sin(th)
    new = np.array([x + c * dx - s * dy, y + s * dx + c * dy, _wrap(th + float(delta[2]))])
    a, b = -s * dx - c * dy, c * dx - s * dy
    (p00, p01, p02), (p10, p11, p12), (p20, p21, p22) = np.asarray(cov, float).tolist()
    (q00, q01, q02), (q10, q11, q12), (q20, q21, q22) = np.asarray(Q, float).tolist()
    f00, f01, f02 = p00 + a * p20, p01 + a * p21, p02 + a * p22  # F P
    f10, f11, f12 = p10 + b * p20, p11 + b * p21, p12 + b * p22
    g00, g01, g02 = c * q00 - s * q10, c * q01 - s * q11, c * q02 - s * q12  # G Q
    g10, g11, g12 = s * q00 + c * q10, s * q01 + c * q11, s * q02 + c * q12
    return new, np.array([
        [f00 + a * f02 + (c * g00 - s * g01), f01 + b * f02 + (s * g00 + c * g01), f02 + g02],
        [f10 + a * f12 + (c * g10 - s * g11), f11 + b * f12 + (s * g10 + c * g11), f12 + g12],
        [p20 + a * p22 + (c * q20 - s * q21), p21 + b * p22 + (s * q20 + c * q21), p22 + q22]])
