"""The search-database cache: equal to a fresh load array by array, keyed by what it reads, safe to lose."""
from __future__ import annotations

import os
import shutil
from datetime import datetime, timezone

import numpy as np
import pyarrow as pa
import pytest

from pipeline.search.data import MatchingDatabase
from schemas import table_spec
from warehouse.synthetic_lake import ENCODER_IDS, build_warehouse
from warehouse import search_cache, search_db
from warehouse.catalog import query
from warehouse.rows import error_table
from warehouse.store import Warehouse

# a synthetic lake of two speakers built, copied and re-encoded: seconds per test, the slow tier
pytestmark = pytest.mark.slow

DB_ARRAYS = ("codes", "audio_units", "text", "phase", "take_ids", "start_s", "signatures", "code_frequency")
LOADED_ARRAYS = ("window_take", "window_index", "window_emotion")


@pytest.fixture(scope="module")
def base_lake(tmp_path_factory):
    """One small synthetic lake (2 speakers of 30 train windows) for the tests that do not change it."""
    root = tmp_path_factory.mktemp("search_cache") / "wh"
    build_warehouse(root, speakers=2, windows=30)
    return Warehouse(root)


@pytest.fixture(scope="module")
def fresh(base_lake):
    """Speaker 1's train database straight from the lake."""
    return search_db.load_matching_database(base_lake, [1], "train", cache=False)


@pytest.fixture()
def lake(base_lake):
    """The lake with no cache yet."""
    shutil.rmtree(base_lake.root / "cache", ignore_errors=True)
    return base_lake


@pytest.fixture()
def own_lake(base_lake, tmp_path):
    """A copy of the lake that a test may commit to."""
    root = tmp_path / "wh"
    shutil.copytree(base_lake.root, root, ignore=shutil.ignore_patterns("cache"))
    return Warehouse(root)


def _same(a, b) -> None:
    for name in DB_ARRAYS:
        x, y = getattr(a.db, name), getattr(b.db, name)
        assert x.dtype == y.dtype and x.shape == y.shape and np.array_equal(x, y), name
    for name in LOADED_ARRAYS:
        assert np.array_equal(np.asarray(getattr(a, name)), np.asarray(getattr(b, name))), name
    assert a.speakers == b.speakers and a.split == b.split and a.encoders.ids() == b.encoders.ids()


def _files(wh):
    return sorted((wh.root / "cache" / "search_db").glob("*.sdb"))


def _no_lake_reads(monkeypatch):
    """Make any load through DuckDB fail: what loads now must come from the cache file."""
    def refuse(*args, **kwargs):
        raise AssertionError("read the lake instead of the cache")
    monkeypatch.setattr(search_db, "_load", refuse)
    monkeypatch.setattr(search_db, "choose_encoders", refuse)


def test_cached_database_equals_the_fresh_load_and_the_lake_rows(lake, fresh, monkeypatch):
    assert _files(lake) == []  # cache=False writes nothing
    # speaker 1: two one-minute takes of 15 windows, plus the 2 train windows (0-8 s) of the take cut in halves
    assert fresh.db.n_windows == 32
    assert fresh.window_take.tolist() == ["1_s1_0_1_1"] * 15 + ["1_s1_0_2_2"] * 15 + ["1_s1_0_3_3"] * 2
    assert fresh.window_index.tolist() == list(range(15)) * 2 + [0, 1]
    rows = query(lake, f"SELECT code FROM gesture_codes WHERE take_id = '1_s1_0_3_3' AND encoder_id = "
                       f"'{ENCODER_IDS['gesture'][1]}' AND code_index < 60 ORDER BY code_index")
    assert fresh.db.codes[30:].ravel().tolist() == rows.column("code").to_pylist()

    first = search_db.load_matching_database(lake, [1], "train")  # a miss: loads, then writes the file
    assert len(_files(lake)) == 1
    _same(first, fresh)
    _no_lake_reads(monkeypatch)
    cached = search_db.load_matching_database(lake, [1], "train")
    _same(cached, fresh)
    assert cached.encoders == fresh.encoders  # the records themselves come back from the file
    # the text stays exactly as normalised once: unit rows, not normalised a second time
    assert np.allclose(np.linalg.norm(cached.db.text, axis=-1), 1.0, atol=1e-5)


def test_other_requests_get_their_own_files(lake, monkeypatch):
    both = search_db.load_matching_database(lake, [2, 1], "train")
    test = search_db.load_matching_database(lake, [1], "test")
    assert len(_files(lake)) == 2
    # speaker 1's test split: windows 2 and 3 of the take cut at 8 s, and the 3 windows of its test take
    assert (both.db.n_windows, test.db.n_windows) == (64, 2 + 3)
    assert test.window_take.tolist() == ["1_s1_0_3_3"] * 2 + ["1_s1_0_4_4"] * 3
    assert test.window_index.tolist() == [2, 3, 0, 1, 2] and both.speakers == [1, 2]
    _no_lake_reads(monkeypatch)
    _same(search_db.load_matching_database(lake, [1, 2], "train"), both)
    _same(search_db.load_matching_database(lake, [1], "test"), test)


