"""Prefect flow `evaluate`: generate every held-out range with each method and score it by each protocol."""
from __future__ import annotations

import hashlib
import json
import sys
from dataclasses import dataclass, field
from datetime import datetime, timezone

import numpy as np
from prefect import flow, task
from prefect.cache_policies import NO_CACHE

import flows.settings  # noqa: F401  (environment first)
from flows.generate import QueryEncoders, make_options, run_search
from pipeline.contract import FPS, SAMPLE_RATE, frame_to_sample
from pipeline.datasets import bone_lengths_help
from pipeline.evaluation.beat import mean_speeds, semantic_weights
from pipeline.evaluation.inputs import Reference, Sequences
from pipeline.evaluation.naming import encoder_profiles, method_label, profiles_line, query_seed
from pipeline.evaluation.protocol import (
    GROUND_TRUTH,
    ScoredRow,
    format_table,
    get_protocol,
    protocol_names,
    score_methods,
)
from pipeline.motion.positions import upper_body_chain, upper_body_positions
from pipeline.search.options import SearchChoices
from warehouse.annotations import semantic_labels
from warehouse.catalog import build_catalog
from warehouse.features import (
    has_positions,
    speaker_skeleton,
    split_segments,
    take_audio,
    take_poses,
    take_words,
    training_poses,
)
from warehouse.models import LoadedEncoder, load_encoder
from warehouse.rows import table_from_rows
from warehouse.search_db import DatabaseEncoders, NoDatabaseWindows, choose_encoders, load_matching_database
from warehouse.store import Warehouse

METHODS = ("qpgesture", "random", "audio_only", "text_only", "no_phase")
_MODE = {"qpgesture": "full", "random": "random", "audio_only": "audio_only", "text_only": "text_only",
         "no_phase": "no_phase"}
FGD_GROUP = "fgd"
MIN_QUERY_SAMPLES = SAMPLE_RATE  # under 1 s: too short for the per-sequence metrics


@dataclass
class SpeakerRun:
    """One speaker's queries: real and generated rotations and positions, speech and semantic scores."""

    truth_rotmat: list[np.ndarray] = field(default_factory=list)
    truth: list[np.ndarray] = field(default_factory=list)
    audio: list[np.ndarray] = field(default_factory=list)
    semantic: list[np.ndarray] = field(default_factory=list)
    rotmat: dict[str, list[np.ndarray]] = field(default_factory=dict)
    positions: dict[str, list[np.ndarray]] = field(default_factory=dict)
    mean_speed: np.ndarray | None = None
    position_joints: tuple[str, ...] = ()  # the joints each positions array holds, in order
    skipped: str | None = None  # why the speaker was not scored (no database to search)


def query_ranges(wh: Warehouse, split: str, speaker: int, max_seconds: float,
                 segment_seconds: float | None) -> list[tuple]:
    """(take, f0, f1) of every query: each held-out range cut to max_seconds, then into segments if asked."""
    out = []
    for take, f0, f1 in split_segments(wh.connection(), split, [speaker]):  # one range per split row, a handful per take
        f1 = min(f1, f0 + int(max_seconds * FPS))
        step = int(segment_seconds * FPS) if segment_seconds else f1 - f0
        out += [(take, a, min(a + step, f1)) for a in range(f0, f1, max(step, 1))]
    return out


