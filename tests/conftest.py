"""Shared test set-up: hypothesis runs derandomized, so every run draws the same examples."""

import matplotlib
from hypothesis import HealthCheck, settings

matplotlib.use("Agg")

settings.register_profile("ceilnav", derandomize=True, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.load_profile("ceilnav")
