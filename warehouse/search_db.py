"""The search layer's queries: load a matching database from the warehouse into arrays through DuckDB."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.search import MatchingDatabase
from warehouse.catalog import connect
from warehouse.models import EncoderRecord, find_encoder
from warehouse.store import Warehouse

CODES, UNITS, FRAMES = 30, 398, 240  # per 4 s window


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
    text = None
    if use_text:
        try:
            text = find_encoder(wh, "text", ids.get("text"))
        except ValueError:
            if ids.get("text"):
                raise
    return DatabaseEncoders(find_encoder(wh, "gesture", ids.get("gesture")), find_encoder(wh, "phase", ids.get("phase")),
                            find_encoder(wh, "audio", ids.get("audio")), text)


_WINDOWS_SQL = """
    CREATE OR REPLACE TEMP TABLE db_windows AS
    SELECT t.take_id, t.speaker_id, t.emotion, CAST(r.k AS INTEGER) AS win
    FROM takes t, range(CAST(t.n_frames // 240 AS BIGINT)) AS r(k)
    WHERE list_contains($speakers, t.speaker_id)
      AND EXISTS (SELECT 1 FROM splits s WHERE s.take_id = t.take_id AND s.split = $split
                  AND s.start_s <= r.k * 4.0 + 1e-6 AND (r.k + 1) * 4.0 <= s.end_s + 1e-6)
"""


def load_matching_database(wh: Warehouse, speakers: list[int], split: str = "train",
                           encoders: DatabaseEncoders | None = None) -> LoadedDatabase:
    """Every complete non-overlapping 240-frame window of the chosen speakers' split, as search arrays."""
    enc = encoders or choose_encoders(wh)
    ids = enc.ids()
    con = connect(wh)
    try:
        con.execute("SET threads = 2")
        con.execute(_WINDOWS_SQL, {"speakers": [int(s) for s in speakers], "split": split})
        windows = con.sql("SELECT take_id, win, emotion FROM db_windows ORDER BY take_id, win").fetchnumpy()
        n = len(windows["take_id"])
        if n == 0:
            raise ValueError(f"no complete 4 s windows for speakers {speakers} in split {split!r} of {wh.root}")
        join = "JOIN db_windows w ON w.take_id = x.take_id AND w.win = {key} WHERE x.encoder_id = $e"
        codes = _block(con, f"SELECT x.code FROM gesture_codes x {join.format(key='x.code_index // 30')} "
                            "ORDER BY x.take_id, x.code_index", ids["gesture"], n * CODES, "gesture_codes", enc.gesture)
        units = _block(con, 'SELECT x.g0, x.g1 FROM audio_units x ' + join.format(key='x."window"') +
                       ' ORDER BY x.take_id, x."window", x.step', ids["audio"], n * UNITS, "audio_units", enc.audio)
        phase = _block(con, f"SELECT x.phase, x.amplitude FROM phase x {join.format(key='x.frame // 240')} "
                            "ORDER BY x.take_id, x.frame", ids["phase"], n * FRAMES, "phase", enc.phase)
        if enc.text is not None:
            text = _block(con, f"SELECT x.embedding FROM text_context x {join.format(key='x.code_index // 30')} "
                               "ORDER BY x.take_id, x.code_index", ids["text"], n * CODES, "text_context", enc.text)
            text = _fixed(text.column("embedding")).reshape(n, CODES, -1)
        else:
            text = np.zeros((n, CODES, 384), np.float32)
        sig = con.sql("SELECT signature FROM code_signatures WHERE encoder_id = $e ORDER BY code",
                      params={"e": ids["gesture"]}).to_arrow_table()
        freq = con.sql("SELECT code, count(*) AS n FROM gesture_codes WHERE encoder_id = $e "
                       "AND list_contains($speakers, speaker_id) GROUP BY code",
                       params={"e": ids["gesture"], "speakers": [int(s) for s in speakers]}).fetchnumpy()
    finally:
        con.close()
    n_codes = int(enc.gesture.n_codes)
    frequency = np.zeros(n_codes, np.float64)
    frequency[np.asarray(freq["code"], int)] = np.asarray(freq["n"], np.float64)
    frequency /= max(frequency.sum(), 1.0)
    phase16 = np.concatenate([_fixed(phase.column("phase")), _fixed(phase.column("amplitude"))], axis=1)
    db = MatchingDatabase(
        codes=codes.column("code").to_numpy().astype(np.int16).reshape(n, CODES),
        audio_units=np.stack([units.column("g0").to_numpy(), units.column("g1").to_numpy()], -1)
        .astype(np.int16).reshape(n, UNITS, 2),
        text=text, phase=phase16.reshape(n, FRAMES, 16).astype(np.float32),
        take_ids=np.asarray(windows["take_id"], dtype=object),
        start_s=np.asarray(windows["win"], np.float64) * 4.0,
        signatures=_fixed(sig.column("signature")).reshape(n_codes, -1), code_frequency=frequency)
    return LoadedDatabase(db, enc, sorted(int(s) for s in speakers), split, np.asarray(windows["take_id"], object),
                          np.asarray(windows["win"], np.int64), np.asarray(windows["emotion"], object))


def _block(con, sql: str, encoder_id: str, expected: int, table: str, record: EncoderRecord):
    t = con.sql(sql, params={"e": encoder_id}).to_arrow_table()
    if t.num_rows != expected:
        raise ValueError(f"{table}: encoder {encoder_id} ({record.kind}) covers {t.num_rows} of the {expected} "
                         f"rows the database windows need: run `gesturedb encode` for these takes")
    return t


def _fixed(column) -> np.ndarray:
    arr = column.combine_chunks()
    flat = np.array(arr.flatten().to_numpy(), np.float32)  # fixed-size or plain lists of equal length
    return flat.reshape(len(arr), -1) if len(arr) else flat.reshape(0, 0)
