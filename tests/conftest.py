"""Shared test set-up: bytecode is written, hypothesis runs derandomized (every run draws the
same examples), one demo run is shared."""

import os
import sys

# A machine that sets PYTHONDONTWRITEBYTECODE makes every Python process of the run (the xdist
# workers, the commands run as subprocesses, the detector's spawned workers) compile scipy,
# matplotlib, mrcal and numba from source again: about 10 s each. The run writes the bytecode
# (into .venv and the __pycache__ folders git ignores) and every later process reads it.
os.environ.pop("PYTHONDONTWRITEBYTECODE", None)
sys.dont_write_bytecode = False

import matplotlib  # noqa: E402
from hypothesis import HealthCheck, settings  # noqa: E402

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
