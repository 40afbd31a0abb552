"""evaluate over several speakers when one of them has nothing to search: that speaker is skipped, not fatal."""
from __future__ import annotations

import pytest

from flows.evaluate import run_evaluate
from warehouse.catalog import query


@pytest.mark.slow
def test_a_speaker_without_database_windows_is_skipped_and_the_others_scored(encoded_copy, capsys):
    wh = encoded_copy  # evaluate records its rows
    # database split test: speaker 2 has its 9 s test take (two windows), speaker 10 has no test take at all
    rows = run_evaluate(wh.root, split="train", speakers=[2, 10], db_split="test", methods=["random"],
                        max_seconds=4.0, protocols=["genea"])
    assert {r.speaker_id for r in rows} == {2}
    assert "evaluate: speaker 10 skipped: no complete 4 s windows for speakers [10] in split 'test'" in \
        capsys.readouterr().err
    latest = "(SELECT evaluation_id FROM evaluations ORDER BY created_at DESC LIMIT 1)"
    stored = query(wh, f"SELECT DISTINCT speaker_id FROM evaluations WHERE evaluation_id = {latest}")
    assert stored.column(0).to_pylist() == [2]
