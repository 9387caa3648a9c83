"""The least-squares core shared by calib and survey.

- ``lm``: the one Levenberg-Marquardt driver (robust IRLS; damping schedules; stop reasons).
- ``robust``: the Huber loss and its IRLS weight (``rho = x^2 / 2`` inside the threshold).
- ``residuals``: the odometry (between-poses) factor with its Jacobians, ``odometry_factors``.
  The planar algebra it shares with the cross factor is ``ceilnav.model.factors``.
- Linear-solver parts the driver takes: ``sparse_ldl`` (QDLDL on a fixed pattern, the survey's),
  ``banded_schur`` (banded Cholesky and a Schur complement, `calib ceiling`'s),
  ``sparse_schur`` (sparse LU and a Schur complement, `survey solve --refine-calib`'s); the
  normal equations on a fixed pattern: ``normal`` (its compiled scatter: ``_kernels``).
- ``observability``: marginal covariances of calibration parameters, greedy fixing.

Nothing is imported here: ``from ceilnav.estimation.lm import minimize``.
"""
