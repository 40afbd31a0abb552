"""The search layer's queries: load a matching database from the warehouse into arrays through DuckDB, or from
its cache file (warehouse.search_cache)."""
from __future__ import annotations

import sys
import threading
from dataclasses import asdict, dataclass
from datetime import datetime

import numpy as np
import pyarrow as pa

from pipeline.contract import (
    AUDIO_GROUPS,
    CODES_PER_WINDOW,
    FRAMES_PER_WINDOW,
    STEPS_PER_WINDOW,
    TEXT_DIM,
    WINDOW_SECONDS,
)
from pipeline.search.qpgesture import PHASE_VALUES, MatchingDatabase
from warehouse import search_cache
from warehouse.catalog import reader
from warehouse.location import sql_quote
from warehouse.models import EncoderRecord, find_encoder, list_encoders
from warehouse.store import Warehouse


@dataclass
class DatabaseEncoders:
    """The encoders a matching database was built with; a query must use the same ones."""

    gesture: EncoderRecord
    phase: EncoderRecord
    audio: EncoderRecord
    text: EncoderRecord | None

    def ids(self) -> dict[str, str | None]:
        return {"gesture": self.gesture.encoder_id, "phase": self.phase.encoder_id,
                "audio": self.audio.encoder_id, "text": self.text.encoder_id if self.text else None}


@dataclass
class LoadedDatabase:
    """A matching database plus where each window came from."""

    db: MatchingDatabase
    encoders: DatabaseEncoders
    speakers: list[int]
    split: str
    window_take: np.ndarray   # (W,) take_id
    window_index: np.ndarray  # (W,) window number k inside its take: frames 240k .. 240k+239
    window_emotion: np.ndarray  # (W,) emotion of the take, for control masks


def choose_encoders(wh: Warehouse, encoder_ids: dict[str, str] | None = None,
                    use_text: bool = True) -> DatabaseEncoders:
    """The newest encoder of each kind unless named."""
    ids = encoder_ids or {}
    known = list_encoders(wh)  # read once, looked up four times
    text = None
    if use_text:
        try:
            text = find_encoder(wh, "text", ids.get("text"), known)
        except ValueError:
            if ids.get("text"):
                raise
    return DatabaseEncoders(find_encoder(wh, "gesture", ids.get("gesture"), known),
                            find_encoder(wh, "phase", ids.get("phase"), known),
                            find_encoder(wh, "audio", ids.get("audio"), known), text)


# The complete 4 s windows of the chosen speakers' takes that lie inside a range of the split, in take order.
_WINDOWS_SQL = """
    SELECT t.take_id, CAST(r.k AS INTEGER) AS win, any_value(t.emotion) AS emotion,
           CAST(any_value(t.n_frames) // {FRAMES_PER_WINDOW} AS INTEGER) AS take_windows
    FROM takes t JOIN splits s ON s.take_id = t.take_id AND s.split = '{split}',
         range(CAST(t.n_frames // {FRAMES_PER_WINDOW} AS BIGINT)) AS r(k)
    WHERE t.speaker_id IN ({speakers})
      AND s.start_s <= r.k * {WINDOW_SECONDS} + 1e-6 AND (r.k + 1) * {WINDOW_SECONDS} <= s.end_s + 1e-6
    GROUP BY t.take_id, r.k
    ORDER BY t.take_id, win
"""

# Per derived table: its index column, how many rows one window has, and the value columns read.
_DERIVED = {
    "gesture_codes": ("x.code_index", CODES_PER_WINDOW, "x.code"),
    "audio_units": ('x."window" * ' + str(STEPS_PER_WINDOW) + " + x.step", STEPS_PER_WINDOW, "x.g0, x.g1"),
    "phase": ("x.frame", FRAMES_PER_WINDOW, "x.phase, x.amplitude"),
    "text_context": ("x.code_index", CODES_PER_WINDOW, "x.embedding"),
}


class NoDatabaseWindows(ValueError):
    """The chosen speakers have no complete 4 s window in the split (a speaker of the held-out splits only)."""


def load_matching_database(wh: Warehouse, speakers: list[int], split: str = "train",
                           encoders: DatabaseEncoders | None = None, cache: bool = True) -> LoadedDatabase:
    """Every complete non-overlapping 240-frame window of the chosen speakers' split, as search arrays.

    With `cache` (the default) a local lake keeps the arrays in a file under `<warehouse>/cache/search_db/`,
    keyed by the request and the snapshot of the newest change to the tables read (warehouse.search_cache):
    the next load of the same database reads that file instead of querying the lake. `encoders` None means
    the newest of each group, as `choose_encoders` picks them (a cache hit then needs no encoder lookup).
    """
    speakers = sorted({int(s) for s in speakers})
    con = reader(wh)  # this thread's open read-only connection: no attach per load
    folder = search_cache.cache_dir(wh) if cache else None
    if folder is None:
        return _load(con, wh, speakers, split, encoders or choose_encoders(wh))
    wanted = encoders.ids() if encoders is not None else "newest"
    key = search_cache.make_key(con, speakers, split, wanted)
    entry = search_cache.read_entry(folder, key)
    if entry is not None:
        try:
            return _from_entry(*entry, speakers, split, encoders)
        except (ValueError, KeyError, TypeError, IndexError):  # readable but not a database of this layout
            pass
    enc = encoders or choose_encoders(wh)
    loaded = _load(con, wh, speakers, split, enc)
    if search_cache.make_key(con, speakers, split, wanted) == key:  # nothing it read changed meanwhile
        try:
            search_cache.write_entry(folder, key, *_to_entry(loaded))
        except OSError as exc:  # a read-only warehouse folder, a full disk: the load itself stands
            print(f"gesturedb: search database cache not written ({exc})", file=sys.stderr)
    return loaded


