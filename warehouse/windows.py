"""Fixed-length windows over a split's takes, read from the warehouse at one snapshot without loading its tables.

`build_index` lists every window of a split (its ranges in `splits`, some speakers, one snapshot): windows of
`window` frames at 60 fps, every `stride` frames, inside each take range, starting on the 8-frame code grid so
that codes and text contexts line up with the frames. `WindowReader` fetches fields of windows:

  * `read(ids)`: any windows (one, or a batch), one DuckDB query per table with a take_id + frame range join
    against the batch, so a random-access dataset reads only the rows of the windows it asks for;
  * `stream(segment)`: the windows of one take range in order, each table streamed as Arrow record batches
    (`to_arrow_reader`), so memory stays at a few batches however long the take.

Fields (per window of T frames): `poses` (T, 135) float32; `audio` (T / 60 * 16000,) float32, the take's
samples in the lake (`audio_pcm`, as decoded at ingest; zeros past their end); `words` word ids per frame (T,) or per code (T / 8,) int64 from a `Vocabulary`; `text`
(T / 8, 384) float32 text contexts; `codes` (T / 8,) int64 gesture codes; `phase` (T, 4, 8) float32, the
PHASE_PARAMS of each frame. Every read sees the snapshot the index was built at (`AT (VERSION => n)`), on
a read-only connection that each process and thread opens for itself: a DataLoader worker never uses its
parent's (start workers by forkserver or spawn: gesturedb.torch.loader), and a concurrent ingest changes nothing
a reader sees.
"""
from __future__ import annotations

import json
import os
import threading
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import ClassVar

import duckdb
import numpy as np
import pyarrow as pa

from pipeline.contract import (
    FPS,
    FRAMES_PER_CODE,
    FRAMES_PER_WINDOW,
    PHASE_CHANNELS,
    POSE_DIM,
    SAMPLE_RATE,
    TEXT_DIM,
    frame_to_sample,
)
from warehouse.audio import not_stored, range_samples, take_samples
from warehouse.features import TakeInfo
from warehouse.lake import check_snapshot, connect_lake, current_snapshot, table_ref
from warehouse.location import LakeLocation, sql_list, sql_quote
from warehouse.models import EncoderRecord, find_encoder
from warehouse.store import Warehouse

FIELDS = ("poses", "audio", "words", "text", "codes", "phase")
PHASE_PARAMS = ("phase", "frequency", "amplitude", "offset")  # the order of a phase window's second axis
WORDS_PER = ("frame", "code")
STREAM_BATCH_ROWS = 8192  # Arrow rows per record batch a stream pulls


@dataclass(frozen=True)
class TableField:
    """A field made of one table's rows: one row per frame (or per code) of a take."""

    name: str
    table: str
    position: str  # the column that numbers a take's rows
    columns: tuple[str, ...]
    per_code: bool
    group: str | None  # the encoder group whose rows it reads; None for the take's own rows
    dtype: str
    shape: tuple[int, ...]  # of one row's value

    @property
    def unit(self) -> int:
        """Frames per row."""
        return FRAMES_PER_CODE if self.per_code else 1


TABLE_FIELDS = {
    "poses": TableField("poses", "poses", "frame", ("rotmat",), False, None, "float32", (POSE_DIM,)),
    "phase": TableField("phase", "phase", "frame", PHASE_PARAMS, False, "phase", "float32",
                        (len(PHASE_PARAMS), PHASE_CHANNELS)),
    "codes": TableField("codes", "gesture_codes", "code_index", ("code",), True, "gesture", "int64", ()),
    "text": TableField("text", "text_context", "code_index", ("embedding",), True, "text", "float32", (TEXT_DIM,)),
}


def _literal(value, sql_type: str) -> str:
    if sql_type == "VARCHAR":
        return f"'{sql_quote(str(value))}'"
    return f"{float(value)!r}::DOUBLE" if sql_type == "DOUBLE" else f"{int(value)}::BIGINT"


def _rows_sql(columns: dict[str, tuple[str, list]]) -> str:
    """A subquery of literal rows, one column per item (name: (SQL type, values)).

    Literals, not list parameters or a registered Arrow table: binding a Python list probes imports per value
    and registering a table on a connection with the lake attached costs ~15 ms, per read."""
    rows = zip(*([_literal(v, sql_type) for v in values] for sql_type, values in columns.values()))
    values = ", ".join("(" + ", ".join(row) + ")" for row in rows)
    return f"(SELECT * FROM (VALUES {values}) AS v({', '.join(columns)}))"


