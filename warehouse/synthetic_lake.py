"""A synthetic lake for search-database loads: speakers of one-minute takes, four encoders, random rows.

`build_warehouse(root, speakers, windows)` gives each speaker `windows` train windows of 4 s in takes of
15 windows plus a partial one (100 frames that no database uses), one take cut in halves at 8 s (2 train
windows, then test) and one test take of 3 windows; every derived table has the rows `encode` would store
(random values of the stored types), committed one speaker at a time, then compacted. Used by
tests/warehouse/test_search_cache.py and bench/search_load.py.
"""
from __future__ import annotations

import time
from datetime import datetime, timedelta, timezone
from pathlib import Path

import numpy as np
import pyarrow as pa

from pipeline.contract import (
    AUDIO_GROUPS,
    FRAMES_PER_CODE,
    FRAMES_PER_WINDOW,
    PAPER_CODES,
    PHASE_CHANNELS,
    POSE_DIM,
    STEPS_PER_WINDOW,
    TEXT_DIM,
    UNITS_PER_GROUP,
    WINDOW_SECONDS,
)

TAKE_WINDOWS = 15  # one-minute takes
EXTRA_FRAMES = 100  # a partial window at the end of every take: in no database
ENCODER_IDS = {"gesture": ("gesture_vqvae", "vq-synthetic0001"), "phase": ("phase_pae", "pae-synthetic0001"),
               "audio": ("audio_units_mfcc", "mfcc-synthetic001"), "text": ("text_minilm", "txt-synthetic0001")}


# ---------------------------------------------------------------- the synthetic warehouse

def _fixed(values: np.ndarray, width: int) -> pa.FixedSizeListArray:
    return pa.FixedSizeListArray.from_arrays(pa.array(np.ascontiguousarray(values, np.float32).ravel()), width)


def _take_rows(take_ids: list[str], n_frames: np.ndarray, speaker: int, emotions: list[str]) -> pa.Table:
    """takes rows with the columns the search reads set and the others null."""
    from schemas import table_spec

    spec = table_spec("takes")
    n = len(take_ids)
    given = {"take_id": pa.array(take_ids), "speaker_name": pa.array([f"s{speaker}"] * n),
             "emotion": pa.array(emotions), "fps": pa.array(np.full(n, 60, np.int16)),
             "n_frames": pa.array(n_frames.astype(np.int32)), "duration_s": pa.array(n_frames / 60.0),
             "commit_id": pa.array([f"c-{t}" for t in take_ids]),
             "ingested_at": pa.array([datetime.now(timezone.utc)] * n, pa.timestamp("us", tz="UTC"))}
    cols = [given[name].cast(t) if name in given else pa.nulls(n, t) for name, t, _ in spec.columns]
    return pa.Table.from_arrays(cols, schema=spec.schema)


