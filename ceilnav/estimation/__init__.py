"""The least-squares core shared by calib and survey: observability and marginal covariances."""
