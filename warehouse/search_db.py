"""The search layer's queries: load a matching database from the warehouse into arrays through DuckDB."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.contract import (
    AUDIO_GROUPS,
    CODES_PER_WINDOW,
    FRAMES_PER_WINDOW,
    STEPS_PER_WINDOW,
    TEXT_DIM,
    WINDOW_SECONDS,
)
from pipeline.search.qpgesture import PHASE_VALUES, MatchingDatabase
from warehouse.catalog import reader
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


_WINDOWS_SQL = """
    CREATE OR REPLACE TEMP TABLE db_windows AS
    SELECT t.take_id, t.speaker_id, t.emotion, CAST(r.k AS INTEGER) AS win
    FROM takes t, range(CAST(t.n_frames // {FRAMES_PER_WINDOW} AS BIGINT)) AS r(k)
    WHERE list_contains($speakers, t.speaker_id)
      AND EXISTS (SELECT 1 FROM splits s WHERE s.take_id = t.take_id AND s.split = $split
                  AND s.start_s <= r.k * {WINDOW_SECONDS} + 1e-6 AND (r.k + 1) * {WINDOW_SECONDS} <= s.end_s + 1e-6)
""".format(FRAMES_PER_WINDOW=FRAMES_PER_WINDOW, WINDOW_SECONDS=float(WINDOW_SECONDS))


class NoDatabaseWindows(ValueError):
    """The chosen speakers have no complete 4 s window in the split (a speaker of the held-out splits only)."""


def load_matching_database(wh: Warehouse, speakers: list[int], split: str = "train",
                           encoders: DatabaseEncoders | None = None) -> LoadedDatabase:
    """Every complete non-overlapping 240-frame window of the chosen speakers' split, as search arrays."""
    enc = encoders or choose_encoders(wh)
    ids = enc.ids()
    con = reader(wh)  # this thread's open read-only connection: no attach per load
    try:
        con.execute(_WINDOWS_SQL, {"speakers": [int(s) for s in speakers], "split": split})
        windows = con.sql("SELECT take_id, win, emotion FROM db_windows ORDER BY take_id, win").fetchnumpy()
        n = len(windows["take_id"])
        if n == 0:
            raise NoDatabaseWindows(f"no complete 4 s windows for speakers {speakers} in split {split!r} of {wh.root}")
        codes = _window_rows(con, "gesture_codes", "x.code", f"x.code_index // {CODES_PER_WINDOW}",
                             "x.code_index", enc.gesture, n * CODES_PER_WINDOW)
        units = _window_rows(con, "audio_units", "x.g0, x.g1", 'x."window"', 'x."window", x.step', enc.audio,
                             n * STEPS_PER_WINDOW)
        phase = _window_rows(con, "phase", "x.phase, x.amplitude", f"x.frame // {FRAMES_PER_WINDOW}", "x.frame",
                             enc.phase, n * FRAMES_PER_WINDOW)
        if enc.text is not None:
            text = _window_rows(con, "text_context", "x.embedding", f"x.code_index // {CODES_PER_WINDOW}",
                                "x.code_index", enc.text, n * CODES_PER_WINDOW)
            text = _fixed(text.column("embedding")).reshape(n, CODES_PER_WINDOW, -1)
        else:
            text = np.zeros((n, CODES_PER_WINDOW, TEXT_DIM), np.float32)
        sig = con.sql("SELECT signature FROM code_signatures WHERE encoder_id = $e ORDER BY code",
                      params={"e": ids["gesture"]}).to_arrow_table()
    finally:
        con.execute("DROP TABLE IF EXISTS db_windows")
    n_codes = int(enc.gesture.n_codes)
    code_array = codes.column("code").to_numpy().astype(np.int16).reshape(n, CODES_PER_WINDOW)
    # Rarity counts the codes of the database itself (its split's windows), as the released code counts the
    # training codes: the held-out takes of the speaker never weigh in.
    frequency = np.bincount(code_array.ravel(), minlength=n_codes).astype(np.float64) / code_array.size
    phase16 = np.concatenate([_fixed(phase.column("phase")), _fixed(phase.column("amplitude"))], axis=1)
    db = MatchingDatabase(
        codes=code_array,
        audio_units=np.stack([units.column("g0").to_numpy(), units.column("g1").to_numpy()], -1)
        .astype(np.int16).reshape(n, STEPS_PER_WINDOW, AUDIO_GROUPS),
        text=text, phase=phase16.reshape(n, FRAMES_PER_WINDOW, PHASE_VALUES).astype(np.float32),
        take_ids=np.asarray(windows["take_id"], dtype=object),
        start_s=np.asarray(windows["win"], np.float64) * WINDOW_SECONDS,
        signatures=_fixed(sig.column("signature")).reshape(n_codes, -1), code_frequency=frequency)
    return LoadedDatabase(db, enc, sorted(int(s) for s in speakers), split, np.asarray(windows["take_id"], object),
                          np.asarray(windows["win"], np.int64), np.asarray(windows["emotion"], object))


def _window_rows(con, table: str, columns: str, window_of: str, order: str, record: EncoderRecord, expected: int):
    """One encoder's rows of a derived table that fall in the database windows, in window order."""
    sql = (f"SELECT {columns} FROM {table} x JOIN db_windows w ON w.take_id = x.take_id AND w.win = {window_of} "
           f"WHERE x.encoder_id = $e ORDER BY x.take_id, {order}")
    t = con.sql(sql, params={"e": record.encoder_id}).to_arrow_table()
    if t.num_rows != expected:
        raise ValueError(f"{table}: encoder {record.encoder_id} ({record.kind}) covers {t.num_rows} of the {expected} "
                         f"rows the database windows need: run `gesturedb encode` for these takes")
    return t


def _fixed(column) -> np.ndarray:
    arr = column.combine_chunks()
    flat = np.array(arr.flatten().to_numpy(), np.float32)  # fixed-size or plain lists of equal length
    return flat.reshape(len(arr), -1) if len(arr) else flat.reshape(0, 0)
