"""Shared fixtures: the ../shared folder, one Prefect test server per session, small demo takes."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
os.environ.setdefault("DO_NOT_TRACK", "1")
os.environ.setdefault("PREFECT_LOGGING_LEVEL", "WARNING")

SHARED = Path(__file__).resolve().parents[1].parent / "shared"


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    """../shared beside the checkout; tests using it skip when it is absent (a fresh clone elsewhere)."""
    if not (SHARED / "fixtures").is_dir():
        pytest.skip(f"../shared fixtures not found at {SHARED}: real-file tests skipped")
    return SHARED


@pytest.fixture(scope="session")
def prefect_harness():
    """One temporary Prefect server and database for every flow test of the session."""
    from prefect.testing.utilities import prefect_test_harness

    from flows.settings import flow_settings

    with prefect_test_harness(server_startup_timeout=60), flow_settings():
        yield