def _load(con, wh: Warehouse, speakers: list[int], split: str, enc: DatabaseEncoders) -> LoadedDatabase:
    """The database straight from the lake: one query per table, rows placed by index in numpy."""
    windows = con.sql(_WINDOWS_SQL.format(speakers=", ".join(str(s) for s in speakers) or "NULL",
                                          FRAMES_PER_WINDOW=FRAMES_PER_WINDOW, WINDOW_SECONDS=float(WINDOW_SECONDS),
                                          split=sql_quote(split))).fetchnumpy()
    n = len(windows["take_id"])
    if n == 0:
        raise NoDatabaseWindows(f"no complete 4 s windows for speakers {speakers} in split {split!r} of {wh.root}")
    take_of = np.asarray(windows["take_id"], dtype=object)
    win = np.asarray(windows["win"], np.int64)
    first = np.r_[True, take_of[1:] != take_of[:-1]]  # windows come ordered by take, then window
    take_no = np.cumsum(first) - 1
    takes = take_of[first]
    take_windows = np.asarray(windows["take_windows"], np.int64)[first]
    # (take, window k) -> database row, -1 for a window outside the split
    base = np.r_[0, np.cumsum(take_windows)[:-1]]
    lookup = np.full(int(take_windows.sum()), -1, np.int64)
    lookup[base[take_no] + win] = np.arange(n)
    place = _Placement(takes, take_windows, base, lookup, n)
    name = f"_db_takes_{threading.get_ident()}"
    con.register(name, pa.table({"take_id": pa.array(takes.tolist(), pa.string()),
                                 "take_no": np.arange(len(takes), dtype=np.int32)}))
    try:
        codes = _rows(con, name, speakers, "gesture_codes", enc.gesture, place)
        units = _rows(con, name, speakers, "audio_units", enc.audio, place)
        phase = _rows(con, name, speakers, "phase", enc.phase, place)
        text = _rows(con, name, speakers, "text_context", enc.text, place) if enc.text is not None else None
        sig = con.sql(f"SELECT signature FROM code_signatures WHERE encoder_id = '{sql_quote(enc.gesture.encoder_id)}' "
                      "ORDER BY code").to_arrow_table()
    finally:
        con.unregister(name)
    n_codes = int(enc.gesture.n_codes)
    code_array = codes[0].astype(np.int16).reshape(n, CODES_PER_WINDOW)
    # Rarity counts the codes of the database itself (its split's windows), as the released code counts the
    # training codes: the held-out takes of the speaker never weigh in.
    frequency = np.bincount(code_array.ravel(), minlength=n_codes).astype(np.float64) / code_array.size
    text_array = (text[0].reshape(n, CODES_PER_WINDOW, -1) if text is not None
                  else np.zeros((n, CODES_PER_WINDOW, TEXT_DIM), np.float32))
    db = MatchingDatabase(
        codes=code_array,
        audio_units=np.stack(units, -1).astype(np.int16).reshape(n, STEPS_PER_WINDOW, AUDIO_GROUPS),
        text=text_array,
        phase=np.concatenate(phase, axis=1).reshape(n, FRAMES_PER_WINDOW, PHASE_VALUES),
        take_ids=take_of, start_s=win.astype(np.float64) * WINDOW_SECONDS,
        signatures=_fixed(sig.column("signature")).reshape(n_codes, -1), code_frequency=frequency)
    return LoadedDatabase(db, enc, speakers, split, take_of, win, np.asarray(windows["emotion"], object))


@dataclass
class _Placement:
    """Where the rows of a derived table go: per take its windows, and which of them are database rows."""

    takes: np.ndarray  # (T,) take ids of the database, sorted
    take_windows: np.ndarray  # (T,) complete windows of each take
    base: np.ndarray  # (T,) first lookup slot of each take
    lookup: np.ndarray  # (sum take_windows,) database row of (take, window), -1 outside the split
    n: int  # database rows (windows)


