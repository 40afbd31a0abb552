"""Generation: query features for new speech, the motion-matching search, decoding to a full-skeleton BVH."""
from __future__ import annotations

import hashlib
import json
import sys
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from pipeline.contract import (
    CODES_PER_WINDOW,
    FPS,
    FRAMES_PER_CODE,
    SAMPLE_RATE,
    codes_for_seconds,
    frames_for_seconds,
)
from pipeline.encoders.registry import EncoderInput
from pipeline.search.choices import released_values
from pipeline.search.options import SearchChoices
from pipeline.search.qpgesture import SearchOptions, SearchQuery, SearchResult, search
from pipeline.search.released_argsort import ORDER_NAME
from pipeline.search.ties import tie_summary
from warehouse.models import EncoderRecord, LoadedEncoder, load_encoder
from warehouse.search_db import (
    DatabaseEncoders,
    LoadedDatabase,
    choose_encoders,
    load_matching_database,
)
from warehouse.store import Warehouse

if TYPE_CHECKING:  # pipeline.datasets imports scipy.signal (a second): only the annotations name it here
    from pipeline.datasets.processed import Skeleton

MIN_QUERY_S = 0.5


@dataclass
class QueryEncoders:
    """The loaded models that turn new speech into query features, matching a database's encoders."""

    audio: LoadedEncoder
    text: LoadedEncoder | None
    gesture: LoadedEncoder

    @classmethod
    def for_database(cls, wh: Warehouse, enc: DatabaseEncoders, speakers: list[int] | None = None) -> QueryEncoders:
        """Load exactly the encoders the database was built with.

        The text encoder's model loads only when a query needs it: the contexts that the warehouse's
        text_context rows of this encoder already hold (of `speakers`, or of every speaker) take their stored
        embedding, and the model (sentence-transformers: seconds to import and load) runs only on the others."""
        from pipeline.encoders.registry import encoder_kind

        text = None
        if enc.text is not None:
            text = LoadedEncoder(encoder_kind(enc.text.kind), enc.text, StoredTextContexts(wh, enc.text, speakers))
        return cls(load_encoder(wh, "audio", enc.audio.encoder_id), text,
                   load_encoder(wh, "gesture", enc.gesture.encoder_id))


class StoredTextContexts:
    """A text encoder's model for queries: embeddings of contexts already in text_context come from there.

    The text kind's `encode` calls `model.encode(texts)`; this answers from the warehouse's rows of the same
    encoder (the same model and weights, so the same embedding), and loads the real model only for texts
    it has no row for. Any other attribute is the real model's."""

    def __init__(self, wh: Warehouse, record: EncoderRecord, speakers: list[int] | None):
        self._wh, self._record, self._speakers = wh, record, speakers
        self._model = None
        self.reused = self.embedded = 0  # unique texts answered from the warehouse / by the model

    def model(self):
        """The real model, loaded on first use."""
        if self._model is None:
            self._model = load_encoder(self._wh, "text", self._record.encoder_id).model
        return self._model

    def __getattr__(self, name: str):
        if name.startswith("_"):
            raise AttributeError(name)
        return getattr(self.model(), name)

    def encode(self, texts: list[str], *args, **kwargs) -> np.ndarray:
        texts = list(texts)
        if not texts:
            return self.model().encode(texts, *args, **kwargs)
        unique, inverse = np.unique(np.asarray(texts, dtype=object), return_inverse=True)
        found = stored_text_embeddings(self._wh, self._record.encoder_id, unique.tolist(), self._speakers)
        have = np.array([t in found for t in unique.tolist()], bool)
        self.reused, self.embedded = int(have.sum()), int((~have).sum())
        if have.all():
            return np.stack([found[t] for t in unique.tolist()])[inverse.reshape(-1)]
        fresh = np.asarray(self.model().encode(unique[~have].tolist(), *args, **kwargs), np.float32)
        out = np.empty((len(unique), fresh.shape[1]), np.float32)
        out[~have] = fresh
        if have.any():
            out[have] = np.stack([found[t] for t in unique[have].tolist()])
        return out[inverse.reshape(-1)]


def stored_text_embeddings(wh: Warehouse, encoder_id: str, texts: list[str],
                           speakers: list[int] | None = None) -> dict[str, np.ndarray]:
    """text -> its stored embedding, for the texts that text_context holds for this encoder (of `speakers`)."""
    from warehouse.catalog import reader
    from warehouse.location import sql_quote

    if not texts:
        return {}
    # literals, not parameters: DuckLake prunes files only on literal filters
    listed = ", ".join("'" + sql_quote(t) + "'" for t in texts)
    where = f"encoder_id = '{sql_quote(encoder_id)}' AND text IN ({listed})"
    if speakers:
        where += f" AND speaker_id IN ({', '.join(str(int(s)) for s in speakers)})"
    got = reader(wh).sql(f"SELECT text, any_value(embedding) AS embedding FROM text_context WHERE {where} "
                         "GROUP BY text").to_arrow_table()
    if got.num_rows == 0:
        return {}
    emb = got.column("embedding").combine_chunks()
    values = np.asarray(emb.flatten().to_numpy(), np.float32).reshape(got.num_rows, -1)
    return dict(zip(got.column("text").to_pylist(), values))


