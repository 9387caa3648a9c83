"""Drives that people do when commissioning: lawnmower sweeps, loops, rotations in place, stops.

Each function returns true robot poses (N, 3) at a fixed frame rate, from speeds that a mobile
robot drives (defaults 0.5 m/s, 0.8 rad/s). Segments are joined with turns in place.

Example:
    >>> import numpy as np
    >>> poses = lawnmower((0.0, 0.0), (4.0, 3.0), lane=1.0, fps=10)
    >>> bool(np.allclose(poses[0], [0, 0, 0]))
    True
"""

from __future__ import annotations

import numpy as np

from ceilnav.model.angles import wrap_pi


class DriveBuilder:
    """Accumulates poses at ``fps`` frames per second from straight lines, turns and stops."""

    def __init__(self, start, fps: float = 10.0, speed: float = 0.5, turn_rate: float = 0.8):
        self.poses = [np.asarray(start, float)]
        self.dt, self.speed, self.turn_rate = 1.0 / fps, speed, turn_rate

    @property
    def pose(self) -> np.ndarray:
        return self.poses[-1]

    def turn_to(self, heading: float) -> "DriveBuilder":
        return self.rotate(float(wrap_pi(heading - self.pose[2])))

    def rotate(self, angle: float) -> "DriveBuilder":
        steps = int(np.ceil(abs(angle) / (self.turn_rate * self.dt)))
        p = self.pose
        for k in range(1, steps + 1):
            self.poses.append(np.array([p[0], p[1], wrap_pi(p[2] + angle * k / steps)]))
        return self

    def drive_to(self, x: float, y: float) -> "DriveBuilder":
        p = self.pose
        d = np.hypot(x - p[0], y - p[1])
        if d < 1e-9:
            return self
        self.turn_to(np.arctan2(y - p[1], x - p[0]))
        p = self.pose
        steps = int(np.ceil(d / (self.speed * self.dt)))
        for k in range(1, steps + 1):
            f = k / steps
            self.poses.append(np.array([p[0] + f * (x - p[0]), p[1] + f * (y - p[1]), p[2]]))
        return self

    def arc(self, radius: float, angle: float) -> "DriveBuilder":
        """Drive an arc of signed ``angle`` (left for positive) at the drive speed."""
        steps = int(np.ceil(abs(angle) * radius / (self.speed * self.dt)))
        p = self.pose
        for k in range(1, steps + 1):
            a = angle * k / steps
            dx = radius * np.sin(abs(a))
            dy = np.sign(angle) * radius * (1 - np.cos(a))
            c, s = np.cos(p[2]), np.sin(p[2])
            self.poses.append(np.array([p[0] + c * dx - s * dy, p[1] + s * dx + c * dy,
                                        wrap_pi(p[2] + a)]))
        return self

    def stop(self, seconds: float) -> "DriveBuilder":
        for _ in range(int(round(seconds / self.dt))):
            self.poses.append(self.pose.copy())
        return self

    def build(self) -> np.ndarray:
        return np.array(self.poses)


def lawnmower(origin, size, lane: float, fps: float = 10.0, speed: float = 0.5,
              turn_rate: float = 0.8) -> np.ndarray:
    """Back-and-forth lanes ``lane`` metres apart over a rectangle ``size`` from ``origin``."""
    x0, y0 = origin
    w, h = size
    b = DriveBuilder([x0, y0, 0.0], fps, speed, turn_rate)
    n_lanes = int(np.floor(h / lane)) + 1
    for i in range(n_lanes):
        y = y0 + i * lane
        xs = (x0, x0 + w) if i % 2 == 0 else (x0 + w, x0)
        if i:
            b.drive_to(xs[0], y)
        b.drive_to(xs[1], y)
    return b.build()


def loop(center, radius: float, turns: float = 1.0, fps: float = 10.0,
         speed: float = 0.5) -> np.ndarray:
    """A closed circular loop (counter-clockwise) that returns to its start."""
    cx, cy = center
    b = DriveBuilder([cx, cy - radius, 0.0], fps, speed)
    b.arc(radius, 2 * np.pi * turns)
    return b.build()


def calibration_bay(center, fps: float = 10.0, speed: float = 0.3, turn_rate: float = 0.6,
                    reach: float = 0.6) -> np.ndarray:
    """Rotations in place at a few spots plus some driving: what calibration needs."""
    cx, cy = center
    b = DriveBuilder([cx, cy, 0.0], fps, speed, turn_rate)
    b.rotate(2 * np.pi).stop(0.5)
    for dx, dy in [(reach, 0), (reach, reach), (-reach, reach), (-reach, -reach), (0, 0)]:
        b.drive_to(cx + dx, cy + dy).rotate(np.pi).stop(0.3)
    return b.build()
