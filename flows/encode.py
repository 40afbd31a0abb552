"""Prefect flow `encode`: run encoders over every committed take, incrementally, into derived tables."""
from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone

from prefect import flow, task
from prefect.cache_policies import NO_CACHE
from prefect.futures import as_completed
from prefect.task_runners import ThreadPoolTaskRunner

import flows.settings  # its environment (before torch is imported), and torch_threads
from flows.runners import current_run_id, describe_task_runner, parse_runner, task_runner, workers_reach_this_prefect
from pipeline.encoders.registry import check_kind_names, encoder_kind, groups, kinds_of_group
from warehouse.features import encoder_input, list_takes
from warehouse.maintenance import compact
from warehouse.models import LoadedEncoder, find_encoder, forget_loaded, keep_loaded, load_encoder, loaded_encoder
from warehouse.queries import TakeInfo
from warehouse.rows import derived_table
from warehouse.runs import record_run
from warehouse.store import Warehouse


def encode_tables(wh: Warehouse, enc: LoadedEncoder, take: TakeInfo) -> dict:
    """One take's derived tables with one encoder: table name -> Arrow table."""
    values = enc.kind.encode(enc.model, encoder_input(wh, enc.kind.reads, take), enc.record.config)
    return {table: derived_table(table, take.take_id, values[table], enc.encoder_id, take.commit_id)
            for table in enc.kind.tables}


def _group(name: str) -> str:
    return name if name in groups() else encoder_kind(name).group


def writes_tables(name: str) -> bool:
    """Whether a group or kind name has a kind that writes per-take tables."""
    kinds = kinds_of_group(name) if name in groups() else [encoder_kind(name)]
    return any(k.tables for k in kinds)


@dataclass
class EncodeOutcome:
    """One (encoder, take) result."""

    group: str
    encoder_id: str
    take_id: str
    status: str  # ok, skipped, failed
    rows: int = 0
    seconds: float = 0.0
    message: str = ""
    # the rows to store (status ok), until the flow's group commit takes them
    tables: dict | None = field(default=None, repr=False)
    speaker_id: int = 0


@dataclass
class EncodeSummary:
    """Counts of one encode run."""

    outcomes: list[EncodeOutcome] = field(default_factory=list)
    seconds: float = 0.0

    def count(self, status: str, group: str | None = None) -> int:
        return sum(o.status == status and (group is None or o.group == group) for o in self.outcomes)

    @property
    def line(self) -> str:
        groups = sorted({o.group for o in self.outcomes})
        parts = [f"{g} {self.count('ok', g)} ok/{self.count('skipped', g)} skipped/{self.count('failed', g)} failed"
                 for g in groups]
        return f"encode: {'; '.join(parts) or 'nothing to do'} in {self.seconds:.1f} s"


@task(name="encode-take", task_run_name="encode-{group}-{take.take_id}", cache_policy=NO_CACHE,
      retries=1, retry_delay_seconds=0.5, retry_condition_fn=lambda t, r, s: isinstance(
          s.result(raise_on_failure=False), OSError))
def encode_take(wh: Warehouse, group: str, encoder_id: str, take: TakeInfo) -> EncodeOutcome:
    """Encode one take with one encoder into its rows (the flow stores them, a group per transaction), unless
    they are already stored. The task names its encoder by id: the model is this process's loaded one."""
    t0 = time.perf_counter()
    enc, eid = loaded_encoder(wh, encoder_id), encoder_id
    if wh.has_derived(enc.kind.tables, take.take_id, eid, take.commit_id):
        return EncodeOutcome(group, eid, take.take_id, "skipped", seconds=time.perf_counter() - t0)
    tables = encode_tables(wh, enc, take)
    n_rows = sum(t.num_rows for t in tables.values())
    return EncodeOutcome(group, eid, take.take_id, "ok", n_rows, time.perf_counter() - t0, tables=tables,
                         speaker_id=take.speaker_id)


@dataclass
class EncodeGroup:
    """Encoded (take, encoder) rows waiting for one transaction: up to `max_items` or what came in `max_wait_s`."""

    wh: Warehouse
    max_items: int = 32
    max_wait_s: float = 5.0
    pending: list[EncodeOutcome] = field(default_factory=list)
    since: float = 0.0

    def add(self, outcome: EncodeOutcome) -> list[EncodeOutcome]:
        """Queue one; the group's outcomes when this one filled it."""
        if not self.pending:
            self.since = time.perf_counter()
        self.pending.append(outcome)
        if len(self.pending) >= self.max_items or time.perf_counter() - self.since >= self.max_wait_s:
            return self.flush()
        return []

    def flush(self) -> list[EncodeOutcome]:
        """Store every waiting encoder's rows, all of each kind's tables, in one transaction."""
        group, self.pending = self.pending, []
        if group:
            self.wh.commit_derived_many([(o.speaker_id, o.take_id, o.encoder_id, o.tables) for o in group])
        for o in group:
            o.tables = None  # stored: the summary keeps counts only
        return group