@task(name="evaluate-speaker", cache_policy=NO_CACHE)
def evaluate_speaker(warehouse: str, speaker: int, split: str, db_split: str, methods: list[str], seed: int,
                     max_seconds: float, segment_seconds: float | None, speed_split: bool) -> SpeakerRun:
    """Generate every query of one speaker with every method; positions, rotations, audio and labels."""
    wh = Warehouse(warehouse)
    enc = choose_encoders(wh)
    try:
        loaded = load_matching_database(wh, [speaker], db_split, enc)
    except NoDatabaseWindows as e:  # e.g. a GENEA speaker recorded in val only: nothing to search for them
        return SpeakerRun(skipped=str(e))
    models = QueryEncoders.for_database(wh, enc)
    sk = speaker_skeleton(wh, speaker)
    chain = upper_body_chain(sk.names, sk.parents, sk.offsets, sk.channels, sk.reference_row, joint_map=sk.joint_map)
    if not has_positions(wh, speaker):
        raise ValueError(f"speaker {speaker}'s takes have no bone lengths, so no positions to score: "
                         f"{bone_lengths_help()}")
    ranges = query_ranges(wh, split, speaker, max_seconds, segment_seconds)
    labels = semantic_labels(wh, sorted({t.take_id for t, _, _ in ranges}))
    out = SpeakerRun(rotmat={m: [] for m in methods}, positions={m: [] for m in methods},
                     position_joints=chain.position_joints)
    audios, poses = {}, {}
    for take, f0, f1 in ranges:  # one query per range (or segment)
        if take.take_id not in audios:
            audios[take.take_id], poses[take.take_id] = take_audio(wh, take.take_id), take_poses(wh, take)
        audio = audios[take.take_id][frame_to_sample(f0): frame_to_sample(f1)]
        if len(audio) < MIN_QUERY_SAMPLES:
            continue
        starts, ends, words = take_words(wh, [take.take_id])[take.take_id]
        t0, t1 = f0 / FPS, f1 / FPS
        keep = (starts >= t0) & (ends <= t1)
        q_words = (starts[keep] - t0, ends[keep] - t0, [w for w, k in zip(words, keep) if k])
        gt = poses[take.take_id][f0:f1]
        out.truth_rotmat.append(gt)
        out.truth.append(upper_body_positions(gt, chain))
        out.audio.append(audio)
        out.semantic.append(semantic_weights(len(gt), FPS, t0, *labels[take.take_id]))
        for method in methods:
            # a seed per query: one seed for all gave the random baseline identical windows for equal lengths
            choices = SearchChoices(given={"mode": _MODE[method]}, seed=query_seed(seed, take.take_id, f0, f1, method))
            options = make_options(loaded, choices, exclude_takes=[take.take_id])
            _, rotmat, _, _ = run_search(loaded, models, audio, q_words, options, sk)
            out.rotmat[method].append(rotmat[: len(gt)])
            out.positions[method].append(upper_body_positions(rotmat[: len(gt)], chain))
    if speed_split and out.truth:  # BEAT normalises joint speeds by their mean over the training data
        train = training_poses(wh, db_split, [speaker]).segments
        out.mean_speed = mean_speeds([upper_body_positions(s, chain) for s in train if len(s) > 1], FPS)
    return out


def _fgd_encoder(wh: Warehouse) -> LoadedEncoder | None:
    """The newest FGD autoencoder, or None when none was trained (FGD is then left empty)."""
    try:
        return load_encoder(wh, FGD_GROUP)
    except ValueError:
        return None


def _sequences(got: SpeakerRun, methods: list[str], fgd: LoadedEncoder | None) -> tuple[Sequences, dict]:
    """The truth's and every method's Sequences, their FGD windows embedded in one pass."""
    rotmats = [got.truth_rotmat, *(got.rotmat[m] for m in methods)]
    positions = [got.truth, *(got.positions[m] for m in methods)]
    embedded = fgd.model.embed_groups(rotmats) if fgd is not None else [(None, None)] * len(rotmats)
    seqs = [Sequences(p, f, r) for p, (f, r) in zip(positions, embedded)]
    return seqs[0], dict(zip(methods, seqs[1:]))


def _encoder_rows(enc: DatabaseEncoders, fgd: LoadedEncoder | None) -> dict:
    """{role: encoders row} of every encoder the run used (None: no text or FGD encoder)."""
    return {"gesture": enc.gesture, "phase": enc.phase, "audio": enc.audio, "text": enc.text,
            "fgd": fgd.record if fgd is not None else None}


def _encoders_line(rows: dict) -> str:
    parts = [f"{name} {rec.encoder_id} ({rec.kind}, {rec.profile})" for name, rec in rows.items()
             if rec is not None and name != "fgd"]
    fgd = rows.get("fgd")
    parts.append(f"fgd {fgd.encoder_id} ({fgd.kind}, {fgd.profile})" if fgd is not None
                 else "fgd none (run `gesturedb train --kind fgd`)")
    return "encoders: " + ", ".join(parts)


def _protocol_json(row: ScoredRow, fgd: LoadedEncoder | None) -> str:
    params = row.protocol.params()
    if fgd is not None and any(k.startswith("fgd") for k, _, _ in row.protocol.columns):
        params.update(fgd_window=fgd.model.config.window, fgd_stride=fgd.model.config.window_stride)
    return json.dumps(params, sort_keys=True)


def _record(row: ScoredRow, base: dict, mode: str | None, n_frames: int, fgd: LoadedEncoder | None) -> dict:
    def value(key: str) -> float | None:  # NULL: not this protocol's metric; NaN: its metric, undefined here
        return row.value(key) if key in row.values else None

    def std(key: str) -> float | None:
        return row.std(key) if key in row.values else None

    return {**base, "method": row.method, "protocol": row.protocol.name, "protocol_json": _protocol_json(row, fgd),
            "search_mode": mode, "n_frames": n_frames,
            "jerk_mean": value("jerk"), "jerk_std": std("jerk"), "acceleration_mean": value("acceleration"),
            "acceleration_std": std("acceleration"), "global_cca": value("global_cca"), "cca_mean": value("cca"),
            "cca_std": std("cca"), "diversity": value("diversity"), "beat_align": value("beat_align"),
            "hellinger": value("hellinger"), "fgd": value("fgd"), "fgd_raw": value("fgd_raw"),
            "diversity_feature": value("diversity_feature"), "l1div": value("l1div"), "srgr": value("srgr")}


