"""Is the input what the model says? Running tests of the localizer's fits against their sigmas.

A fit can be tight and wrong when the input is off in a way the model does not know: angles in
another convention (one arm instead of the symmetric mean, docs/conventions.md), a scale error
(wrong h or focal length), a wrong mount yaw, a mirrored calibration, the map of another
building. Every such error leaves a trace in the residuals of the crosses that were matched, in
the detections that land next to a map cross but fail its gate, or in the correction the crosses
make to the odometry's prediction. ``ConsistencyMonitor`` keeps these over the last ``window``
frames in which the best hypothesis was updated and not contradicted, and names what fails:

- ``angles``: the post-fit angle residuals e_t (n of them over the window), each against its
  variance R_tt: ``A = sum e_t^2 / R_tt`` is chi-square with about n dof for honest input. It
  fails when ``P[chi2(n) >= A] < p_false`` and ``A / n > nis_ratio`` (residuals twice their
  sigma: a sigma a little too small is no reason to distrust a pose).
- ``angle bias``: the weighted mean ``b = sum (e_t / R_tt) / sum (1 / R_tt)`` has standard error
  ``s_b = (sum 1 / R_tt)^-1/2``; it fails when ``|b| > bias_z s_b`` and ``|b| > bias_sigmas``
  times the residuals' typical sigma.
- ``positions``: the same chi-square test on the position parts ``e_xy^T R_xy^-1 e_xy`` (2n dof):
  a scale or lens error.
- ``near misses``: detections that no cross explains (outside the gate) but that lie within
  ``near_miss_m`` of a map cross. A false detection does so rarely (0.5 % of them on a 1.2 m
  grid); a real cross whose angle or position is systematically off, always. It fails when at
  least ``near_miss_count`` of them, at as many different map crosses (one cross moved since
  the survey is the map's error, not the input's), make more than ``near_miss_share`` of the
  window's crosses.
- ``motion``: the correction d the crosses make to the predicted pose has covariance
  ``P_prior - P_post`` for a consistent filter, so ``d^T (P_prior - P_post)^-1 d`` is chi-square
  with 3 dof per frame; tested like the angles. A wrong mount yaw turns the camera's motion
  against the odometry's: each step lands beside the prediction.

While a test fails the localizer reports no pose as 'ok' ('ambiguous', with the reason).
``summary`` gives the drive's totals for a user's warning: the angle residuals' mean and spread,
the position residuals against their sigma, the near misses, the motion test, and how many
detections no cross explained.

Example:
    >>> import numpy as np
    >>> mon = ConsistencyMonitor()
    >>> for _ in range(20):  # 4 crosses a frame, angle residuals of 1.5 deg at a 0.3 deg sigma
    ...     var = np.radians(0.3) ** 2
    ...     e = np.radians(1.5)
    ...     why = mon.add(4, 4, (), (4 * e * e / var, 8.0, 4 * e / var, 4 / var, 4 * e * e, 3.0))
    >>> why[:33]
    'angles disagree with the map: mea'
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2


@dataclass(frozen=True)
class ConsistencyConfig:
    """The tests' windows and thresholds (module docstring)."""

    window: int = 20  # frames
    p_false: float = 1e-6  # tail probability of each chi-square test
    nis_ratio: float = 4.0  # and the mean NIS per dof must exceed this
    min_matches: int = 8  # matched detections in the window before the tests speak
    bias_z: float = 5.0
    bias_sigmas: float = 1.5
    near_miss_m: float = 0.05  # m, on the ceiling
    near_miss_count: int = 3
    near_miss_share: float = 0.05


# fields of a frame's record: detections, matched, near misses, fit_stats' six, motion frames
_N_DET, _N_MATCH, _N_NEAR, _A, _P, _EW, _W, _E2, _MOTION, _N_MOTION = range(10)


