"""The bundle adjustment's normal equations on a fixed pattern: ``ceilnav.estimation.normal``,
re-exported under the survey's name."""

from ceilnav.estimation.normal import NormalPattern, normal_equations, symmetric_from_upper

__all__ = ["NormalPattern", "normal_equations", "symmetric_from_upper"]
