"""Kidnapping: the robot is carried somewhere else; its wheels do not notice.

Example:
    >>> import numpy as np
    >>> truth = np.c_[np.arange(5.0), np.zeros(5), np.zeros(5)]
    >>> moved = kidnap(truth, at=2, to=np.array([10.0, 5.0, np.pi / 2]))
    >>> moved[2].tolist(), np.round(moved[3], 9).tolist()
    ([10.0, 5.0, 1.5707963267948966], [10.0, 6.0, 1.570796327])
"""

from __future__ import annotations

import numpy as np

from ceilnav.model import se2


def kidnap(true_poses, at: int, to) -> np.ndarray:
    """True poses with frame ``at`` moved to pose ``to`` and the rest of the drive carried along.

    The motion in the robot's own frame is unchanged after the kidnapping, so odometry simulated
    from the original poses is exactly what the robot's wheels would have reported.
    """
    out = np.array(true_poses, float)
    X = se2.compose(np.asarray(to, float), se2.inverse(out[at]))
    out[at:] = se2.compose(X, out[at:])
    return out
