"""Shared test set-up: hypothesis runs derandomized, so every run draws the same examples."""

import matplotlib
from hypothesis import HealthCheck, settings

matplotlib.use("Agg")

settings.register_profile("ceilnav", derandomize=True, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.load_profile("ceilnav")


import pytest  # noqa: E402


@pytest.fixture(scope="session")
def demo_run(tmp_path_factory):
    """One `survey demo` run (seed 1) shared by the tests that read its files: (out, result)."""
    from cli.demo import run_demo

    out = tmp_path_factory.mktemp("demo")
    return out, run_demo(out, seed=1)
