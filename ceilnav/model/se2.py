"""Planar rigid transforms (x, y, theta), vectorised over leading axes.

A pose ``T_world_robot = (x, y, theta)`` maps robot-frame points to the world:
``p_world = R(theta) p_robot + (x, y)``.

Example:
    >>> import numpy as np
    >>> a = np.array([1.0, 2.0, np.pi / 2])
    >>> np.allclose(compose(a, inverse(a)), 0.0)
    True
"""

from __future__ import annotations

import numpy as np

from ceilnav.model.angles import wrap_pi


def rot2(theta):
    """Rotation matrices R(theta), shape (..., 2, 2)."""
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def compose(a, b):
    """a * b for poses of shape (..., 3): first b, then a."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    x = a[..., 0] + c * b[..., 0] - s * b[..., 1]
    y = a[..., 1] + s * b[..., 0] + c * b[..., 1]
    return np.stack([x, y, wrap_pi(a[..., 2] + b[..., 2])], -1)


def inverse(a):
    """a^-1 for poses of shape (..., 3)."""
    a = np.asarray(a, float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    x = -c * a[..., 0] - s * a[..., 1]
    y = s * a[..., 0] - c * a[..., 1]
    return np.stack([x, y, wrap_pi(-a[..., 2])], -1)


def between(a, b):
    """a^-1 * b: the motion from pose a to pose b, expressed in a's frame."""
    return compose(inverse(a), b)


def transform_points(pose, p):
    """Map robot-frame points p (..., 2) to the world through pose (..., 3)."""
    pose, p = np.asarray(pose, float), np.asarray(p, float)
    c, s = np.cos(pose[..., 2]), np.sin(pose[..., 2])
    return np.stack([pose[..., 0] + c * p[..., 0] - s * p[..., 1],
                     pose[..., 1] + s * p[..., 0] + c * p[..., 1]], -1)


def inverse_transform_points(pose, p):
    """Map world points p (..., 2) into the frame of pose (..., 3)."""
    pose, p = np.asarray(pose, float), np.asarray(p, float)
    c, s = np.cos(pose[..., 2]), np.sin(pose[..., 2])
    dx, dy = p[..., 0] - pose[..., 0], p[..., 1] - pose[..., 1]
    return np.stack([c * dx + s * dy, -s * dx + c * dy], -1)