# --- vocabulary ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Vocabulary:
    """Word ids: 0 is no word (silence), 1 a word outside the vocabulary, then the words in sorted order."""

    words: tuple[str, ...]
    NONE: ClassVar[int] = 0
    UNKNOWN: ClassVar[int] = 1
    FORMAT: ClassVar[str] = "gesturedb.vocabulary"

    @classmethod
    def from_words(cls, words) -> Vocabulary:
        """The sorted distinct words."""
        return cls(tuple(str(w) for w in np.unique(np.asarray(list(words), dtype=object).astype(str))))

    def __len__(self) -> int:
        return len(self.words) + 2

    def ids(self, words) -> np.ndarray:
        """The id of each word (UNKNOWN for words outside the vocabulary), int64."""
        words = np.asarray(words, dtype=object).astype(str)
        known = np.asarray(self.words, dtype=str)
        if not len(known) or not len(words):
            return np.full(len(words), self.UNKNOWN, np.int64)
        pos = np.minimum(np.searchsorted(known, words), len(known) - 1)
        return np.where(known[pos] == words, pos + 2, self.UNKNOWN).astype(np.int64)

    def save(self, path: str | Path) -> Path:
        """Write the vocabulary as JSON (to train and evaluate with the same ids)."""
        path = Path(path)
        path.write_text(json.dumps({"format": self.FORMAT, "version": 1, "none": self.NONE,
                                    "unknown": self.UNKNOWN, "words": list(self.words)}, ensure_ascii=False))
        return path

    @classmethod
    def load(cls, path: str | Path) -> Vocabulary:
        """A vocabulary written by `save`."""
        path = Path(path)
        try:
            spec = json.loads(path.read_text())
            if spec.get("format") != cls.FORMAT:
                raise ValueError(f"format is {spec.get('format')!r}, not {cls.FORMAT!r}")
            return cls(tuple(str(w) for w in spec["words"]))
        except (ValueError, KeyError, TypeError, AttributeError) as exc:
            raise ValueError(f"{path} is not a gesturedb vocabulary ({exc})") from None


# --- the index ----------------------------------------------------------------------------------------
@dataclass
class WindowIndex:
    """Every window of a split at one snapshot, and what reading its fields needs (picklable: no connection)."""

    root: str
    location: LakeLocation
    snapshot: int
    split: str
    speakers: list[int]
    fields: tuple[str, ...]
    window: int
    stride: int
    words_per: str
    encoders: dict[str, str]  # field -> the encoder_id whose rows it reads
    takes: list[TakeInfo]
    segments: np.ndarray  # (S, 3) int64: take index, first frame, end frame of each take range of the split
    take: np.ndarray  # (W,) int64 take index of each window
    start: np.ndarray  # (W,) int64 first frame of each window
    segment: np.ndarray  # (W,) int64 segment of each window
    vocabulary: Vocabulary | None = None
    pose_dim: int = POSE_DIM  # values per pose row: the takes' joint map's

    def __len__(self) -> int:
        return len(self.start)

    def spec(self, name: str) -> TableField:
        """The table field `name`, as wide as this index's poses."""
        spec = TABLE_FIELDS[name]
        return replace(spec, shape=(self.pose_dim,)) if name == "poses" else spec

    @property
    def audio_samples(self) -> int:
        """Samples of one window's audio."""
        return frame_to_sample(self.window)

    def segment_windows(self, segment: int) -> np.ndarray:
        """The window ids of one segment, in frame order."""
        lo, hi = np.searchsorted(self.segment, [segment, segment + 1])
        return np.arange(lo, hi)


def check_options(fields, window: int, stride: int, words_per: str = "frame") -> tuple[str, ...]:
    """The fields as a tuple, once they, the window, the stride and words_per are known to be valid."""
    fields = (fields,) if isinstance(fields, str) else tuple(fields)
    unknown = [f for f in fields if f not in FIELDS]
    if unknown or not fields:
        what = f"unknown field {unknown[0]!r}" if unknown else "no fields asked for"
        raise ValueError(f"{what}; fields are {', '.join(FIELDS)}")
    if len(set(fields)) != len(fields):
        raise ValueError(f"fields {list(fields)} name one field twice")
    if words_per not in WORDS_PER:
        raise ValueError(f"words_per must be one of {', '.join(WORDS_PER)}, not {words_per!r}")
    if int(window) != window or window <= 0 or int(stride) != stride or stride <= 0:
        raise ValueError(f"window ({window}) and stride ({stride}) must be positive whole numbers of frames")
    per_code = [f for f in fields if (f in TABLE_FIELDS and TABLE_FIELDS[f].per_code)
                or (f == "words" and words_per == "code")]
    if per_code and (window % FRAMES_PER_CODE or stride % FRAMES_PER_CODE):
        raise ValueError(f"fields {', '.join(per_code)} are per code of {FRAMES_PER_CODE} frames: window "
                         f"({window}) and stride ({stride}) must be multiples of {FRAMES_PER_CODE}")
    return fields