def test_unrelated_snapshot_keeps_the_key_a_reencode_changes_it(own_lake, monkeypatch):
    lake = own_lake
    con = search_db.reader(lake)
    key = search_cache.make_key(con, [1], "train", "newest")
    before = search_db.load_matching_database(lake, [1], "train")
    # a snapshot that touches none of the tables read (an ingest error recorded) keeps the key and the file
    lake.record_errors(1, "1_s1_0_9_9", error_table([{
        "take_id": "1_s1_0_9_9", "file": "x.bvh", "stage": "bvh", "error_class": "ValueError", "message": "m",
        "severity": "error", "attempt_commit_id": "c", "pipeline_version": "p", "at": datetime.now(timezone.utc)}]))
    assert search_cache.make_key(con, [1], "train", "newest") == key
    with monkeypatch.context() as m:
        _no_lake_reads(m)
        _same(search_db.load_matching_database(lake, [1], "train"), before)

    # re-encoding one take with other codes: a new snapshot of gesture_codes, so a new key and new contents
    take, gid = "1_s1_0_2_2", ENCODER_IDS["gesture"][1]
    old = query(lake, f"SELECT * EXCLUDE (speaker_id) FROM gesture_codes WHERE take_id = '{take}' "
                      f"AND encoder_id = '{gid}' ORDER BY code_index")
    new_codes = (np.asarray(old.column("code").to_numpy()) + 7) % 512
    rows = old.set_column(old.schema.get_field_index("code"), "code", pa.array(new_codes.astype(np.int16)))
    lake.commit_derived(1, take, gid, {"gesture_codes": rows.cast(table_spec("gesture_codes").schema)})
    new_key = search_cache.make_key(con, [1], "train", "newest")
    assert new_key.snapshot > key.snapshot and new_key.file_name != key.file_name
    after = search_db.load_matching_database(lake, [1], "train")
    assert np.array_equal(after.db.codes[15:30].ravel(), new_codes[:450])  # take 2's 15 windows: its codes 0..449
    assert np.array_equal(after.db.codes[:15], before.db.codes[:15])
    assert np.array_equal(after.db.text, before.db.text)
    assert [p.name for p in _files(lake)] == [new_key.file_name]  # the old snapshot's file is gone


def test_deleting_the_cache_rebuilds_it_and_a_damaged_file_is_ignored_and_rewritten(lake, fresh):
    search_db.load_matching_database(lake, [1], "train")
    shutil.rmtree(lake.root / "cache")
    _same(search_db.load_matching_database(lake, [1], "train"), fresh)
    (path,) = _files(lake)
    good = path.read_bytes()
    other = search_db.load_matching_database(lake, [2], "train")  # a whole, valid file of another key
    assert other.db.n_windows == 32
    damaged = {
        "truncated": good[: len(good) // 2],  # what a writer killed halfway would leave under a final name
        "flipped_byte": good[:-1000] + bytes([good[-1000] ^ 0xFF]) + good[-999:],
        "garbage": b"not a cache file at all" * 10,
        "empty": b"",
        "other_key": next(p for p in _files(lake) if p != path).read_bytes(),
    }
    key = search_cache.make_key(search_db.reader(lake), [1], "train", "newest")
    for name, data in damaged.items():
        path.write_bytes(data)
        assert search_cache.read_entry(path.parent, key) is None, name
        _same(search_db.load_matching_database(lake, [1], "train"), fresh)
        assert path.read_bytes() == good, name  # rewritten whole: the same bytes as the first time


def test_no_temporary_files_are_left_and_stored_arrays_are_checked(lake, fresh):
    folder = lake.root / "cache" / "search_db"
    folder.mkdir(parents=True)
    key = search_cache.make_key(search_db.reader(lake), [1], "train", "newest")
    killed, busy = folder / f".{key.file_name}.x1.tmp", folder / f".{key.file_name}.x2.tmp"
    killed.write_bytes(b"half")
    busy.write_bytes(b"half")
    os.utime(killed, (1e9, 1e9))  # left by a writer killed long ago; `busy` is another writer's, just begun
    search_db.load_matching_database(lake, [1], "train")
    assert sorted(p.name for p in folder.iterdir()) == sorted([key.file_name, busy.name])
    busy.unlink()
    db = fresh.db
    arrays = {name: getattr(db, name) for name in DB_ARRAYS}
    with pytest.raises(ValueError, match="codes: stored arrays must be"):
        MatchingDatabase.from_stored(**{**arrays, "codes": db.codes.astype(np.int32)})
    with pytest.raises(ValueError, match="codes must lie in"):
        MatchingDatabase.from_stored(**{**arrays, "codes": np.full_like(db.codes, 600)})
