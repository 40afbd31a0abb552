"""Prefect flow `ingest`: mapped tasks parse a few takes each; the flow commits whole takes, a group per transaction."""
from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

from prefect import flow, task, unmapped
from prefect.cache_policies import NO_CACHE
from prefect.futures import as_completed
from prefect.task_runners import ThreadPoolTaskRunner

import flows.settings  # noqa: F401  (environment first)
from flows.ingest_plan import (
    IngestSummary,
    LakeState,
    TakeOutcome,
    ingest_options,
    progress_line,
    skip_reason,
    skipped_files_line,
)
from flows.runners import current_run_id, describe_task_runner, parse_runner, task_runner, workers_reach_this_prefect
from pipeline.contract import PIPELINE_VERSION
from pipeline.datasets import detect_recipe
from pipeline.datasets import recipe as dataset_recipe
from pipeline.datasets.options import IngestOptions, commit_id_for
from pipeline.datasets.recipe import keep_take_types
from pipeline.errors import InputError
from pipeline.formats.fingerprints import source_hashes
from pipeline.formats.sources import TakeSource
from warehouse.catalog import build_catalog
from warehouse.maintenance import compact, maintain
from warehouse.rows import error_table, joint_map_table, skeleton_table, take_tables
from warehouse.runs import record_run
from warehouse.store import TakeRows, Warehouse


def _error_rows(source: TakeSource, exc: BaseException, severity: str, attempt: str | None,
                file: str | None = None, stage: str | None = None, message: str | None = None) -> list[dict]:
    return [{"take_id": source.take_id, "file": file or getattr(exc, "path", "") or "",
             "stage": stage or getattr(exc, "stage", "io"), "error_class": type(exc).__name__,
             "message": message or str(exc), "severity": severity, "attempt_commit_id": attempt,
             "pipeline_version": PIPELINE_VERSION, "at": datetime.now(timezone.utc)}]


@dataclass
class PreparedTake:
    """A take read and turned into rows by its task, waiting in the flow for its group commit."""

    outcome: TakeOutcome
    rows: TakeRows


IO_RETRIES = 2  # another try or two for a take whose files could not be read (network disks, files in flux)


def ingest_take(source: TakeSource, wh: Warehouse, options: IngestOptions,
                committed: dict[str, str], failed_before: dict[str, str],
                dataset: str = "beat", stats: dict[str, str] | None = None) -> TakeOutcome | PreparedTake:
    """Parse one take into its rows (the flow commits them, a group at a time), or record why it failed; skip
    it when its sources are unchanged (files whose path, size and mtime match the last ingest are not hashed)."""
    t0 = time.perf_counter()
    hashes, source_stat = source_hashes(source, (stats or {}).get(source.take_id))
    commit_id = commit_id_for(hashes, options, PIPELINE_VERSION, dataset)
    why = skip_reason(source.take_id, commit_id, committed, failed_before)
    if why is not None:
        return TakeOutcome(source.take_id, "skipped", why, seconds=time.perf_counter() - t0)
    speaker = source.speaker_id
    try:
        take = dataset_recipe(dataset).process(source, options)
    except InputError as exc:
        wh.record_errors(speaker, source.take_id, error_table(_error_rows(source, exc, "error", commit_id)))
        return TakeOutcome(source.take_id, "failed", str(exc), seconds=time.perf_counter() - t0)
    tables = take_tables(take, hashes, commit_id, datetime.now(timezone.utc), source_stat)
    warnings = [r for w in take.warnings for r in _error_rows(source, Warning(w.message), "warning", commit_id,
                                                              file=w.file, stage=w.stage, message=w.message)]
    rows = TakeRows(speaker, source.take_id, commit_id, tables,
                    (take.skeleton.skeleton_id, skeleton_table(take.skeleton, source.take_id)),
                    (take.joint_map.name, joint_map_table(take.joint_map)),
                    error_table(warnings) if warnings else None)
    return PreparedTake(TakeOutcome(source.take_id, "ok", "; ".join(w.message for w in take.warnings),
                                    source_frames=take.source_frames, n_frames=take.n_frames,
                                    seconds=time.perf_counter() - t0, warnings=len(take.warnings)), rows)


@task(name="ingest-takes", task_run_name="ingest-{sources[0].take_id}", cache_policy=NO_CACHE)
def ingest_takes(sources: list[TakeSource], wh: Warehouse, options: IngestOptions, committed: dict[str, str],
                 failed_before: dict[str, str], dataset: str = "beat",
                 stats: dict[str, str] | None = None) -> list[TakeOutcome | PreparedTake]:
    """A few takes, one after another, each as `ingest_take` (one Prefect task for several takes: its
    orchestration costs about as much as parsing a take). A take that raised fails alone, with its error row;
    I/O trouble is tried again first (bad input would fail the same way)."""
    out: list[TakeOutcome | PreparedTake] = []
    for source in sources:
        for attempt in range(IO_RETRIES + 1):
            t0 = time.perf_counter()
            try:
                out.append(ingest_take(source, wh, options, committed, failed_before, dataset, stats))
                break
            except Exception as exc:  # recorded as the take's failure; the others go on
                if isinstance(exc, OSError) and attempt < IO_RETRIES:
                    time.sleep(0.5)
                    continue
                wh.record_errors(source.speaker_id, source.take_id, error_table(_error_rows(source, exc, "error", None)))
                out.append(TakeOutcome(source.take_id, "failed", f"{type(exc).__name__}: {exc}",
                                       seconds=time.perf_counter() - t0))
                break
    return out