def _speaker_tables(speaker: int, n_windows: int, rng: np.random.Generator) -> dict[str, pa.Table]:
    """One speaker's takes, splits and derived rows: `n_windows` train windows, a half-train take, a test take."""
    from schemas import table_spec

    n_full = max(1, n_windows // TAKE_WINDOWS)
    wins = np.full(n_full, TAKE_WINDOWS)
    wins[-1] += n_windows - wins.sum()  # the last train take makes up the count
    # take n_full: 2 train windows then 2 test ones (split at 8 s); take n_full + 1: test only
    wins = np.concatenate([wins, [4, 3]])
    n_takes = len(wins)
    take_ids = [f"{speaker}_s{speaker}_0_{k + 1}_{k + 1}" for k in range(n_takes)]
    frames = wins * FRAMES_PER_WINDOW + EXTRA_FRAMES
    emotions = [("neutral", "happiness", "anger")[k % 3] for k in range(n_takes)]
    dur = frames / 60.0
    split_take = take_ids[:n_full] + [take_ids[n_full], take_ids[n_full], take_ids[n_full + 1]]
    split_name = ["train"] * n_full + ["train", "test", "test"]
    split_start = np.concatenate([np.zeros(n_full), [0.0, 2 * WINDOW_SECONDS, 0.0]])
    split_end = np.concatenate([dur[:n_full], [2 * WINDOW_SECONDS, dur[n_full], dur[n_full + 1]]])
    splits = pa.table({"take_id": split_take, "split": split_name, "start_s": split_start, "end_s": split_end,
                       "split_rule": ["synthetic"] * len(split_take),
                       "commit_id": [f"c-{t}" for t in split_take]}).cast(table_spec("splits").schema)

    def per(counts: np.ndarray) -> tuple[pa.Array, np.ndarray, pa.Array]:
        """take_id, the index inside the take and take_commit_id for `counts[k]` rows of take k."""
        take = np.repeat(np.arange(n_takes), counts)
        index = np.arange(take.size) - np.repeat(np.cumsum(counts) - counts, counts)
        names = pa.array(take_ids)
        commits = pa.array([f"c-{t}" for t in take_ids])
        return names.take(pa.array(take)), index, commits.take(pa.array(take))

    n_code_rows = frames // FRAMES_PER_CODE
    tid, idx, tcid = per(n_code_rows)
    n = len(idx)
    codes = rng.integers(0, PAPER_CODES, n).astype(np.int16)
    gesture = pa.Table.from_arrays([tid, pa.array(idx.astype(np.int32)), pa.array((idx * FRAMES_PER_CODE).astype(np.int32)),
                                    pa.array(codes), pa.array([ENCODER_IDS["gesture"][1]] * n), tcid],
                                   schema=table_spec("gesture_codes").schema)
    text = pa.Table.from_arrays([tid, pa.array(idx.astype(np.int32)), pa.array(["w"] * n),
                                 _fixed(rng.standard_normal((n, TEXT_DIM), dtype=np.float32), TEXT_DIM),
                                 pa.array([ENCODER_IDS["text"][1]] * n), tcid],
                                schema=table_spec("text_context").schema)
    tid, idx, tcid = per(frames)
    n = len(idx)
    parts = [_fixed(rng.random((n, PHASE_CHANNELS), dtype=np.float32), PHASE_CHANNELS) for _ in range(4)]
    phase = pa.Table.from_arrays([tid, pa.array(idx.astype(np.int32)), *parts,
                                  pa.array([ENCODER_IDS["phase"][1]] * n), tcid], schema=table_spec("phase").schema)
    n_audio_windows = -(-frames // FRAMES_PER_WINDOW)
    tid, idx, tcid = per(n_audio_windows * STEPS_PER_WINDOW)
    n = len(idx)
    units = rng.integers(0, UNITS_PER_GROUP, (n, AUDIO_GROUPS)).astype(np.int16)
    audio = pa.Table.from_arrays([tid, pa.array((idx // STEPS_PER_WINDOW).astype(np.int32)),
                                  pa.array((idx % STEPS_PER_WINDOW).astype(np.int16)), pa.array(units[:, 0]),
                                  pa.array(units[:, 1]), pa.array([ENCODER_IDS["audio"][1]] * n), tcid],
                                 schema=table_spec("audio_units").schema)
    return {"takes": _take_rows(take_ids, frames, speaker, emotions), "splits": splits, "gesture_codes": gesture,
            "text_context": text, "phase": phase, "audio_units": audio}


def build_warehouse(root: Path, speakers: int, windows: int, seed: int = 0) -> dict:
    """A lake with `speakers` speakers of `windows` train windows each and four encoders; returns its sizes."""
    from warehouse.catalog import build_catalog
    from warehouse.lake import Replace, commit
    from warehouse.maintenance import compact
    from warehouse.models import EncoderRecord
    from warehouse.rows import table_from_rows
    from warehouse.store import Warehouse

    t0 = time.perf_counter()
    wh = Warehouse(root)
    wh.connection(create=True)
    build_catalog(wh)
    rng = np.random.default_rng(seed)
    created = datetime(2024, 1, 1, tzinfo=timezone.utc)
    for k, (group, (kind, eid)) in enumerate(ENCODER_IDS.items()):
        n_codes = PAPER_CODES if group == "gesture" else (UNITS_PER_GROUP if group == "audio" else None)
        record = EncoderRecord(eid, kind, "small", {"synthetic": True}, n_codes=n_codes,
                               created_at=created + timedelta(minutes=k))
        wh.write_global("encoders", eid, table_from_rows("encoders", [record.row()]))
    sig = pa.table({"encoder_id": [ENCODER_IDS["gesture"][1]] * PAPER_CODES,
                    "code": np.arange(PAPER_CODES, dtype=np.int16),
                    "signature": pa.ListArray.from_arrays(pa.array(np.arange(PAPER_CODES + 1, dtype=np.int32) * POSE_DIM),
                                                          pa.array(rng.standard_normal(PAPER_CODES * POSE_DIM,
                                                                                       dtype=np.float32)))})
    wh.write_global("code_signatures", ENCODER_IDS["gesture"][1], sig)
    rows = 0
    for speaker in range(1, speakers + 1):
        tables = _speaker_tables(speaker, windows, rng)
        changes = [Replace(name, wh._rows(name, t, speaker)) for name, t in tables.items()]
        commit(wh.connection(), changes, f"synthetic speaker {speaker}")
        rows += sum(t.num_rows for t in tables.values())
    compact(wh)
    wh.close()
    return {"speakers": speakers, "windows_per_speaker": windows, "rows": rows,
            "build_seconds": round(time.perf_counter() - t0, 1),
            "data_bytes": sum(p.stat().st_size for p in (root / "data").rglob("*.parquet"))}