@flow(name="encode", log_prints=False, task_runner=ThreadPoolTaskRunner(max_workers=os.cpu_count() or 1))
def encode(warehouse: str, kinds: list[str] | None = None, encoder_ids: list[str] | None = None,
           speakers: list[int] | None = None, quiet: bool = False) -> EncodeSummary:
    """Encode every committed take with the newest (or the named) encoder of each kind; skips what is done.

    A run that stored rows ends by compacting them into few files."""
    started = datetime.now(timezone.utc)
    t0 = time.perf_counter()
    wh = Warehouse(warehouse).for_run(current_run_id())
    # kinds that write no per-take table (the FGD autoencoder) have nothing to encode
    names = [n for n in check_kind_names(kinds) if writes_tables(n)]
    named = {encoder_kind(find_encoder(wh, "", e).kind).group: e for e in (encoder_ids or [])}
    summary = EncodeSummary()
    takes = list_takes(wh, speakers)
    # a group or kind name -> its newest encoder, unless --encoder names one of that group
    encoders = [keep_loaded(wh, load_encoder(wh, name, named.get(_group(name)))) for name in names]
    jobs, done = [], []
    for enc in encoders:  # what is stored already is skipped here, not in a task per take
        stored = wh.derived_takes(enc.kind.tables, enc.encoder_id)
        for take in takes:
            if (take.take_id, take.commit_id) in stored:
                done.append(EncodeOutcome(enc.kind.group, enc.encoder_id, take.take_id, "skipped"))
            else:
                jobs.append((enc, take))
    summary.outcomes += done
    futures = [encode_take.submit(wh, enc.kind.group, enc.encoder_id, take) for enc, take in jobs]
    index = dict(zip(futures, jobs))
    pending = EncodeGroup(wh)

    skipped_here = len(summary.outcomes)  # what the flow skipped before any task: not counted in [n/N]

    def report(batch: list[EncodeOutcome]) -> None:
        for res in batch:
            summary.outcomes.append(res)
            if not quiet and res.status != "skipped":
                detail = f"{res.rows} rows" if res.status == "ok" else res.message
                n = len(summary.outcomes) - skipped_here
                print(f"[{n:>{len(str(len(futures)))}}/{len(futures)}] {res.status:<7} "
                      f"{res.group:<8} {res.take_id:<24} {detail}  {res.seconds:.2f} s", file=sys.stderr, flush=True)

    try:
        for fut in as_completed(futures):
            res = fut.result(raise_on_failure=False)
            if isinstance(res, BaseException):
                enc, take = index[fut]
                res = EncodeOutcome(enc.kind.group, enc.encoder_id, take.take_id, "failed",
                                    message=f"{type(res).__name__}: {res}")
            report(pending.add(res) if res.status == "ok" else [res])
    finally:
        report(pending.flush())
        # the models stay loaded no longer than the run in this process (a schedule's server lives for days)
        forget_loaded(wh, [enc.encoder_id for enc in encoders])
    if summary.count("ok"):
        compact(wh)
    summary.seconds = time.perf_counter() - t0
    record_run(wh, "encode", started, {"kinds": kinds, "encoder_ids": encoder_ids, "speakers": speakers},
               describe_task_runner(), summary.line)
    if not quiet:
        print(summary.line, file=sys.stderr, flush=True)
    return summary


def run_encode(warehouse, workers: int = 0, runner: str = "threads", **kwargs) -> EncodeSummary:
    """Run the encode flow with gesturedb's Prefect settings on `runner` (threads: a pool of `workers`)."""
    import torch

    from flows.settings import flow_settings

    spec = parse_runner(runner, workers)
    if not spec.is_dask:
        # Takes run in parallel threads; torch's own threads on top of them would oversubscribe the cores.
        torch.set_num_threads(flows.settings.torch_threads(spec.workers))
    with flow_settings(), workers_reach_this_prefect(spec):
        return encode.with_options(task_runner=task_runner(spec))(warehouse=str(warehouse), **kwargs)
