"""Prefect settings every gesturedb flow runs under (no telemetry, no heartbeat wait)."""
from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager

# Set before Prefect is imported anywhere: the machine has no internet and must not try to reach it.
os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
os.environ.setdefault("DO_NOT_TRACK", "1")
# Dask's scheduler, nannies and workers (also the worker processes, which inherit this) log every start and
# stop at INFO; the flows print their own progress.
os.environ.setdefault("DASK_LOGGING__DISTRIBUTED", "warning")


@contextmanager
def flow_settings() -> Iterator[None]:
    """Run flows without the per-run heartbeat wait."""
    from prefect.settings import PREFECT_FLOWS_HEARTBEAT_FREQUENCY, temporary_settings

    with temporary_settings(updates={PREFECT_FLOWS_HEARTBEAT_FREQUENCY: None}):
        yield

# Model loading prints progress bars by default; flows report their own progress.
os.environ.setdefault("HF_HUB_DISABLE_PROGRESS_BARS", "1")
os.environ.setdefault("TRANSFORMERS_VERBOSITY", "error")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
