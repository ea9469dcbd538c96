"""Shared test settings."""

import os

from hypothesis import HealthCheck, settings

settings.register_profile(
    "project", deadline=None, max_examples=60, suppress_health_check=[HealthCheck.too_slow]
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "project"))


def pytest_configure(config):
    config.addinivalue_line(
        "markers", "realtime: depends on wall-clock scheduling (tolerances from the measured "
        "latency, docs/hardware.md); deselect with -m 'not realtime'")