def open_reader(location: LakeLocation, threads: int | None = None) -> duckdb.DuckDBPyConnection:
    """A new read-only connection to the lake (queries name their snapshot)."""
    con = connect_lake(location, read_only=True)
    if threads:
        con.execute(f"SET threads = {int(threads)}")
    return con


def build_index(warehouse: Warehouse | str | Path, split: str = "train", speakers: list[int] | None = None,
                snapshot: int | None = None, fields=("poses",), window: int = FRAMES_PER_WINDOW,
                stride: int | None = None, encoders: dict[str, str] | None = None,
                vocabulary: Vocabulary | str | Path | None = None, words_per: str = "frame",
                con: duckdb.DuckDBPyConnection | None = None) -> WindowIndex:
    """The windows of `split` (its take ranges at `snapshot`, default the newest, which is then pinned).

    `encoders` names encoder ids by group (gesture, phase, text) like search_db.choose_encoders; the others
    are the newest of their group at the snapshot. `vocabulary` (or a file `Vocabulary.save` wrote) gives
    the word ids; by default it is built from the words of the split's ranges.
    """
    wh = warehouse if isinstance(warehouse, Warehouse) else Warehouse(warehouse)
    stride = window if stride is None else stride
    fields = check_options(fields, window, stride, words_per)
    wh.check_layout()
    if not wh.exists():
        raise FileNotFoundError(f"no warehouse at {wh.root}: run `gesturedb ingest` or `gesturedb demo` "
                                "with this --warehouse first")
    own = con is None
    con = open_reader(wh.location) if own else con
    try:
        snap = check_snapshot(con, snapshot) if snapshot is not None else current_snapshot(con)
        takes, segments = _segments(con, wh, split, speakers, snap)
        take, start, segment = _windows(segments, int(window), int(stride))
        if not len(start):
            longest = int((segments[:, 2] - segments[:, 1]).max()) if len(segments) else 0
            raise ValueError(f"split {split!r} of {wh.root} (snapshot {snap}) has no range of {window} frames "
                             f"for a window: its longest is {longest} frames")
        index = WindowIndex(str(wh.root), wh.location, snap, split, sorted({t.speaker_id for t in takes}),
                            fields, int(window), int(stride), words_per, {}, takes, segments, take, start, segment)
        index.encoders = _encoders(con, wh, index, encoders or {})
        if "poses" in fields:
            index.pose_dim = _pose_dim(con, index)
        if "audio" in fields:
            _check_audio(con, index)
        if "words" in fields:
            index.vocabulary = (vocabulary if isinstance(vocabulary, Vocabulary)
                                else Vocabulary.load(vocabulary) if vocabulary is not None
                                else _split_vocabulary(con, index))
        return index
    finally:
        if own:
            con.close()


def _segments(con, wh: Warehouse, split: str, speakers, snap: int) -> tuple[list[TakeInfo], np.ndarray]:
    """The split's takes and their frame ranges [f0, f1) at 60 fps, rounded as features.split_segments does."""
    known = [r[0] for r in con.execute(f"SELECT DISTINCT split FROM {table_ref('splits', snap)} ORDER BY 1").fetchall()]
    if split not in known:
        raise ValueError(f"no split {split!r} in {wh.root} at snapshot {snap}; it has {', '.join(known) or 'none'}")
    sql = (f"SELECT t.take_id, t.speaker_id, t.commit_id, t.n_frames, t.duration_s, s.start_s, s.end_s "
           f"FROM {table_ref('splits', snap, 's')} JOIN {table_ref('takes', snap, 't')} USING (take_id) WHERE s.split = ?")
    params: list = [split]
    if speakers:
        sql += " AND list_contains(?, t.speaker_id)"
        params.append([int(s) for s in speakers])
    rows = con.execute(sql + " ORDER BY t.take_id, s.start_s", params).fetchall()
    if not rows:
        have = [r[0] for r in con.execute(f"SELECT DISTINCT t.speaker_id FROM {table_ref('splits', snap, 's')} JOIN "
                                          f"{table_ref('takes', snap, 't')} USING (take_id) WHERE s.split = ? ORDER BY 1",
                                          [split]).fetchall()]
        whose = f"of speakers {list(speakers)}" if speakers else "committed"
        raise ValueError(f"split {split!r} of {wh.root} at snapshot {snap} has no takes {whose}; its speakers are "
                         f"{', '.join(map(str, have)) or 'none'}")
    takes: dict[str, TakeInfo] = {}
    for take_id, speaker_id, commit_id, n_frames, duration_s, _, _ in rows:  # a handful of ranges per take
        takes.setdefault(take_id, TakeInfo(take_id, int(speaker_id), commit_id, int(n_frames), float(duration_s)))
    order = {take_id: i for i, take_id in enumerate(takes)}
    t = np.array([order[r[0]] for r in rows], np.int64)
    n_frames = np.array([r[3] for r in rows], np.int64)
    # np.rint rounds half to even, as Python's round in split_segments does
    f0 = np.rint(np.array([r[5] for r in rows], np.float64) * FPS).astype(np.int64)
    f1 = np.minimum(n_frames, np.rint(np.array([r[6] for r in rows], np.float64) * FPS).astype(np.int64))
    keep = f1 > f0
    return list(takes.values()), np.stack([t[keep], f0[keep], f1[keep]], axis=1)