def _rows(con, takes_view: str, speakers: list[int], table: str, record: EncoderRecord,
          place: _Placement) -> list[np.ndarray]:
    """One encoder's values of a derived table in database order: per value column a (W * per, width) array.

    Reads the speakers' rows of the encoder in one unordered query (the partition column prunes files; the
    values are literals, as a prepared statement's parameters keep DuckLake from pruning: 25 s instead of
    0.4 s for one speaker's phase rows) and
    puts each row where its (take, index) says; rows of other windows (held-out ranges, a take's partial
    last window) are dropped. Every slot must be filled exactly once."""
    index, per, columns = _DERIVED[table]
    sql = (f"SELECT t.take_no, CAST({index} AS BIGINT) AS i, {columns} FROM {table} x "
           f"JOIN {takes_view} t ON t.take_id = x.take_id "
           f"WHERE x.encoder_id = '{sql_quote(record.encoder_id)}' AND x.speaker_id IN ({', '.join(str(s) for s in speakers) or 'NULL'})")
    got = con.sql(sql).to_arrow_table()
    take_no = got.column("take_no").to_numpy()
    i = got.column("i").to_numpy()
    k = i // per
    inside = (i >= 0) & (k < place.take_windows[take_no])
    row = np.full(len(i), -1, np.int64)
    row[inside] = place.lookup[place.base[take_no[inside]] + k[inside]]
    keep = np.flatnonzero(row >= 0)
    dest = row[keep] * per + i[keep] % per
    expected = place.n * per
    filled = np.zeros(expected, bool)
    filled[dest] = True
    if len(keep) != expected or not filled.all():
        have = int(filled.sum())
        raise ValueError(f"{table}: encoder {record.encoder_id} ({record.kind}) covers {have} of the {expected} "
                         f"rows the database windows need" + (f" ({len(keep) - have} twice)" if len(keep) > have
                                                              else "") + ": run `gesturedb encode` for these takes")
    in_order = len(keep) == len(i) and bool((dest == np.arange(expected)).all())
    out = []
    for name in got.column_names[2:]:
        values = _values(got.column(name))
        if in_order:
            out.append(values)
            continue
        placed = np.empty((expected,) + values.shape[1:], values.dtype)
        placed[dest] = values[keep]
        out.append(placed)
    return out


def _values(column: pa.ChunkedArray) -> np.ndarray:
    """A column as numpy: plain values as they are, lists of equal length as (rows, width) float32."""
    arr = column.combine_chunks()
    if not (pa.types.is_list(arr.type) or pa.types.is_fixed_size_list(arr.type) or pa.types.is_large_list(arr.type)):
        return arr.to_numpy(zero_copy_only=False)
    return _fixed(arr)


def _fixed(column) -> np.ndarray:
    arr = column.combine_chunks() if isinstance(column, pa.ChunkedArray) else column
    flat = np.asarray(arr.flatten().to_numpy(), np.float32)  # fixed-size or plain lists of equal length
    return flat.reshape(len(arr), -1) if len(arr) else flat.reshape(0, 0)


# ---------------------------------------------------------------- the cache entry

def _to_entry(loaded: LoadedDatabase) -> tuple[dict[str, np.ndarray], dict]:
    """A loaded database as the arrays and metadata of a cache file."""
    db = loaded.db
    takes, take_index = np.unique(np.asarray(loaded.window_take, dtype=str), return_inverse=True)
    emotions = sorted({e for e in loaded.window_emotion.tolist() if e is not None})
    emotion_code = {e: i for i, e in enumerate(emotions)}
    emotion_index = np.array([emotion_code.get(e, -1) for e in loaded.window_emotion.tolist()], np.int32)
    arrays = {"codes": db.codes, "audio_units": db.audio_units, "text": db.text, "phase": db.phase,
              "start_s": db.start_s, "signatures": db.signatures, "code_frequency": db.code_frequency,
              "take_index": take_index.astype(np.int32), "window_index": loaded.window_index.astype(np.int64),
              "emotion_index": emotion_index}
    meta = {"takes": takes.tolist(), "emotions": emotions,
            "encoders": {g: _record_json(r) for g, r in vars(loaded.encoders).items()}}
    return arrays, meta


def _from_entry(arrays: dict[str, np.ndarray], meta: dict, speakers: list[int], split: str,
                encoders: DatabaseEncoders | None) -> LoadedDatabase:
    takes = np.array(meta["takes"], dtype=object)
    take_of = takes[arrays["take_index"]]
    emotions = np.array(meta["emotions"] + [None], dtype=object)  # index -1: no emotion
    db = MatchingDatabase.from_stored(
        codes=arrays["codes"], audio_units=arrays["audio_units"], text=arrays["text"], phase=arrays["phase"],
        take_ids=take_of, start_s=arrays["start_s"], signatures=arrays["signatures"],
        code_frequency=arrays["code_frequency"])
    if encoders is None:
        encoders = DatabaseEncoders(**{g: _record_of(r) for g, r in meta["encoders"].items()})
    return LoadedDatabase(db, encoders, speakers, split, take_of, arrays["window_index"],
                          emotions[arrays["emotion_index"]])


def _record_json(record: EncoderRecord | None) -> dict | None:
    if record is None:
        return None
    out = asdict(record)
    out["created_at"] = record.created_at.isoformat() if record.created_at else None
    return out


def _record_of(data: dict | None) -> EncoderRecord | None:
    if data is None:
        return None
    data = dict(data)
    data["created_at"] = datetime.fromisoformat(data["created_at"]) if data["created_at"] else None
    return EncoderRecord(**data)