def batches(sources: list[TakeSource], workers: int, most: int = 8) -> list[list[TakeSource]]:
    """Takes in batches of one Prefect task each: about four per worker, at most `most` takes a batch."""
    size = max(1, min(most, -(-len(sources) // max(1, 4 * workers))))
    return [sources[i:i + size] for i in range(0, len(sources), size)]


@dataclass
class GroupCommit:
    """Takes waiting for their commit: one transaction for up to `max_takes` or `max_bytes` of rows, or for
    what arrived in `max_wait_s`, so that commits cost per group what they used to cost per take. Groups
    start at one take and double up to `max_takes`, so the first take lands (and says so) at once."""

    wh: Warehouse
    quiet: bool
    total: int
    max_takes: int = 32
    max_bytes: int = 256 << 20
    max_wait_s: float = 5.0
    pending: list[PreparedTake] = field(default_factory=list)
    done: int = 0
    since: float = 0.0
    target: int = 1  # takes in the next group: 1, 2, 4, ... max_takes

    def add(self, prepared: PreparedTake) -> list[TakeOutcome]:
        """Queue one take; the outcomes of a group when this take completed it."""
        if not self.pending:
            self.since = time.perf_counter()
        self.pending.append(prepared)
        full = (len(self.pending) >= self.target or sum(p.rows.nbytes for p in self.pending) >= self.max_bytes
                or time.perf_counter() - self.since >= self.max_wait_s)
        return self.flush() if full else []

    def flush(self) -> list[TakeOutcome]:
        """Commit what waits (whole takes, one transaction) and print each take's progress line."""
        if not self.pending:
            return []
        group, self.pending = self.pending, []
        self.target = min(self.max_takes, 2 * self.target)
        try:
            self.wh.commit_takes([p.rows for p in group])
        except Exception:  # one take's rows must not cost the others theirs: each alone
            if len(group) == 1:
                raise
            for p in group:
                self._commit_alone(p)
        for p in group:
            self.report(p.outcome)
        return [p.outcome for p in group]

    def _commit_alone(self, p: PreparedTake) -> None:
        try:
            self.wh.commit_takes([p.rows])
        except Exception as exc:  # recorded as the take's failure, as a failed task is
            self.wh.record_errors(p.rows.speaker_id, p.rows.take_id, error_table([{
                "take_id": p.rows.take_id, "file": "", "stage": "io", "error_class": type(exc).__name__,
                "message": str(exc), "severity": "error", "attempt_commit_id": None,
                "pipeline_version": PIPELINE_VERSION, "at": datetime.now(timezone.utc)}]))
            p.outcome = TakeOutcome(p.rows.take_id, "failed", f"{type(exc).__name__}: {exc}", seconds=p.outcome.seconds)

    def report(self, outcome: TakeOutcome) -> None:
        self.done += 1
        if not self.quiet:
            print(progress_line(self.done, self.total, outcome), file=sys.stderr, flush=True)


def _collect(futures: list, chunks: list[list[TakeSource]], wh: Warehouse, quiet: bool,
             commit_takes: int = 32) -> list[TakeOutcome]:
    """Every take's outcome as its batch's task finishes, committing parsed takes in groups while the others
    parse; a task that raised is recorded for each of its takes."""
    by_future, outcomes = dict(zip(futures, chunks)), []
    group = GroupCommit(wh, quiet, sum(len(c) for c in chunks), max_takes=commit_takes)
    try:
        for fut in as_completed(futures):
            results = fut.result(raise_on_failure=False)
            if isinstance(results, BaseException):
                failed = []
                for src in by_future[fut]:
                    wh.record_errors(src.speaker_id, src.take_id, error_table(_error_rows(src, results, "error", None)))
                    failed.append(TakeOutcome(src.take_id, "failed", f"{type(results).__name__}: {results}"))
                results = failed
            for result in results:
                if isinstance(result, PreparedTake):
                    outcomes += group.add(result)
                    continue
                outcomes.append(result)
                group.report(result)
    finally:
        outcomes += group.flush()  # what was parsed before an interrupt still lands, whole takes only
    return outcomes


@flow(name="ingest", log_prints=False, task_runner=ThreadPoolTaskRunner(max_workers=os.cpu_count() or 1))
def ingest(source: str, warehouse: str, speakers: list[int] | None = None, split_rule: str | None = None,
           rotation_convention: str = "physical", retry_failed: bool = False,
           maintain_keep_days: float | None = None, quiet: bool = False, dataset: str | None = "beat",
           overlap: str = "trim", smplx_model: str | None = None, commit_takes: int = 32,
           take_types: list[int] | None = None) -> IngestSummary:
    """Ingest every take of a dataset folder (`dataset`: its recipe; None: the one its layout shows) into the
    warehouse, skipping unchanged takes. `take_types` keeps only takes of those types (BEAT names' <type>
    digit: [0] is English speech, QPGesture's "state 0"), as `speakers` keeps only those speakers' takes.

    A run that changed something ends by compacting what it wrote, and with `maintain_keep_days` also
    expires older snapshots (`gesturedb maintain`), as a scheduled deployment does."""
    started = datetime.now(timezone.utc)
    t0 = time.perf_counter()
    rec = dataset_recipe(dataset) if dataset else detect_recipe(source)
    options = ingest_options(rec, split_rule, rotation_convention, overlap, smplx_model)
    wh = Warehouse(warehouse).for_run(current_run_id())
    summary = IngestSummary(str(wh.root))
    every = rec.prepare(Path(source), set(speakers) if speakers else None)
    found = keep_take_types(rec, every, take_types)
    sources, summary.files_skipped = found.takes, len(found.skipped)
    if not quiet:
        for note in found.notes:
            print(f"ingest: {note}", file=sys.stderr, flush=True)
        if len(found.takes) < len(every.takes):
            print(f"ingest: --take-types {','.join(map(str, take_types or []))} leaves out "
                  f"{len(every.takes) - len(found.takes)} take(s) of other types", file=sys.stderr, flush=True)
        if found.skipped:
            print(skipped_files_line(Path(source), found.skipped), file=sys.stderr, flush=True)
    build_catalog(wh)  # creates the lake on the first run; nothing (no snapshot) once it is current
    others = [d for d in wh.datasets() if d != rec.name]
    if others:  # speaker ids and joint maps are per dataset: one warehouse, one dataset
        raise ValueError(f"warehouse {wh.root} holds {', '.join(others)} takes; ingest {rec.name} into a "
                         f"warehouse of its own")
    state = LakeState.read(wh, retry_failed)
    committed, failed_before, stats = state.committed, state.failed_before, state.stats
    chunks = batches(sources, _workers())

    def of(chunk: list[TakeSource], known: dict[str, str]) -> dict[str, str]:
        # each task gets its own takes' records only: a Dask worker is sent what it needs, not the whole lake's
        return {s.take_id: known[s.take_id] for s in chunk if s.take_id in known}

    futures = list(ingest_takes.map(chunks, unmapped(wh), unmapped(options), [of(c, committed) for c in chunks],
                                    [of(c, failed_before) for c in chunks], unmapped(rec.name),
                                    [of(c, stats) for c in chunks])) if sources else []
    summary.outcomes = _collect(futures, chunks, wh, quiet, commit_takes)
    summary.outcomes.sort(key=lambda o: o.take_id)
    if summary.count("ok") or summary.count("failed"):
        compact(wh)  # readers of the views stay fast without anyone running maintain
        if maintain_keep_days is not None:
            report = maintain(wh, keep_days=maintain_keep_days)
            if not quiet:
                print(report.line, file=sys.stderr, flush=True)
    summary.seconds = time.perf_counter() - t0
    record_run(wh, "ingest", started, {"source": source, "dataset": rec.name, "speakers": speakers,
                                       "split_rule": options.split_rule, "rotation_convention": rotation_convention,
                                       "overlap": overlap, "smplx_model": smplx_model, "retry_failed": retry_failed,
                                       "take_types": take_types,
                                       "maintain_keep_days": maintain_keep_days},
               describe_task_runner(), summary.line)
    if not quiet:
        print(summary.line, file=sys.stderr, flush=True)
    return summary


def _workers() -> int:
    """How many tasks the flow's task runner runs at once (threads of the pool; Dask: the CPU count)."""
    from prefect.context import FlowRunContext

    ctx = FlowRunContext.get()
    runner = ctx.task_runner if ctx is not None else None
    return int(getattr(runner, "_max_workers", 0) or getattr(runner, "max_workers", 0) or os.cpu_count() or 1)


def run_ingest(source: str | Path, warehouse: str | Path, workers: int = 0, runner: str = "threads",
               **kwargs) -> IngestSummary:
    """Run the ingest flow with gesturedb's Prefect settings on `runner` (threads: a pool of `workers`)."""
    from flows.settings import flow_settings

    spec = parse_runner(runner, workers)
    with flow_settings(), workers_reach_this_prefect(spec):
        return ingest.with_options(task_runner=task_runner(spec))(source=str(source), warehouse=str(warehouse),
                                                                  **kwargs)
