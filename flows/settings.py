"""Prefect settings every gesturedb flow runs under: no telemetry, no heartbeat wait, a shared API server, and
no third-party log noise (progress bars, shutdown tracebacks, queue-drain warnings).

Import this module before Prefect, torch or the Hugging Face libraries: its environment variables are read
when those are imported. `gesturedb.cli` imports it first.
"""
from __future__ import annotations

import logging
import os
from collections.abc import Iterator
from contextlib import contextmanager

# The machine has no internet and must not try to reach it.
os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
os.environ.setdefault("DO_NOT_TRACK", "1")
# Dask's scheduler, nannies and workers (also the worker processes, which inherit this) log every start and
# stop at INFO; the flows print their own progress.
os.environ.setdefault("DASK_LOGGING__DISTRIBUTED", "warning")
# Model loading prints progress bars by default ("Loading weights", downloads); flows report their own progress.
os.environ.setdefault("HF_HUB_DISABLE_PROGRESS_BARS", "1")
os.environ.setdefault("TRANSFORMERS_VERBOSITY", "error")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
# When Prefect starts a temporary API server of its own (PREFECT_API_URL unset and GESTUREDB_PREFECT_SERVER=
# temporary, or the shared server of flows/server.py unavailable), it inherits this environment: without the
# services that only consume events, it has nothing to flush, and nothing to print tracebacks about, when the
# process stops it at exit.
for _service in ("TASK_RUN_RECORDER", "EVENT_PERSISTER", "EVENT_LOGGER", "TRIGGERS"):
    os.environ.setdefault(f"PREFECT_SERVER_SERVICES_{_service}_ENABLED", "false")

# Loggers of Prefect's client that warn about routine work: the events queue still draining at exit.
QUIET_LOGGERS = ("EventsWorker", "prefect.events.clients")


def torch_threads(sharing: int = 1) -> int:
    """Threads for torch in one of `sharing` parallel tasks: OMP_NUM_THREADS when it is set, else every CPU this
    process may run on, split among them."""
    # OMP_NUM_THREADS is how a user, a batch scheduler or a test runner that shares the machine limits torch.
    limit = os.environ.get("OMP_NUM_THREADS", "").strip()
    if limit.isdigit() and int(limit) > 0:
        cpus = int(limit)
    else:  # the CPUs this process may use (Linux), or the machine's
        cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    return max(1, cpus // max(1, sharing))


def quiet_prefect_logs() -> None:
    """Only errors from the loggers of QUIET_LOGGERS."""
    for name in QUIET_LOGGERS:
        logging.getLogger(name).setLevel(logging.ERROR)


@contextmanager
def flow_settings() -> Iterator[None]:
    """Run flows without the per-run heartbeat wait, against the shared local API server when no
    PREFECT_API_URL is set (flows/server.py; Prefect's own temporary server when that is unavailable)."""
    from prefect.settings import PREFECT_API_URL, PREFECT_FLOWS_HEARTBEAT_FREQUENCY, temporary_settings

    quiet_prefect_logs()
    updates: dict = {PREFECT_FLOWS_HEARTBEAT_FREQUENCY: None}
    url = None
    if not PREFECT_API_URL.value():
        from flows.server import shared_api_url

        url = shared_api_url()
    if url:
        updates[PREFECT_API_URL] = url
        os.environ["PREFECT_API_URL"] = url  # Dask worker processes started by the flow inherit it
    try:
        with temporary_settings(updates=updates):
            yield
    finally:
        if url and os.environ.get("PREFECT_API_URL") == url:
            del os.environ["PREFECT_API_URL"]
