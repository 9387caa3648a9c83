"""Wheel odometry with drift, from true poses: the Probabilistic Robotics odometry model.

Each true motion between consecutive poses is perturbed by ``OdometryNoise.sample`` (alpha1..4,
the same model the localizer predicts with) and by a scale error of the wheels, then integrated.

Example:
    >>> import numpy as np
    >>> truth = np.c_[np.linspace(0, 1, 11), np.zeros(11), np.zeros(11)]
    >>> odo = simulate_odometry(truth, np.random.default_rng(0), scale_error=0.01,
    ...                         noise=OdometryNoise(alpha=(0, 0, 0, 0)))
    >>> round(float(odo[-1, 0]), 6)
    1.01
"""

from __future__ import annotations

import numpy as np

from ceilnav.model import se2
from ceilnav.model.odometry import OdometryNoise


def simulate_odometry(true_poses, rng, noise: OdometryNoise = OdometryNoise(),
                      scale_error: float = 0.0, start=None) -> np.ndarray:
    """Integrated odometry poses (N, 3) for true poses (N, 3).

    scale_error: relative error of the distance travelled (0.01: odometry reads 1 % long).
    start: the odometry frame's first reading (default: the first true pose).
    """
    true_poses = np.asarray(true_poses, float)
    out = np.empty_like(true_poses)
    out[0] = true_poses[0] if start is None else start
    deltas = se2.between(true_poses[:-1], true_poses[1:])
    for i, d in enumerate(deltas):
        d = d.copy()
        d[:2] *= 1.0 + scale_error
        moved = np.abs(d).max() > 0
        noisy = noise.sample(d, rng) if moved else d
        out[i + 1] = se2.compose(out[i], noisy)
    return out
