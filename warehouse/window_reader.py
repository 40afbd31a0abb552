"""Read the fields of a window index's windows from the lake, at the index's snapshot.

  * `read(ids)`: any windows (one, or a batch), one DuckDB query per table with a take_id + frame range join
    against the batch, so a random-access dataset reads only the rows of the windows it asks for;
  * `stream(segment)`: the windows of one take range in order, each table streamed as Arrow record batches
    (`to_arrow_reader`), so memory stays at a few batches however long the take.

Fields and their shapes are `warehouse/window_fields.py`'s. Every read sees the snapshot the index was built
at (`AT (VERSION => n)`), on a read-only connection that each process and thread opens for itself: a
DataLoader worker never uses its parent's (start workers by forkserver or spawn: gesturedb.torch.loader), and
a concurrent ingest changes nothing a reader sees.
"""
from __future__ import annotations

import os
import threading
from collections.abc import Iterator

import duckdb
import numpy as np
import pyarrow as pa

from pipeline.contract import FPS, FRAMES_PER_CODE, SAMPLE_RATE, frame_to_sample
from pipeline.formats.pcm import sample_range
from warehouse.audio import range_samples, take_samples
from warehouse.lake import table_ref
from warehouse.location import sql_list
from warehouse.queries import TakeInfo, values_table
from warehouse.vocabulary import word_ids_at
from warehouse.window_fields import TABLE_FIELDS, TableField
from warehouse.window_index import WindowIndex, open_reader

STREAM_BATCH_ROWS = 8192  # Arrow rows per record batch a stream pulls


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


class WindowReader:
    """Reads windows of an index; opens its own read-only connection per process and thread, when first used."""

    def __init__(self, index: WindowIndex, con: duckdb.DuckDBPyConnection | None = None,
                 threads: int | None = None):
        self.index = index
        self.threads = threads  # DuckDB threads of connections opened from now on (1 in each DataLoader worker)
        self._cons: dict[tuple[int, int], duckdb.DuckDBPyConnection] = {}
        self._audio: dict[tuple[int, int], np.ndarray] = {}
        if con is not None:
            self._cons[self._owner()] = con

    @staticmethod
    def _owner() -> tuple[int, int]:
        return os.getpid(), threading.get_ident()

    def __getstate__(self) -> dict:
        # connections and cached samples stay in the process that opened them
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

    def _take_audio(self, take: int) -> np.ndarray:
        """The whole take's samples, kept for this process until it reads another take (streams go take by take)."""
        pid = os.getpid()
        key = (pid, take)
        if key not in self._audio:
            for other in [k for k in self._audio if k[0] == pid]:
                del self._audio[other]
            take_id = self.index.takes[take].take_id
            self._audio[key] = take_samples(self.con, [take_id], self.index.snapshot,
                                            f"{self.index.root} snapshot {self.index.snapshot}")[take_id]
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
        batch = values_table({"slot": ("BIGINT", list(range(len(ids)))),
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
            out[mine] = word_ids_at(ix.vocabulary, np.asarray(t["start_s"])[rows], np.asarray(t["end_s"])[rows],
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
            audio = self._take_audio(take) if "audio" in ix.fields else None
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
                        item[name] = sample_range(audio, frame_to_sample(s), ix.audio_samples)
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
        return word_ids_at(ix.vocabulary, np.asarray(t["start_s"]), np.asarray(t["end_s"]),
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
