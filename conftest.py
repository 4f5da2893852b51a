"""Test-wide settings for every pytest run in the repository.

Property tests draw their cases from a fixed seed (derandomize) so that `make test` on a clean
clone gives the same verdict every time; the example database is off so nothing is carried over
between runs. Explore new cases with `pytest --hypothesis-profile=explore`. The run directories
of commands a test runs in-process go under pytest's temporary root, not into the checkout.
"""

import os

import pytest
from hypothesis import HealthCheck, settings

settings.register_profile(
    "repeatable",
    derandomize=True,
    database=None,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.register_profile("explore", deadline=None, database=None)
settings.load_profile("repeatable")


@pytest.fixture(autouse=True)
def _run_directories_in_tmp(
    tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The host commands a test runs in-process write their run directories (`runs/`, see
    critter.rundir) under pytest's temporary root, not in the checkout, unless the test names
    its own `CRITTER_RUNS`."""
    if "CRITTER_RUNS" not in os.environ:
        monkeypatch.setenv("CRITTER_RUNS", str(tmp_path_factory.getbasetemp() / "runs"))
