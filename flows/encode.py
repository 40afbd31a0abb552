"""Prefect flow `encode`: run encoders over every committed take, incrementally, into derived tables."""
from __future__ import annotations

import flows.settings  # noqa: F401  (environment first)

import os
import sys
import time
from dataclasses import dataclass, field

from prefect import flow, task
from prefect.cache_policies import NO_CACHE
from prefect.futures import as_completed
from prefect.task_runners import ThreadPoolTaskRunner

from warehouse.catalog import build_catalog
from warehouse.features import TakeInfo, list_takes, take_audio, take_poses, take_words
from warehouse.models import KIND_GROUPS, EncoderRecord, find_encoder, load_state
from warehouse import rows
from warehouse.store import Warehouse

KIND_TABLE = {"gesture": "gesture_codes", "phase": "phase", "audio": "audio_units", "text": "text_context"}


@dataclass
class LoadedEncoder:
    """An encoder record and its model, loaded once per flow run and shared by the tasks."""

    group: str
    record: EncoderRecord
    model: object


def load_encoder(wh: Warehouse, group: str, encoder_id: str | None = None) -> LoadedEncoder:
    """Find an encoder (newest of its kind unless named) and load its model."""
    record = find_encoder(wh, group, encoder_id)
    if record.kind == "gesture_vqvae":
        from pipeline.gesture_vqvae import trained_from_checkpoint

        model = trained_from_checkpoint(load_state(wh, record))
    elif record.kind == "phase_pae":
        from pipeline.phase import trained_from_checkpoint

        model = trained_from_checkpoint(load_state(wh, record))
    elif record.kind == "audio_units_mfcc":
        from pipeline.audio_units import MFCCUnits

        model = MFCCUnits.from_state(load_state(wh, record))
    elif record.kind == "audio_units_vqwav2vec":
        from pipeline.sources import sha256_file
        from pipeline.vqwav2vec import load_vqwav2vec

        if sha256_file(record.checkpoint) != record.weights_sha256:
            raise ValueError(f"{record.checkpoint}: vq-wav2vec checkpoint changed since it was registered")
        # Registering it required --trust-checkpoint; the file is unchanged, so that consent stands.
        model = load_vqwav2vec(record.checkpoint, trust_checkpoint=True)
    elif record.kind == "text_minilm":
        from pipeline.text_context import load_sentence_encoder

        model = load_sentence_encoder()
        if model.weights_sha256 != record.weights_sha256:
            raise ValueError(f"text encoder {record.encoder_id} was registered with weights "
                             f"{record.weights_sha256[:12]}, but the installed model has {model.weights_sha256[:12]}")
    else:
        raise ValueError(f"unknown encoder kind {record.kind}")
    return LoadedEncoder(group, record, model)


def encode_rows(wh: Warehouse, enc: LoadedEncoder, take: TakeInfo):
    """Compute one take's derived rows with one encoder."""
    eid, cid = enc.record.encoder_id, take.commit_id
    if enc.record.kind == "gesture_vqvae":
        from pipeline.gesture_vqvae import encode_takes

        codes = encode_takes(enc.model, [take_poses(wh, take)])[0]
        return rows.gesture_code_table(take.take_id, codes, eid, cid)
    if enc.record.kind == "phase_pae":
        from pipeline.phase import encode_phase

        p = encode_phase(enc.model, take_poses(wh, take))
        return rows.phase_table(take.take_id, p.phase, p.frequency, p.amplitude, p.offset, eid, cid)
    if enc.record.kind == "audio_units_mfcc":
        from pipeline.audio_units import encode_units

        return rows.audio_unit_table(take.take_id, encode_units(enc.model, take_audio(wh, take.take_id)), eid, cid)
    if enc.record.kind == "audio_units_vqwav2vec":
        from pipeline.vqwav2vec import encode_units_vqwav2vec

        units = encode_units_vqwav2vec(enc.model, take_audio(wh, take.take_id))
        return rows.audio_unit_table(take.take_id, units, eid, cid)
    from pipeline.text_context import context_texts

    starts, ends, words = take_words(wh, [take.take_id])[take.take_id]
    texts = context_texts(starts, ends, words, take.n_frames // 8,
                          radius=int(enc.record.config.get("radius_codes", 3)))
    return rows.text_context_table(take.take_id, texts, enc.model.encode(texts), eid, cid)


