"""Per-take summaries (phase_stats, audio_unit_counts): the views built on them equal the same statistics
computed from every frame and step, and a warehouse without them gets them back."""
from __future__ import annotations

import pytest

from tests.encoded_warehouse import copy_lake
from warehouse.catalog import query
from warehouse.lake import Replace, commit
from warehouse.store import Warehouse

# The views' statistics, straight from the full tables (as the views computed them before the summaries).
PHASE_FROM_FRAMES = """
    SELECT speaker_id, encoder_id, ch AS channel, avg(amplitude[ch + 1]) AS mean_amplitude,
           avg(frequency[ch + 1]) AS mean_frequency_hz, avg("offset"[ch + 1]) AS mean_offset
    FROM phase, range(8) AS c(ch) GROUP BY ALL ORDER BY speaker_id, encoder_id, channel"""
UNITS_FROM_STEPS = """
    SELECT encoder_id, 0 AS "group", g0 AS unit, count(*) AS n FROM audio_units GROUP BY ALL
    UNION ALL SELECT encoder_id, 1, g1, count(*) FROM audio_units GROUP BY ALL ORDER BY 1, 2, 3"""


def _rows(wh, sql):
    return query(wh, sql).to_pylist()


def _close(a: list[dict], b: list[dict]) -> None:
    assert len(a) == len(b) and a
    for x, y in zip(a, b):
        assert x.keys() == y.keys()
        for k in x:
            if isinstance(y[k], float):
                assert x[k] == pytest.approx(y[k], rel=1e-6, abs=1e-9), (k, x, y)
            else:
                assert x[k] == y[k], (k, x, y)


@pytest.fixture(scope="module")
def copy(encoded_warehouse, tmp_path_factory):
    dest = tmp_path_factory.mktemp("summaries") / "wh"
    copy_lake(encoded_warehouse[1].root, dest)
    return Warehouse(dest)


def test_views_on_the_summaries_equal_the_statistics_of_every_frame(copy):
    _close(_rows(copy, "SELECT * FROM phase_amplitude"), _rows(copy, PHASE_FROM_FRAMES))
    _close(_rows(copy, 'SELECT * FROM audio_unit_histogram ORDER BY 1, 2, 3'), _rows(copy, UNITS_FROM_STEPS))
    # a few rows per take, not one per frame
    takes = _rows(copy, "SELECT count(DISTINCT take_id) AS n FROM phase")[0]["n"]
    assert _rows(copy, "SELECT count(*) AS n FROM phase_stats")[0]["n"] == takes * 8
    frames = _rows(copy, "SELECT count(*) AS n FROM phase")[0]["n"]
    assert _rows(copy, "SELECT sum(frames) AS n FROM phase_stats")[0]["n"] == frames * 8


@pytest.mark.slow
def test_a_warehouse_without_summaries_gets_them_back(copy):
    before = {t: _rows(copy, f"SELECT * EXCLUDE (speaker_id), speaker_id FROM {t} ORDER BY ALL")
              for t in ("phase_stats", "audio_unit_counts")}
    con = copy.connection()
    commit(con, [Replace(t, con.sql(f"SELECT * FROM {t} LIMIT 0").to_arrow_table(), "true") for t in before])
    assert _rows(copy, "SELECT count(*) AS n FROM phase_stats")[0]["n"] == 0
    pairs = sum(len({(r["take_id"], r["encoder_id"]) for r in rows}) for rows in before.values())
    assert copy.backfill_summaries() == pairs
    for t, rows in before.items():
        _close(_rows(copy, f"SELECT * EXCLUDE (speaker_id), speaker_id FROM {t} ORDER BY ALL"), rows)
