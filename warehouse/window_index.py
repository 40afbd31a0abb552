"""Fixed-length windows over a split's takes, listed at one snapshot without loading its tables.

`build_index` lists every window of a split (its ranges in `splits`, some speakers, one snapshot): windows of
`window` frames at 60 fps, every `stride` frames, inside each take range, starting on the 8-frame code grid so
that codes and text contexts line up with the frames. The index pins its snapshot (`AT (VERSION => n)`) and
holds no connection, so it pickles to DataLoader workers; `warehouse/window_reader.py` reads its windows'
fields (`warehouse/window_fields.py`).
"""
from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

import duckdb
import numpy as np

from pipeline.contract import FPS, FRAMES_PER_CODE, FRAMES_PER_WINDOW, POSE_DIM, frame_to_sample
from warehouse.audio import not_stored
from warehouse.lake import check_snapshot, connect_lake, current_snapshot, table_ref
from warehouse.location import LakeLocation, sql_list
from warehouse.models import EncoderRecord, find_encoder
from warehouse.queries import TakeInfo, split_segments, values_table
from warehouse.store import Warehouse
from warehouse.vocabulary import Vocabulary
from warehouse.window_fields import TABLE_FIELDS, TableField, check_options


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
    wh.require()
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
    """The split's takes and their frame ranges as an (S, 3) array: take index, first frame, end frame."""
    ranges = split_segments(con, split, speakers, snap)
    if not ranges:
        _refuse_empty_split(con, wh, split, speakers, snap)
    takes = list(dict.fromkeys(take for take, _, _ in ranges))  # in take id order, as the ranges are
    order = {take.take_id: i for i, take in enumerate(takes)}
    segments = np.array([(order[take.take_id], f0, f1) for take, f0, f1 in ranges], np.int64).reshape(-1, 3)
    return takes, segments


def _refuse_empty_split(con, wh: Warehouse, split: str, speakers, snap: int) -> None:
    """Raise what a split without ranges lacks: the split itself, or takes of the speakers asked for."""
    known = [r[0] for r in con.execute(f"SELECT DISTINCT split FROM {table_ref('splits', snap)} ORDER BY 1").fetchall()]
    if split not in known:
        raise ValueError(f"no split {split!r} in {wh.root} at snapshot {snap}; it has {', '.join(known) or 'none'}")
    have = [r[0] for r in con.execute(f"SELECT DISTINCT t.speaker_id FROM {table_ref('splits', snap, 's')} JOIN "
                                      f"{table_ref('takes', snap, 't')} USING (take_id) WHERE s.split = ? ORDER BY 1",
                                      [split]).fetchall()]
    if set(have) & set(speakers or have):  # takes there are, but every range rounds to no frame
        raise ValueError(f"split {split!r} of {wh.root} (snapshot {snap}) has no range of a frame or more")
    whose = f"of speakers {list(speakers)}" if speakers else "committed"
    raise ValueError(f"split {split!r} of {wh.root} at snapshot {snap} has no takes {whose}; its speakers are "
                     f"{', '.join(map(str, have)) or 'none'}")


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
    takes = values_table({"take_id": ("VARCHAR", [t.take_id for t in index.takes]),
                          "commit_id": ("VARCHAR", [t.commit_id for t in index.takes]),
                          "need": ("BIGINT", need.tolist())})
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
    ranges = values_table({"take_id": ("VARCHAR", [index.takes[i].take_id for i in seg[:, 0]]),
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