class ConsistencyMonitor:
    """Running consistency tests over the last frames (module docstring)."""

    def __init__(self, config: ConsistencyConfig = ConsistencyConfig()):
        self.config = config
        self._frames: deque = deque()
        self._sum = [0.0] * 10  # window sums: the record's 9 fields and the motion frames
        self._total = [0.0] * 10  # the drive's
        self._counts: dict[str, int] = {}  # failing test -> frames
        self._near: dict[int, int] = {}  # map cross -> near misses in the window
        self._near_total: set[int] = set()

    def add(self, n_det: int, n_match: int, near: tuple, fit) -> str:
        """One frame's record: detections, matched, the map crosses of its near misses and the
        fit's ``fit_stats`` (six floats); returns the verdict on the window with it."""
        a, p, ew, w, e2, motion = fit
        has_motion = 1.0 if n_match > 0 and math.isfinite(motion) else 0.0
        rec = (n_det, n_match, len(near), a, p, ew, w, e2, motion if has_motion else 0.0,
               has_motion, near)
        _accumulate(self._sum, rec, 1.0)
        _accumulate(self._total, rec, 1.0)
        for j in near:
            self._near[j] = self._near.get(j, 0) + 1
            self._near_total.add(j)
        frames = self._frames
        frames.append(rec)
        if len(frames) > self.config.window:
            old = frames.popleft()
            _accumulate(self._sum, old, -1.0)
            for j in old[10]:
                if self._near[j] == 1:
                    del self._near[j]
                else:
                    self._near[j] -= 1
        return self.verdict()

    def verdict(self) -> str:
        """'' when the window passes every test, else the first failing test's reason."""
        reason = _judge(self._sum, self.config, len(self._near))
        if reason:
            key = reason.split(":", 1)[0]
            self._counts[key] = self._counts.get(key, 0) + 1
        return reason

    def summary(self) -> list[str]:
        """Warnings for the whole drive: each test that failed, on how many frames, with the
        drive's totals (empty when every frame passed)."""
        out = []
        for key, n in sorted(self._counts.items(), key=lambda kv: -kv[1]):
            out.append(f"{key}: failed on {n} frame{'s' * (n != 1)}")
        if out:
            msg = _judge(self._total, self.config, len(self._near_total), every=True)
            if msg:
                out.append("over the drive: " + msg)
        return out


def _judge(s, cfg: ConsistencyConfig, near_crosses: int, every: bool = False) -> str:
    """The reasons a window (or the drive's totals, ``every``: all of them) fails the tests;
    near_crosses: the number of different map crosses with near misses."""
    n = s[_N_MATCH]
    found = []
    if n >= cfg.min_matches and s[_W] > 0:
        mean = s[_EW] / s[_W]
        # |mean| beyond bias_z standard errors (W^-1/2) and bias_sigmas typical sigmas
        # ((n / W)^1/2), compared squared
        m2w = mean * mean * s[_W]
        bias_ok = m2w <= cfg.bias_z ** 2 or m2w <= cfg.bias_sigmas ** 2 * n
        if not bias_ok or _fails(s[_A], n, cfg):
            sig = math.sqrt(n / s[_W])  # typical angle sigma (rad)
            spread = math.sqrt(max(s[_E2] / n - mean * mean, 0.0))
            found.append(f"angles disagree with the map: mean {math.degrees(mean):+.2f} deg, "
                         f"spread {math.degrees(spread):.2f} deg against a sigma of "
                         f"{math.degrees(sig):.2f} deg ({int(n)} crosses)")
        if _fails(s[_P], 2 * n, cfg):
            found.append(f"positions disagree with the map: residuals "
                         f"{math.sqrt(s[_P] / (2 * n)):.1f} times their sigma (RMS; a wrong "
                         f"scale f/h, lens or mirroring?)")
    near, seen = s[_N_NEAR], s[_N_MATCH] + s[_N_NEAR]
    if near >= cfg.near_miss_count and near_crosses >= cfg.near_miss_count \
            and near > cfg.near_miss_share * seen:
        found.append(f"near misses: {int(near)} of {int(seen)} detections at a map cross "
                     f"({near_crosses} crosses) fail its gate (angle convention, scale or "
                     f"calibration off?)")
    m = s[_N_MOTION]
    if m >= 3 and _fails(s[_MOTION], 3 * m, cfg):
        found.append(f"motion disagrees with the odometry: corrections "
                     f"{math.sqrt(s[_MOTION] / (3 * m)):.1f} times their sigma (RMS; a wrong "
                     f"mount yaw or odometry?)")
    if every:
        unexplained = s[_N_DET] - s[_N_MATCH]
        if s[_N_DET] and unexplained > 0.2 * s[_N_DET]:
            found.append(f"{int(unexplained)} of {int(s[_N_DET])} detections matched no cross")
        return "; ".join(found)
    return found[0] if found else ""


def _accumulate(s: list, rec: tuple, sign: float) -> None:
    """s += sign * rec[:10], in place (written out: this runs every frame)."""
    s[0] += sign * rec[0]
    s[1] += sign * rec[1]
    s[2] += sign * rec[2]
    s[3] += sign * rec[3]
    s[4] += sign * rec[4]
    s[5] += sign * rec[5]
    s[6] += sign * rec[6]
    s[7] += sign * rec[7]
    s[8] += sign * rec[8]
    s[9] += sign * rec[9]


def _fails(nis_sum: float, dof: float, cfg: ConsistencyConfig) -> bool:
    return nis_sum > cfg.nis_ratio * dof and chi2.sf(nis_sum, dof) < cfg.p_false
