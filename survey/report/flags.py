"""Which crosses of a map deserve a look: the map's own flags and what a drive says about them.

- the map file's ``flags`` (written by survey solve, e.g. ``unseen``: an existing cross not seen
  where the map says it is);
- ``high_residual``: the cross's RMS pixel residual exceeds
  ``max(high_rms_factor * median over crosses, high_rms_floor_px)``; a cross that has moved (or
  was surveyed wrong) by a few centimetres is several pixels off in every frame while the others
  stay at the detector's noise;
- ``few_observations``: well in view in at least ``min_obs`` frames but matched fewer than
  ``min_obs`` times: a cross that is missing, covered, or too far off for the match gate (a
  cross the drive only glimpses is a matter of coverage, not of the map, and is not flagged).

Example:
    >>> import numpy as np
    >>> rms = np.array([0.2, 0.25, 0.22, 9.0, 0.2]); n = np.array([50, 40, 3, 45, 2])
    >>> flag_landmarks(list("ABCDE"), rms, n, np.array([50, 40, 30, 45, 2]), {})
    {'C': ['few_observations'], 'D': ['high_residual']}
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class FlagRules:
    """Thresholds of the drive-based flags."""

    high_rms_factor: float = 3.0
    high_rms_floor_px: float = 1.0
    min_obs: int = 5


def high_rms_threshold(rms_px, rules: FlagRules = FlagRules()) -> float:
    """The RMS (px) above which a cross is flagged ``high_residual``."""
    rms = np.asarray(rms_px, float)
    rms = rms[np.isfinite(rms)]
    med = float(np.median(rms)) if len(rms) else 0.0
    return max(rules.high_rms_factor * med, rules.high_rms_floor_px)


def flag_landmarks(ids, rms_px, n_obs, n_expected, map_flags: dict,
                   rules: FlagRules = FlagRules()) -> dict:
    """id -> list of flags, only for flagged crosses, in map order.

    ids (M,); rms_px (M,) NaN without observations; n_obs, n_expected (M,) ints;
    map_flags: the map's ``flags`` (id -> list of str), may be empty.
    """
    limit = high_rms_threshold(rms_px, rules)
    out = {}
    for j, lid in enumerate(ids):
        f = [str(x) for x in (map_flags.get(lid) or [])]
        if np.isfinite(rms_px[j]) and rms_px[j] > limit:
            f.append("high_residual")
        if n_expected[j] >= rules.min_obs and n_obs[j] < rules.min_obs:
            f.append("few_observations")
        if f:
            out[lid] = f
    return out


def map_flags_of(extra: dict) -> dict:
    """The map file's ``flags`` key (id -> list of flags), tolerant of a missing or odd key."""
    flags = extra.get("flags") if isinstance(extra, dict) else None
    if not isinstance(flags, dict):
        return {}
    return {str(k): ([v] if isinstance(v, str) else list(v or [])) for k, v in flags.items()}
