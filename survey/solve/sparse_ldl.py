"""The bundle adjustment's sparse LDL^T (QDLDL): ``ceilnav.estimation.sparse_ldl``, re-exported
under the survey's name."""

from ceilnav.estimation.sparse_ldl import DampedLDL, NotPositiveDefinite, SparseLDL

__all__ = ["DampedLDL", "NotPositiveDefinite", "SparseLDL"]