def _windows(segments: np.ndarray, window: int, stride: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Window starts: from each range's first code boundary, every `stride` frames, while a window fits."""
    first = -(-segments[:, 1] // FRAMES_PER_CODE) * FRAMES_PER_CODE
    room = segments[:, 2] - first - window
    counts = np.where(room >= 0, room // stride + 1, 0)
    segment = np.repeat(np.arange(len(segments)), counts)
    offset = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    return segments[segment, 0], first[segment] + offset * stride, segment


def _pose_dim(con, index: WindowIndex) -> int:
    """Values per pose row of the index's takes: their joint map's (BEAT's before takes named joint maps)."""
    columns = {d[0] for d in con.execute(f"SELECT * FROM {table_ref('takes', index.snapshot)} LIMIT 0").description}
    if "joint_map" not in columns:
        return POSE_DIM
    try:
        rows = con.execute(f"SELECT DISTINCT t.joint_map, j.pose_dim FROM {table_ref('takes', index.snapshot, 't')} "
                           f"LEFT JOIN {table_ref('joint_maps', index.snapshot, 'j')} USING (joint_map) "
                           f"WHERE t.take_id IN ({sql_list([t.take_id for t in index.takes])})").fetchall()
    except duckdb.CatalogException:  # a lake from before joint maps: every take is BEAT's
        return POSE_DIM
    dims = {name: POSE_DIM if dim is None else int(dim) for name, dim in rows}
    if len(set(dims.values())) > 1:
        maps = ", ".join(f"{name or 'beat'}: {dim}" for name, dim in sorted(dims.items(), key=str))
        raise ValueError(f"the takes of split {index.split!r} have poses of different widths (joint maps {maps}): "
                         "choose speakers of one joint map")
    return next(iter(dims.values()))


def _encoders(con, wh: Warehouse, index: WindowIndex, asked: dict[str, str]) -> dict[str, str]:
    """The encoder of each derived field: the one named for its group, else the newest at the snapshot."""
    groups = {TABLE_FIELDS[f].group for f in TABLE_FIELDS}
    if set(asked) - groups:
        raise ValueError(f"encoders names groups {sorted(set(asked) - groups)}; dataset fields read the groups "
                         f"{', '.join(sorted(g for g in groups if g))}")
    derived = [f for f in index.fields if f in TABLE_FIELDS and TABLE_FIELDS[f].group]
    if not derived:
        return {}
    rows = con.execute(f"SELECT encoder_id, kind, profile, config_json, n_codes, created_at "
                       f"FROM {table_ref('encoders', index.snapshot)}").fetchall()
    known = sorted((EncoderRecord(encoder_id=r[0], kind=r[1], profile=r[2], config=json.loads(r[3] or "{}"),
                                  n_codes=r[4], created_at=r[5]) for r in rows), key=lambda e: e.created_at)
    out = {}
    for name in derived:
        spec = TABLE_FIELDS[name]
        try:  # the rule of search_db.choose_encoders: named, else the newest of the group
            record = find_encoder(wh, spec.group, asked.get(spec.group), known)
        except ValueError as exc:
            raise ValueError(f"field {name!r} reads {spec.table}, made by a {spec.group} encoder, and there is none "
                             f"at snapshot {index.snapshot}: {exc}, then `gesturedb encode --warehouse "
                             f"{wh.root}`") from None
        _check_rows(con, index, name, record.encoder_id)
        out[name] = record.encoder_id
    return out


def _check_rows(con, index: WindowIndex, name: str, encoder_id: str) -> None:
    """Refuse a derived field whose encoder has not encoded every row the windows need."""
    spec = TABLE_FIELDS[name]
    need = np.zeros(len(index.takes), np.int64)
    np.maximum.at(need, index.take, (index.start + index.window) // spec.unit)
    takes = _rows_sql({"take_id": ("VARCHAR", [t.take_id for t in index.takes]),
                       "commit_id": ("VARCHAR", [t.commit_id for t in index.takes]), "need": ("BIGINT", need.tolist())})
    have = con.execute(
        f'SELECT n.take_id, n.need, count(x.take_id) FROM {takes} n LEFT JOIN '
        f'{table_ref(spec.table, index.snapshot, "x")} ON x.take_id = n.take_id AND x.take_commit_id = n.commit_id '
        f'AND x.encoder_id = ? AND x."{spec.position}" < n.need WHERE n.need > 0 GROUP BY ALL ORDER BY 1',
        [encoder_id]).fetchall()
    short = [take_id for take_id, n, got in have if got < n]
    if short:
        raise ValueError(f"field {name!r}: {spec.table} lacks rows of encoder {encoder_id} for {len(short)} of "
                         f"{len(have)} takes at snapshot {index.snapshot} (e.g. {', '.join(short[:3])}): run "
                         f"`gesturedb encode --warehouse {index.root}`")


def _check_audio(con, index: WindowIndex) -> None:
    """Every take of the index has its samples in the lake at the index's snapshot (else how to store them)."""
    names = [t.take_id for t in index.takes]
    try:
        rows = con.execute(f"SELECT DISTINCT take_id FROM {table_ref('audio_pcm', index.snapshot)} "
                           f"WHERE take_id IN ({sql_list(names)})").fetchall()
    except duckdb.CatalogException:  # a snapshot from before the lake held audio
        rows = []
    missing = sorted(set(names) - {r[0] for r in rows})
    if missing:
        raise not_stored(missing, f"{index.root} snapshot {index.snapshot}")


def _split_vocabulary(con, index: WindowIndex) -> Vocabulary:
    """The distinct words spoken inside the split's ranges."""
    seg = index.segments
    ranges = _rows_sql({"take_id": ("VARCHAR", [index.takes[i].take_id for i in seg[:, 0]]),
                        "t0": ("DOUBLE", (seg[:, 1] / FPS).tolist()), "t1": ("DOUBLE", (seg[:, 2] / FPS).tolist())})
    words = con.execute(f"SELECT DISTINCT w.word FROM {table_ref('words', index.snapshot, 'w')} "
                        f"JOIN {ranges} r ON w.take_id = r.take_id AND w.end_s > r.t0 AND w.start_s < r.t1 "
                        f"WHERE w.take_id IN ({sql_list([t.take_id for t in index.takes])})").fetchall()
    return Vocabulary.from_words(w[0] for w in words)


def shard_segments(index: WindowIndex, shards: int, order: np.ndarray | None = None) -> list[np.ndarray]:
    """Segments split into `shards` lists of about equal windows (each segment whole, in `order`)."""
    counts = np.bincount(index.segment, minlength=len(index.segments))
    order = np.arange(len(index.segments)) if order is None else np.asarray(order)
    load = np.zeros(shards, np.int64)
    out: list[list[int]] = [[] for _ in range(shards)]
    # largest first onto the least loaded shard: segments, not frames, so a loop is cheap
    for s in sorted(order[counts[order] > 0], key=lambda s: -counts[s]):
        k = int(np.argmin(load))
        out[k].append(int(s))
        load[k] += counts[s]
    rank = {int(s): i for i, s in enumerate(order)}  # each shard keeps the asked order
    return [np.array(sorted(part, key=rank.__getitem__), np.int64) for part in out]


# --- audio ranges -------------------------------------------------------------------------------------
class _TakeAudio:
    """One take's samples from the lake at the index's snapshot, read once and sliced by range."""

    def __init__(self, samples: np.ndarray):
        self.samples = samples

    def read(self, start: int, n: int) -> np.ndarray:
        piece = self.samples[start: start + n]
        return np.concatenate([piece, np.zeros(n - len(piece), np.float32)]) if len(piece) < n else piece


# --- reading ------------------------------------------------------------------------------------------
def _values(spec: TableField, table: pa.Table | pa.RecordBatch) -> np.ndarray:
    """One table field's column(s) as (rows, *shape) of its dtype."""
    parts = []
    for name in spec.columns:
        col = table.column(name)
        arr = col.combine_chunks() if isinstance(col, pa.ChunkedArray) else col
        if pa.types.is_list(arr.type) or pa.types.is_fixed_size_list(arr.type):
            flat = arr.flatten().to_numpy(zero_copy_only=False)
            width = int(np.prod(spec.shape[1:] if len(spec.columns) > 1 else spec.shape))
            if len(flat) != len(arr) * width:
                raise ValueError(f"{spec.table}.{name}: rows are not all {width} values long (nulls?)")
            parts.append(flat.reshape(len(arr), width))
        else:
            parts.append(arr.to_numpy(zero_copy_only=False))
    out = np.stack(parts, axis=1) if len(parts) > 1 else parts[0]
    return np.array(out, spec.dtype).reshape((len(out), *spec.shape))  # a writable copy: tensors share it


def _word_ids(vocab: Vocabulary, starts: np.ndarray, ends: np.ndarray, ids: np.ndarray,
              frames: np.ndarray) -> np.ndarray:
    """The word spoken at each frame time frames / FPS (start <= t < end), or NONE; words sorted by start."""
    times = frames / FPS
    k = np.searchsorted(starts, times, side="right") - 1
    inside = (k >= 0) & (times < ends[np.maximum(k, 0)]) if len(starts) else np.zeros(times.shape, bool)
    return np.where(inside, ids[np.maximum(k, 0)] if len(ids) else 0, vocab.NONE).astype(np.int64)


class WindowReader:
    """Reads windows of an index; opens its own read-only connection per process and thread, when first used."""

    def __init__(self, index: WindowIndex, con: duckdb.DuckDBPyConnection | None = None,
                 threads: int | None = None):
        self.index = index
        self.threads = threads  # DuckDB threads of connections opened from now on (1 in each DataLoader worker)
        self._cons: dict[tuple[int, int], duckdb.DuckDBPyConnection] = {}
        self._audio: dict[tuple[int, int], _TakeAudio] = {}
        if con is not None:
            self._cons[self._owner()] = con

    @staticmethod
    def _owner() -> tuple[int, int]:
        return os.getpid(), threading.get_ident()

    def __getstate__(self) -> dict:
        # connections and open files stay in the process that opened them
        return {**self.__dict__, "_cons": {}, "_audio": {}}

    @property
    def con(self) -> duckdb.DuckDBPyConnection:
        """This process's and thread's connection (a worker opens its own: its parent's stays unused)."""
        key = self._owner()
        con = self._cons.get(key)
        if con is None:
            con = self._cons[key] = open_reader(self.index.location, self.threads)
        return con

    def close(self) -> None:
        """Close what this process opened."""
        pid = os.getpid()
        for key in [k for k in self._cons if k[0] == pid]:
            self._cons.pop(key).close()
        for key in [k for k in self._audio if k[0] == pid]:
            del self._audio[key]

    def _audio_file(self, take: int) -> _TakeAudio:
        """The whole take's samples, kept for this process until it reads another take (streams go take by take)."""
        pid = os.getpid()
        key = (pid, take)
        if key not in self._audio:
            for other in [k for k in self._audio if k[0] == pid]:
                del self._audio[other]
            take_id = self.index.takes[take].take_id
            self._audio[key] = _TakeAudio(take_samples(self.con, [take_id], self.index.snapshot,
                                                       f"{self.index.root} snapshot {self.index.snapshot}")[take_id])
        return self._audio[key]

    # --- any windows ----------------------------------------------------------------------------------
    def read(self, ids) -> dict[str, np.ndarray]:
        """Every field of windows `ids`, stacked: (len(ids), ...) per field, plus window, take_index, start_frame."""
        ix = self.index
        ids = np.asarray(ids, np.int64).reshape(-1)
        if not len(ids):
            raise ValueError("read needs at least one window id")
        if ids.min() < 0 or ids.max() >= len(ix):
            raise IndexError(f"window {int(ids.min() if ids.min() < 0 else ids.max())} is outside 0..{len(ix) - 1}")
        takes, starts = ix.take[ids], ix.start[ids]
        out: dict[str, np.ndarray] = {}
        batch = _rows_sql({"slot": ("BIGINT", list(range(len(ids)))),
                           "take_id": ("VARCHAR", [ix.takes[t].take_id for t in takes]),
                           "commit_id": ("VARCHAR", [ix.takes[t].commit_id for t in takes]),
                           "f0": ("BIGINT", starts.tolist()), "f1": ("BIGINT", (starts + ix.window).tolist())})
        for name in ix.fields:
            if name in TABLE_FIELDS:
                out[name] = self._read_table(name, takes, starts, batch)
            elif name == "words":
                out[name] = self._read_words(takes, starts, batch)
        if "audio" in ix.fields:
            n = ix.audio_samples
            out["audio"] = range_samples(self.con, [ix.takes[t].take_id for t in takes],
                                         (starts * SAMPLE_RATE) // FPS, n, ix.snapshot,
                                         f"{ix.root} snapshot {ix.snapshot}")
        out.update(window=ids, take_index=takes, start_frame=starts)
        return {name: out[name] for name in (*ix.fields, "window", "take_index", "start_frame")}

    def _read_table(self, name: str, takes: np.ndarray, starts: np.ndarray, batch: str) -> np.ndarray:
        ix, spec = self.index, self.index.spec(name)
        per = ix.window // spec.unit
        cols = ", ".join(f'x."{c}"' for c in spec.columns)
        pos = f'x."{spec.position}"'
        names = sorted({ix.takes[t].take_id for t in takes})
        sql = (f"SELECT w.slot, {cols} FROM {table_ref(spec.table, ix.snapshot, 'x')} JOIN {batch} w "
               f"ON x.take_id = w.take_id AND {pos} >= w.f0 // {spec.unit} AND {pos} < w.f1 // {spec.unit}")
        params: list = []
        if spec.group:
            sql += " AND x.take_commit_id = w.commit_id"
        # the literal filters are pushed into the scan: files and row groups of other takes are skipped
        sql += (f" WHERE x.take_id IN ({sql_list(names)}) AND {pos} >= {int(starts.min()) // spec.unit} "
                f"AND {pos} < {(int(starts.max()) + ix.window) // spec.unit}")
        if spec.group:
            sql += " AND x.encoder_id = ?"
            params.append(ix.encoders[name])
        rows = self.con.execute(sql + f" ORDER BY w.slot, {pos}", params).to_arrow_table()
        if rows.num_rows != len(takes) * per:
            got = np.bincount(rows.column("slot").to_numpy(), minlength=len(takes))
            bad = int(np.flatnonzero(got != per)[0])
            who = f" of encoder {ix.encoders[name]}" if spec.group else ""
            raise ValueError(f"{spec.table}{who} has {got[bad]} of the {per} rows of the window at frame "
                             f"{int(starts[bad])} of take {ix.takes[takes[bad]].take_id} (snapshot {ix.snapshot})"
                             + (": run `gesturedb encode`" if spec.group else ""))
        return _values(spec, rows).reshape((len(takes), per, *spec.shape))

    def _word_frames(self) -> np.ndarray:
        """Frame offsets, inside a window, of the times words are looked up at: each frame, or each code's middle."""
        if self.index.words_per == "frame":
            return np.arange(self.index.window)
        return np.arange(0, self.index.window, FRAMES_PER_CODE) + FRAMES_PER_CODE // 2

    def _read_words(self, takes: np.ndarray, starts: np.ndarray, batch: str) -> np.ndarray:
        ix = self.index
        frames = starts[:, None] + self._word_frames()[None, :]
        window_take = np.array([ix.takes[t].take_id for t in takes], dtype=object)
        names = sorted(set(window_take))
        t = self.con.execute(
            f"SELECT DISTINCT x.take_id, x.start_s, x.end_s, x.word FROM {table_ref('words', ix.snapshot, 'x')} "
            f"JOIN {batch} w ON x.take_id = w.take_id AND x.end_s > w.f0 / {FPS} AND x.start_s < w.f1 / {FPS} "
            f"WHERE x.take_id IN ({sql_list(names)}) ORDER BY x.take_id, x.start_s").fetchnumpy()
        ids = ix.vocabulary.ids(t["word"])
        row_take = np.asarray(t["take_id"], dtype=object)
        out = np.zeros(frames.shape, np.int64)
        for name in names:  # one pass per take in the batch, each vectorised over its windows' frames
            rows = row_take == name
            mine = window_take == name
            out[mine] = _word_ids(ix.vocabulary, np.asarray(t["start_s"])[rows], np.asarray(t["end_s"])[rows],
                                  ids[rows], frames[mine])
        return out

    # --- one take range, in order -----------------------------------------------------------------------
    def stream(self, segment: int) -> Iterator[dict[str, np.ndarray]]:
        """The windows of one segment in frame order, each field streamed from its table in record batches."""
        ix = self.index
        wins = ix.segment_windows(segment)
        if not len(wins):
            return
        take = int(ix.take[wins[0]])
        info = ix.takes[take]
        g0, g1 = int(ix.start[wins[0]]), int(ix.start[wins[-1]]) + ix.window
        cursors, streams = [], {}
        try:
            for name in ix.fields:
                if name in TABLE_FIELDS:
                    cur = self.con.cursor()
                    cursors.append(cur)
                    spec = ix.spec(name)
                    streams[name] = _RowStream(spec, self._table_reader(cur, spec, info, g0, g1),
                                               g0 // spec.unit, info.take_id)
            words = self._segment_words(take, g0, g1) if "words" in ix.fields else None
            audio = self._audio_file(take) if "audio" in ix.fields else None
            word_step = 1 if ix.words_per == "frame" else FRAMES_PER_CODE
            for i in wins:  # windows, not frames: each one slices arrays
                s = int(ix.start[i])
                item: dict[str, np.ndarray] = {}
                for name in ix.fields:
                    if name in streams:
                        unit = TABLE_FIELDS[name].unit
                        item[name] = streams[name].take(s // unit, (s + ix.window) // unit)
                    elif name == "words":
                        lo = (s - g0) // word_step
                        item[name] = words[lo: lo + ix.window // word_step]
                    else:
                        item[name] = audio.read(frame_to_sample(s), ix.audio_samples)
                item.update(window=np.int64(i), take_index=np.int64(take), start_frame=np.int64(s))
                yield item
        finally:
            for cur in cursors:
                cur.close()

    def _table_reader(self, cur, spec: TableField, info: TakeInfo, g0: int, g1: int) -> pa.RecordBatchReader:
        ix = self.index
        cols = ", ".join(f'"{c}"' for c in spec.columns)
        pos = f'"{spec.position}"'
        sql = (f"SELECT {pos}, {cols} FROM {table_ref(spec.table, ix.snapshot)} WHERE take_id = ? "
               f"AND {pos} >= ? AND {pos} < ?")
        params: list = [info.take_id, g0 // spec.unit, g1 // spec.unit]
        if spec.group:
            sql += " AND encoder_id = ? AND take_commit_id = ?"
            params += [ix.encoders[spec.name], info.commit_id]
        return cur.execute(sql + f" ORDER BY {pos}", params).to_arrow_reader(STREAM_BATCH_ROWS)

    def _segment_words(self, take: int, g0: int, g1: int) -> np.ndarray:
        ix = self.index
        t = self.con.execute(f"SELECT start_s, end_s, word FROM {table_ref('words', ix.snapshot)} WHERE take_id = ? "
                             "AND end_s > ? AND start_s < ? ORDER BY start_s",
                             [ix.takes[take].take_id, g0 / FPS, g1 / FPS]).fetchnumpy()
        step = 1 if ix.words_per == "frame" else FRAMES_PER_CODE
        frames = np.arange(g0, g1, step) + (0 if step == 1 else FRAMES_PER_CODE // 2)
        return _word_ids(ix.vocabulary, np.asarray(t["start_s"]), np.asarray(t["end_s"]),
                         ix.vocabulary.ids(t["word"]), frames)


class _RowStream:
    """Consecutive rows of one table field from a record batch reader, kept from the oldest row still wanted."""

    def __init__(self, spec: TableField, reader: pa.RecordBatchReader, first: int, take_id: str):
        self.spec, self.reader, self.take_id = spec, reader, take_id
        self.first = first  # position of buf[0]
        self.buf = np.zeros((0, *spec.shape), spec.dtype)

    def take(self, a: int, b: int) -> np.ndarray:
        """Rows at positions [a, b); a never goes back."""
        if a > self.first:
            self.buf, self.first = self.buf[a - self.first:], a
        while self.first + len(self.buf) < b:
            try:
                batch = self.reader.read_next_batch()
            except StopIteration:
                raise ValueError(f"{self.spec.table} ends at row {self.first + len(self.buf)} of take "
                                 f"{self.take_id}; the window needs rows to {b}: run `gesturedb encode`") from None
            pos = batch.column(0).to_numpy()
            expect = self.first + len(self.buf)
            if len(pos) and (pos[0] != expect or pos[-1] != expect + len(pos) - 1):
                raise ValueError(f"{self.spec.table} of take {self.take_id} misses rows after {expect}: "
                                 "run `gesturedb encode`")
            self.buf = np.concatenate([self.buf, _values(self.spec, batch)])
        return self.buf[a - self.first: b - self.first]
