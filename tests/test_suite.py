"""The suite's own machinery (tests/conftest.py, tests/encoded_warehouse.py): what pytest-xdist workers share."""
from __future__ import annotations

import pickle

import pytest

from tests import encoded_warehouse
from tests.conftest import MODULE_SECONDS, ROOT


def test_the_modules_ordered_by_their_seconds_exist():
    # a renamed module would silently lose its place at the front of the workers' queue
    assert [m for m in MODULE_SECONDS if not (ROOT / m).is_file()] == []
    assert list(MODULE_SECONDS.values()) == sorted(MODULE_SECONDS.values(), reverse=True)


def test_another_workers_build_is_read_from_its_result_file(tmp_path):
    shared = encoded_warehouse.Shared(tmp_path)
    (tmp_path / encoded_warehouse.RESULT).write_bytes(pickle.dumps(({"gesture": "vq-1"}, "summary")))
    assert shared.result(timeout=1) == ({"gesture": "vq-1"}, "summary")


def test_a_failed_or_missing_build_is_an_error_naming_it(tmp_path):
    (tmp_path / "build.log").write_text("the end of its output\n")
    with pytest.raises(RuntimeError, match=r"no result after 0 s"):
        encoded_warehouse.Shared(tmp_path).result(timeout=0.3)
    (tmp_path / encoded_warehouse.FAILED).write_text("SystemExit: the server did not answer\n")
    with pytest.raises(RuntimeError, match=r"failed: SystemExit: the server did not answer\nthe end of its output"):
        encoded_warehouse.Shared(tmp_path).result(timeout=5)


def test_a_copy_leaves_out_the_sqlite_logs_and_caches_its_readers_come_and_go_with(tmp_path):
    src = tmp_path / "wh"
    (src / "data").mkdir(parents=True)
    (src / "cache" / "search_db").mkdir(parents=True)
    (src / "data" / "cache").mkdir()
    for name in ("catalog.sqlite", "catalog.sqlite-wal", "catalog.sqlite-shm", "lake.json", "data/a.parquet",
                 "cache/search_db/k.sdb", "data/cache/b.parquet"):
        (src / name).write_text(name)
    dest = encoded_warehouse.copy_lake(src, tmp_path / "copy")
    # only the lake's own cache/ is left out, not a folder of that name deeper down
    assert sorted(str(p.relative_to(dest)) for p in dest.rglob("*")) == [
        "catalog.sqlite", "data", "data/a.parquet", "data/cache", "data/cache/b.parquet", "lake.json"]
    assert (dest / "catalog.sqlite").read_text() == "catalog.sqlite"
