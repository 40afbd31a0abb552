"""Where a flow's tasks run: a thread pool here, a Dask LocalCluster of processes, or a running Dask scheduler.

`--runner threads` (default), `--runner dask-local:N`, `--runner dask://HOST:PORT`; the Dask ones go through
prefect-dask's DaskTaskRunner, so tasks are the same Prefect tasks with the same retries and states.
"""
from __future__ import annotations

import logging
import os
import re
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

RUNNER_FORMS = "threads, dask-local:N (N worker processes) or dask://HOST:PORT (a running Dask scheduler)"


@dataclass(frozen=True)
class RunnerSpec:
    """A parsed --runner value."""

    kind: str  # threads, dask-local, dask
    workers: int = 0  # threads or local worker processes; 0: CPU count
    address: str | None = None  # tcp://HOST:PORT of a Dask scheduler

    @property
    def is_dask(self) -> bool:
        return self.kind != "threads"


def parse_runner(text: str, workers: int = 0) -> RunnerSpec:
    """A RunnerSpec from `--runner` (and `--workers` for the thread pool); ValueError names the forms."""
    if text == "threads":
        return RunnerSpec("threads", workers or os.cpu_count() or 1)
    local = re.fullmatch(r"dask-local:(\d+)", text)
    if local and int(local.group(1)) > 0:
        return RunnerSpec("dask-local", int(local.group(1)))
    remote = re.fullmatch(r"dask://([^:/\s]+):(\d+)", text)
    if remote:
        return RunnerSpec("dask", address=f"tcp://{remote.group(1)}:{remote.group(2)}")
    raise ValueError(f"--runner {text!r}: give {RUNNER_FORMS}")


def task_runner(spec: RunnerSpec):
    """The Prefect task runner of a spec."""
    if not spec.is_dask:
        from prefect.task_runners import ThreadPoolTaskRunner

        return ThreadPoolTaskRunner(max_workers=spec.workers)
    from prefect_dask import DaskTaskRunner

    if spec.kind == "dask":
        return DaskTaskRunner(address=spec.address)
    # One thread per worker process: the work is numpy/torch, which use the cores themselves, and each
    # thread keeps its own lake connection. No dashboard (nothing to reach it from here). Errors only: a clean
    # shutdown otherwise logs "Worker process still alive after 4.0 seconds, killing" for an idle worker.
    return DaskTaskRunner(cluster_class="distributed.LocalCluster", cluster_kwargs=local_cluster_kwargs(spec.workers))


def local_cluster_kwargs(workers: int) -> dict:
    """The LocalCluster of dask-local:N: N worker processes of one thread, no dashboard, errors only."""
    return {"n_workers": workers, "processes": True, "threads_per_worker": 1, "dashboard_address": None,
            "silence_logs": logging.ERROR}


# scheduler address -> the dask-local:N that a command's one cluster stands for (the runs table's name for it)
_SHARED_LOCAL: dict[str, str] = {}


@contextmanager
def one_cluster_for_all_flows(runner: str, workers: int = 0) -> Iterator[str]:
    """The --runner to give each flow of a command that runs several (the demo): for dask-local:N one
    LocalCluster for all of them, started here, so its workers start and import once instead of once per
    flow; any other runner as it is. The runs table still says dask-local:N."""
    spec = parse_runner(runner, workers)
    if spec.kind != "dask-local":
        yield runner
        return
    from distributed import LocalCluster

    from flows.settings import flow_settings

    # the workers inherit the Prefect API URL at their start, so the settings come first
    with flow_settings(), workers_reach_this_prefect(spec), LocalCluster(**local_cluster_kwargs(spec.workers)) as cluster:
        address = cluster.scheduler_address
        _SHARED_LOCAL[address] = f"dask-local:{spec.workers}"
        try:
            yield address.replace("tcp://", "dask://")
        finally:
            _SHARED_LOCAL.pop(address, None)


def current_run_id() -> str | None:
    """The id of the Prefect flow run this is called from (None outside one)."""
    from prefect.context import FlowRunContext

    ctx = FlowRunContext.get()
    return str(ctx.flow_run.id) if ctx is not None and ctx.flow_run is not None else None


def describe_task_runner() -> str:
    """The running flow's task runner as a --runner value, for the `runs` table."""
    from prefect.context import FlowRunContext

    ctx = FlowRunContext.get()
    runner = ctx.task_runner if ctx is not None else None
    name = type(runner).__name__
    if name == "DaskTaskRunner":
        address = getattr(runner, "address", None)
        if address:
            return _SHARED_LOCAL.get(address) or address.replace("tcp://", "dask://")
        return f"dask-local:{(getattr(runner, 'cluster_kwargs', None) or {}).get('n_workers', '?')}"
    if name == "ThreadPoolTaskRunner":
        return f"threads:{getattr(runner, '_max_workers', None) or getattr(runner, 'max_workers', '?')}"
    return name


@contextmanager
def workers_reach_this_prefect(spec: RunnerSpec) -> Iterator[None]:
    """Local Dask workers report to this process's Prefect API instead of each starting a server of its own.

    With no PREFECT_API_URL (neither set nor the shared server of flows/server.py, which `flow_settings`
    puts there and in the environment), Prefect runs a temporary server for the process. Tasks reach the workers with
    the settings of the flow run, so the server's URL goes into those settings (and the environment the
    worker processes inherit) while the flow runs. Workers on other machines (`dask://`) need a
    PREFECT_API_URL that reaches a shared server.
    """
    from prefect.settings import PREFECT_API_URL, temporary_settings

    if spec.kind != "dask-local" or PREFECT_API_URL.value() or os.environ.get("PREFECT_API_URL"):
        yield
        return
    from prefect.server.api.server import SubprocessASGIServer

    server = SubprocessASGIServer()  # the one this process's Prefect client uses: one per process
    server.start()
    os.environ["PREFECT_API_URL"] = server.api_url
    try:
        with temporary_settings(updates={PREFECT_API_URL: server.api_url}):
            yield
    finally:
        os.environ.pop("PREFECT_API_URL", None)
