"""One "no warehouse" error, the same from a command, a connection, the catalog and the window readers."""
from __future__ import annotations

import pytest

from warehouse.store import Warehouse


def test_each_missing_piece_is_named(tmp_path):
    with pytest.raises(FileNotFoundError) as gone:
        Warehouse(tmp_path / "nowhere").require()
    assert str(gone.value) == (f"no warehouse at {tmp_path / 'nowhere'}: the folder does not exist; run "
                               "`gesturedb ingest` or `gesturedb demo` with this --warehouse first")
    (tmp_path / "a_file").write_text("x")
    with pytest.raises(NotADirectoryError, match="is a file, not a warehouse folder"):
        Warehouse(tmp_path / "a_file").require()
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match=r"^no warehouse at .*empty \(no catalog\.sqlite\); run `gesturedb "):
        Warehouse(tmp_path / "empty").require()


def test_every_reader_says_it_the_same_way(tmp_path):
    from warehouse.catalog import connect
    from warehouse.window_index import build_index

    (tmp_path / "empty").mkdir()
    wh = Warehouse(tmp_path / "empty")
    with pytest.raises(FileNotFoundError) as direct:
        wh.require()
    for read in (wh.connection, lambda: connect(wh), lambda: build_index(wh)):
        with pytest.raises(FileNotFoundError) as got:
            read()
        assert str(got.value) == str(direct.value)
    assert not (tmp_path / "empty" / "catalog.sqlite").exists()  # asking wrote nothing
