"""Fixtures of the window tests: the encoded fixture warehouse, indexed with every field."""
from __future__ import annotations

import pytest

from warehouse.window_index import build_index, open_reader
from warehouse.window_reader import WindowReader

ALL = ("poses", "audio", "words", "text", "codes", "phase")


@pytest.fixture(scope="module")
def lake(encoded_warehouse):
    """The fixture warehouse, one read-only connection, and an index of its train split with every field."""
    _, wh, _, _ = encoded_warehouse
    con = open_reader(wh.location)
    index = build_index(wh, "train", fields=ALL, con=con)
    yield wh, con, index, WindowReader(index, con)
    con.close()
