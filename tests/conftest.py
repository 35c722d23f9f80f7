"""Shared fixtures. Set MPSFLOW_FULL=1 to run the slow physics tests at full resolution."""

import os

import pytest

FULL = os.environ.get("MPSFLOW_FULL", "0") == "1"


@pytest.fixture(scope="session")
def full_resolution() -> bool:
    return FULL