def write_evaluations(wh: Warehouse, evaluation_id: str, records: list[dict]) -> int:
    """Store one run's rows (the table's current version; an older warehouse gets its new columns first)."""
    build_catalog(wh)
    return wh.write_global("evaluations", evaluation_id, table_from_rows("evaluations", records))


@flow(name="evaluate", log_prints=False)
def evaluate(warehouse: str, split: str = "test", speakers: list[int] | None = None, db_split: str = "train",
             methods: list[str] | None = None, seed: int = 0, max_seconds: float = 60.0,
             segment_seconds: float | None = None, protocols: list[str] | None = None,
             quiet: bool = False) -> list[ScoredRow]:
    """Score ground truth, our generation and the baselines on a split by every protocol; write `evaluations`
    (one row per speaker, method and protocol) and print one table per speaker and protocol."""
    methods = list(methods or METHODS)
    unknown = [m for m in methods if m not in _MODE]
    if unknown:
        raise ValueError(f"unknown method(s) {', '.join(unknown)}; choose from {', '.join(METHODS)}")
    chosen = [get_protocol(p) for p in (protocols or protocol_names())]
    wh = Warehouse(warehouse)
    enc = choose_encoders(wh)
    fgd = _fgd_encoder(wh)
    speakers = speakers or sorted({t.speaker_id for t, _, _ in split_segments(wh.connection(), split)})
    if not speakers:
        raise ValueError(f"no takes in split {split!r} of {wh.root}")
    now = datetime.now(timezone.utc)
    eval_id = hashlib.sha256(f"{now.isoformat()}{split}{speakers}".encode()).hexdigest()[:16]
    encoder_rows = _encoder_rows(enc, fgd)
    profiles = encoder_profiles(encoder_rows)
    caption = profiles_line(encoder_rows)
    labels = {m: method_label(m, enc.audio.kind, profiles) for m in methods}
    run = {"db_split": db_split, "seed": seed, "max_seconds": max_seconds, "segment_seconds": segment_seconds,
           "methods": methods}
    base = {"evaluation_id": eval_id, "created_at": now, "split": split, "gesture_encoder_id": enc.gesture.encoder_id,
            "phase_encoder_id": enc.phase.encoder_id, "audio_encoder_id": enc.audio.encoder_id,
            "audio_encoder_kind": enc.audio.kind, "text_encoder_id": enc.text.encoder_id if enc.text else None,
            "fgd_encoder_id": fgd.encoder_id if fgd else None, "run_json": json.dumps(run, sort_keys=True),
            "encoder_profiles_json": json.dumps(profiles, sort_keys=True)}
    needs_speed = any(p.needs_mean_speed for p in chosen)
    all_rows: list[ScoredRow] = []
    records = []
    for spk in speakers:  # per speaker: pooling speakers would correlate their skeletons, not their motion
        got = evaluate_speaker(str(wh.root), spk, split, db_split, methods, seed, max_seconds, segment_seconds,
                               needs_speed)
        if got.skipped:
            if not quiet:
                print(f"evaluate: speaker {spk} skipped: {got.skipped}", file=sys.stderr)
            continue
        if not got.truth:
            continue
        truth, by_method = _sequences(got, methods, fgd)
        reference = Reference(truth, got.audio, got.semantic, got.mean_speed)
        seqs = {labels[m]: by_method[m] for m in methods}
        modes = {labels[m]: _MODE[m] for m in methods}
        n_frames = int(sum(len(p) for p in got.truth))
        speaker_base = {**base, "speaker_id": spk, "n_sequences": len(got.truth)}
        if not quiet:
            print(f"evaluate: speaker {spk}, split {split}, {len(got.truth)} sequences ({n_frames / FPS:.1f} s), "
                  f"database split {db_split}", file=sys.stderr)
            print(f"\nspeaker {spk}, split {split}, {len(got.truth)} sequences, database split {db_split}")
            print(_encoders_line(encoder_rows))
        for protocol in (p.for_positions(got.position_joints) for p in chosen):
            rows = score_methods(protocol, seqs, reference)
            for row in rows:
                row.speaker_id = spk
                records.append(_record(row, speaker_base, modes.get(row.method), n_frames, fgd))
            all_rows.extend(rows)
            if not quiet:
                print(protocol.describe())
                print(format_table(rows, caption=caption))
    if not records:
        raise ValueError(f"no query of at least 1 s in split {split!r}")
    write_evaluations(wh, eval_id, records)
    return all_rows


def run_evaluate(warehouse, **kwargs) -> list[ScoredRow]:
    """Run the evaluate flow with gesturedb's Prefect settings."""
    from flows.settings import flow_settings

    with flow_settings():
        return evaluate(warehouse=str(warehouse), **kwargs)


__all__ = ["GROUND_TRUTH", "METHODS", "evaluate", "query_ranges", "run_evaluate", "write_evaluations"]
