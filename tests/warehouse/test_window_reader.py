"""warehouse/window_reader.py: window reads checked against plain DuckDB queries of the same rows and
soundfile's read of the source WAV; a stream gives what a read gives."""
from __future__ import annotations

import numpy as np
import soundfile as sf

from pipeline.contract import (
    CODES_PER_WINDOW,
    FPS,
    FRAMES_PER_CODE,
    FRAMES_PER_WINDOW,
    PHASE_CHANNELS,
    POSE_DIM,
    SAMPLE_RATE,
    TEXT_DIM,
    WINDOW_SAMPLES,
)
from tests.warehouse.conftest import ALL
from warehouse.search_db import choose_encoders
from warehouse.window_fields import PHASE_PARAMS
from warehouse.window_index import build_index
from warehouse.window_reader import WindowReader


def test_poses_equal_the_rows_of_a_plain_query(lake):
    _, con, index, reader = lake
    ids = np.array([0, 4, 7, 12])
    got = reader.read(ids)["poses"]
    assert got.shape == (4, FRAMES_PER_WINDOW, POSE_DIM) and got.dtype == np.float32
    for row, i in zip(got, ids):
        take, f0 = index.takes[index.take[i]].take_id, int(index.start[i])
        rows = con.execute("SELECT rotmat FROM poses WHERE take_id = ? AND frame >= ? AND frame < ? ORDER BY frame",
                           [take, f0, f0 + FRAMES_PER_WINDOW]).fetchall()
        np.testing.assert_array_equal(row, np.array([r[0] for r in rows], np.float32))


def test_derived_fields_equal_their_rows_of_the_default_encoders(lake):
    wh, con, index, reader = lake
    chosen = choose_encoders(wh)
    assert index.encoders == {"codes": chosen.gesture.encoder_id, "phase": chosen.phase.encoder_id,
                              "text": chosen.text.encoder_id}
    i = 6
    take, f0 = index.takes[index.take[i]].take_id, int(index.start[i])
    got = reader.read([i])
    j0 = f0 // FRAMES_PER_CODE
    codes = con.execute("SELECT code FROM gesture_codes WHERE take_id = ? AND encoder_id = ? AND code_index >= ? "
                        "AND code_index < ? ORDER BY code_index",
                        [take, index.encoders["codes"], j0, j0 + CODES_PER_WINDOW]).fetchall()
    assert got["codes"].dtype == np.int64
    assert got["codes"][0].tolist() == [c[0] for c in codes]
    text = con.execute("SELECT embedding FROM text_context WHERE take_id = ? AND encoder_id = ? AND code_index >= ? "
                       "AND code_index < ? ORDER BY code_index",
                       [take, index.encoders["text"], j0, j0 + CODES_PER_WINDOW]).fetchall()
    assert got["text"].shape == (1, CODES_PER_WINDOW, TEXT_DIM)
    np.testing.assert_array_equal(got["text"][0], np.array([r[0] for r in text], np.float32))
    columns = ", ".join(f'"{p}"' for p in PHASE_PARAMS)
    phase = con.execute(f"SELECT {columns} FROM phase "
                        "WHERE take_id = ? AND encoder_id = ? AND frame >= ? AND frame < ? ORDER BY frame",
                        [take, index.encoders["phase"], f0, f0 + FRAMES_PER_WINDOW]).fetchall()
    assert got["phase"].shape == (1, FRAMES_PER_WINDOW, len(PHASE_PARAMS), PHASE_CHANNELS)
    np.testing.assert_array_equal(got["phase"][0], np.array(phase, np.float32))


def test_audio_is_the_source_wav_sample_range(lake):
    _, con, index, reader = lake
    got = reader.read([1, 12])["audio"]
    assert got.shape == (2, WINDOW_SAMPLES) and got.dtype == np.float32
    for row, i in zip(got, [1, 12]):
        path = con.execute("SELECT source_path FROM audio WHERE take_id = ?",
                           [index.takes[index.take[i]].take_id]).fetchone()[0]
        start = int(index.start[i]) * SAMPLE_RATE // FPS
        expect, rate = sf.read(path, start=start, stop=start + WINDOW_SAMPLES, dtype="float32")
        assert rate == SAMPLE_RATE
        np.testing.assert_array_equal(row, expect)


def test_words_are_vocabulary_ids_of_the_word_at_each_frame(lake):
    wh, con, index, reader = lake
    rows = con.execute("SELECT take_id, start_s, end_s, word FROM words").fetchall()
    train = {t.take_id for t in index.takes}
    assert index.vocabulary.words == tuple(sorted({w for t, _, _, w in rows if t in train}))
    assert index.vocabulary.ids(["zzz-not-a-word", index.vocabulary.words[0]]).tolist() == [1, 2]
    i = 3
    take, f0 = index.takes[index.take[i]].take_id, int(index.start[i])
    expect = []
    for f in range(f0, f0 + FRAMES_PER_WINDOW):  # the slow, obvious rule: the interval holding f / 60 s
        hit = [w for t, a, b, w in rows if t == take and a <= f / FPS < b]
        expect.append(index.vocabulary.words.index(hit[0]) + 2 if hit else 0)
    got = reader.read([i])["words"][0]
    assert got.tolist() == expect and len(set(expect)) > 3
    per_code = WindowReader(build_index(wh, "train", fields=("words",), words_per="code", con=con), con)
    middles = np.arange(0, FRAMES_PER_WINDOW, FRAMES_PER_CODE) + FRAMES_PER_CODE // 2
    assert per_code.read([i])["words"][0].tolist() == [expect[m] for m in middles]


def test_stream_gives_what_read_gives(lake):
    _, _, index, reader = lake
    for segment in range(len(index.segments)):
        ids = index.segment_windows(segment)
        streamed = list(reader.stream(segment))
        batch = reader.read(ids)
        assert [int(item["window"]) for item in streamed] == ids.tolist()
        for name in ALL:
            np.testing.assert_array_equal(np.stack([item[name] for item in streamed]), batch[name], err_msg=name)