def _run(enc: LoadedEncoder, item: EncoderInput, table: str):
    return enc.kind.encode(enc.model, item, enc.record.config)[table]


def query_from_speech(models: QueryEncoders, audio: np.ndarray, words: tuple | None) -> SearchQuery:
    """Audio units and text contexts of new speech; the last window is padded, never dropped."""
    duration = len(audio) / SAMPLE_RATE
    if duration < MIN_QUERY_S:
        raise ValueError(f"query audio is {duration:.2f} s; at least {MIN_QUERY_S} s is needed")
    n_codes = codes_for_seconds(duration)
    units = _run(models.audio, EncoderInput(audio=audio, n_codes=n_codes), "audio_units")
    text = None
    if words is not None and models.text is not None:
        _, text = _run(models.text, EncoderInput(words=words, n_codes=n_codes), "text_context")
    return SearchQuery(audio_units=units, text=text, n_codes=n_codes)


def codes_to_motion(models: QueryEncoders, codes: np.ndarray, skeleton, n_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """Decode codes to rotation matrices (F, 9 J) and full-skeleton BVH channels (F, C) at 60 fps."""
    from pipeline.encoders.gesture_vqvae import decode_codes
    from pipeline.motion.upper_body import rotmat_to_motion

    rotmat = decode_codes(models.gesture.model, np.asarray(codes))[:n_frames]
    return rotmat, rotmat_to_motion(rotmat, skeleton.names, skeleton.channels, skeleton.reference_row,
                                    joint_map=skeleton.joint_map)


def write_motion_bvh(path: str | Path, skeleton, motion: np.ndarray) -> Path:
    """Write 60 fps motion on a stored skeleton as a BVH file."""
    from pipeline.formats.bvh import Bvh, write_bvh

    bvh = Bvh(names=list(skeleton.names), parents=skeleton.parents, offsets=skeleton.offsets,
              channels=list(skeleton.channels), end_site_parents=skeleton.end_site_parents,
              end_site_offsets=skeleton.end_site_offsets, frame_time=1 / FPS, header_frames=len(motion),
              motion=np.asarray(motion, np.float32))
    write_bvh(path, bvh)
    return Path(path)


@dataclass(frozen=True)
class GenerateRequest:
    """One generation: the query speech, whose database to search, and the search's options."""

    audio: Path
    speaker: int
    textgrid: Path | None = None  # its words; without them the text term is off
    out: Path | None = None  # BVH to write
    split: str = "train"  # database split
    exclude_takes: tuple[str, ...] = ()  # the control mask: takes and emotions the search leaves out
    exclude_emotions: tuple[str, ...] = ()
    substitutions: dict[int, int] = field(default_factory=dict)
    encoder_ids: dict[str, str] = field(default_factory=dict)  # group -> encoder_id; default newest
    search: SearchChoices = field(default_factory=SearchChoices)  # mode, ties, released behaviours, seed


@dataclass
class Generation:
    """One generation: its codes, where they came from, and the files written."""

    generation_id: str
    result: SearchResult
    motion: np.ndarray
    n_frames: int
    search_seconds: float
    output_bvh: str | None
    source_take_ids: list[str]
    source_code_index: list[int]
    skeleton: Skeleton  # what the motion plays on


def make_options(loaded: LoadedDatabase, choices: SearchChoices | None = None, exclude_takes=(),
                 exclude_emotions=(), substitutions: dict[int, int] | None = None) -> SearchOptions:
    """The search options of these choices, with a control mask built from take ids and emotions."""
    mask = ~(np.isin(loaded.window_take, list(exclude_takes)) | np.isin(loaded.window_emotion, list(exclude_emotions)))
    return (choices or SearchChoices()).options(window_mask=mask, substitutions=dict(substitutions or {}))


def search_notes(result: SearchResult, mode: str, n_query_codes: int) -> list[str]:
    """What a generation should say about its search: what it ran as, a dropped tail, the tie statistics."""
    notes = []
    if result.ran_as != mode:
        why = " (no query text: no TextGrid, or no text encoder)" if result.ran_as.startswith("audio_only") else ""
        notes.append(f"mode {mode} ran as {result.ran_as}{why}")
    if len(result.codes) < n_query_codes:
        notes.append(f"tail='drop' (released): {n_query_codes - len(result.codes)} codes after the last whole "
                     "4 s window were not generated")
    if result.ran_as != "random":
        notes.append(tie_summary(result).line())
    skipped = int(np.sum(result.skipped_unpositioned))
    if skipped:
        notes.append(f"{skipped} of {len(result.step_choice)} steps ranked a code with no usable database position "
                     "first and took the best code that has one (the released code would emit nothing there)")
    return notes


def run_search(loaded: LoadedDatabase, models: QueryEncoders, audio: np.ndarray, words, options: SearchOptions,
               skeleton) -> tuple[SearchResult, np.ndarray, np.ndarray, float]:
    """Search and decode: (result, rotmat (F, 135), motion (F, C), search seconds)."""
    query = query_from_speech(models, audio, words)
    t0 = time.perf_counter()
    result = search(loaded.db, query, options)
    seconds = time.perf_counter() - t0
    # a tail the search dropped (tail='drop') is not generated: the motion ends with the last code
    n_frames = min(frames_for_seconds(len(audio) / SAMPLE_RATE), len(result.codes) * FRAMES_PER_CODE)
    return (result, *codes_to_motion(models, result.codes, skeleton, n_frames), seconds)


def generate(warehouse: str | Path, request: GenerateRequest, quiet: bool = False) -> Generation:
    """Generate gestures for a speech file (and optional TextGrid) from one speaker's database; record it."""
    from pipeline.formats.audio import load_audio
    from pipeline.formats.fingerprints import sha256_file
    from pipeline.formats.textgrid import read_textgrid, word_intervals
    from warehouse.features import speaker_skeleton

    r = request
    wh = Warehouse(warehouse)
    t0 = time.perf_counter()
    enc = choose_encoders(wh, r.encoder_ids, use_text=r.textgrid is not None)
    loaded = load_matching_database(wh, [r.speaker], r.split, enc)
    models = QueryEncoders.for_database(wh, enc, [r.speaker])
    load_s = time.perf_counter() - t0
    audio = load_audio(r.audio).samples
    words = word_intervals(read_textgrid(r.textgrid)) if r.textgrid else None
    options = make_options(loaded, r.search, r.exclude_takes, r.exclude_emotions, r.substitutions)
    skeleton = speaker_skeleton(wh, r.speaker)
    result, _, motion, search_s = run_search(loaded, models, audio, words, options, skeleton)
    n_frames = len(motion)
    if r.out:
        write_motion_bvh(r.out, skeleton, motion)
    src_take = [str(loaded.window_take[w]) for w in result.window]
    src_index = [int(loaded.window_index[w]) * CODES_PER_WINDOW + int(p)
                 for w, p in zip(result.window, result.position)]
    params = {"mode": options.mode, "exclude_takes": list(r.exclude_takes),
              "exclude_emotions": list(r.exclude_emotions),
              "substitutions": {str(k): int(v) for k, v in r.substitutions.items()}, "seed": options.seed,
              "step_codes": options.step_codes, "rarity_weight": options.rarity_weight, "speaker": r.speaker,
              "released": r.search.released, **{name: getattr(options, name) for name in released_values()},
              "ran_as": result.ran_as}
    if options.tie_rank == "argsort":  # the sort that orders equal values (default ids stay as they were)
        params["argsort"] = ORDER_NAME
    audio_sha = sha256_file(r.audio)
    tg_sha = sha256_file(r.textgrid) if r.textgrid else None
    ids = enc.ids()
    key = json.dumps([audio_sha, tg_sha, params, ids, r.split], sort_keys=True)
    gen_id = hashlib.sha256(key.encode()).hexdigest()[:16]
    _record(wh, r.speaker, {
        "generation_id": gen_id, "created_at": datetime.now(timezone.utc), "query_audio_path": str(r.audio),
        "query_audio_sha256": audio_sha, "query_textgrid_sha256": tg_sha, "query_duration_s": len(audio) / SAMPLE_RATE,
        "split": r.split, "mode": options.mode, "params_json": json.dumps(params, sort_keys=True),
        "gesture_encoder_id": ids["gesture"], "phase_encoder_id": ids["phase"], "audio_encoder_id": ids["audio"],
        "text_encoder_id": ids["text"], "database_windows": int(options.window_mask.sum()),
        "codes": [int(c) for c in result.codes], "source_take_ids": src_take, "source_code_index": src_index,
        "step_choice": [str(c) for c in result.step_choice], "output_bvh": str(r.out) if r.out else None,
        "n_frames": n_frames, "search_seconds": search_s})
    if not quiet:
        for note in search_notes(result, options.mode, codes_for_seconds(len(audio) / SAMPLE_RATE)):
            print(f"generate: {note}", file=sys.stderr)
        print(f"generate: {len(result.codes)} codes ({n_frames} frames) for {len(audio) / SAMPLE_RATE:.1f} s of speech "
              f"from {loaded.db.n_windows} windows of speaker {r.speaker}; database and models loaded in "
              f"{load_s:.1f} s, search {search_s * 1000:.0f} ms" + (f" -> {r.out}" if r.out else ""), file=sys.stderr)
    return Generation(gen_id, result, motion, n_frames, search_s, str(r.out) if r.out else None, src_take, src_index,
                      skeleton)


def _record(wh: Warehouse, speaker: int, row: dict) -> None:
    from warehouse.rows import table_from_rows

    wh.write_global("generations", row["generation_id"], table_from_rows("generations", [row]), speaker)