def _group_of(kind: str) -> str:
    return next(g for g, kinds in KIND_GROUPS.items() if kind in kinds)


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


@task(name="encode-take", task_run_name="encode-{enc.group}-{take.take_id}", cache_policy=NO_CACHE,
      retries=1, retry_delay_seconds=0.5, retry_condition_fn=lambda t, r, s: isinstance(
          s.result(raise_on_failure=False), OSError))
def encode_take(warehouse: str, enc: LoadedEncoder, take: TakeInfo) -> EncodeOutcome:
    """Encode one take with one encoder and store the rows, unless they are already stored."""
    t0 = time.perf_counter()
    wh = Warehouse(warehouse)
    table = KIND_TABLE[enc.group]
    eid = enc.record.encoder_id
    if wh.derived_path(table, take.speaker_id, take.take_id, eid, take.commit_id).exists():
        return EncodeOutcome(enc.group, eid, take.take_id, "skipped", seconds=time.perf_counter() - t0)
    out = encode_rows(wh, enc, take)
    wh.write_derived(table, take.speaker_id, take.take_id, eid, take.commit_id, out)
    return EncodeOutcome(enc.group, eid, take.take_id, "ok", out.num_rows, time.perf_counter() - t0)


@flow(name="encode", log_prints=False, task_runner=ThreadPoolTaskRunner(max_workers=os.cpu_count() or 1))
def encode(warehouse: str, kinds: list[str] | None = None, encoder_ids: list[str] | None = None,
           speakers: list[int] | None = None, quiet: bool = False) -> EncodeSummary:
    """Encode every committed take with the newest (or the named) encoder of each kind; skips what is done."""
    t0 = time.perf_counter()
    wh = Warehouse(warehouse)
    kinds = list(kinds or KIND_TABLE)
    named = {_group_of(find_encoder(wh, "", e).kind): e for e in (encoder_ids or [])}
    summary = EncodeSummary()
    with wh.write_lock():
        takes = list_takes(wh, speakers)
        unknown = set(kinds) - set(KIND_TABLE)
        if unknown:
            raise ValueError(f"unknown kind(s) {sorted(unknown)}; choose from {', '.join(KIND_TABLE)}")
        encoders = [load_encoder(wh, group, named.get(group)) for group in kinds]
        jobs = [(enc, take) for enc in encoders for take in takes]
        futures = [encode_take.submit(str(wh.root), enc, take) for enc, take in jobs]
        index = dict(zip(futures, jobs))
        for i, fut in enumerate(as_completed(futures), 1):
            res = fut.result(raise_on_failure=False)
            if isinstance(res, BaseException):
                enc, take = index[fut]
                res = EncodeOutcome(enc.group, enc.record.encoder_id, take.take_id, "failed",
                                    message=f"{type(res).__name__}: {res}")
            summary.outcomes.append(res)
            if not quiet and res.status != "skipped":
                detail = f"{res.rows} rows" if res.status == "ok" else res.message
                print(f"[{i:>{len(str(len(futures)))}}/{len(futures)}] {res.status:<7} {res.group:<8} "
                      f"{res.take_id:<24} {detail}  {res.seconds:.2f} s", file=sys.stderr, flush=True)
        build_catalog(wh)
    summary.seconds = time.perf_counter() - t0
    if not quiet:
        print(summary.line, file=sys.stderr, flush=True)
    return summary


def run_encode(warehouse, workers: int = 0, **kwargs) -> EncodeSummary:
    """Run the encode flow with gesturedb's Prefect settings."""
    from flows.settings import flow_settings

    import torch

    workers = workers or os.cpu_count() or 1
    # Takes run in parallel threads; torch's own threads on top of them would oversubscribe the cores.
    torch.set_num_threads(max(1, (os.cpu_count() or 1) // workers))
    with flow_settings():
        return encode.with_options(task_runner=ThreadPoolTaskRunner(max_workers=workers))(
            warehouse=str(warehouse), **kwargs)
