"""Tie rules: ranks against scipy and hand values, the order equal scores are taken in, tie statistics."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.spatial.distance import cdist
from scipy.stats import rankdata

from pipeline.demo.synthetic_search import synthetic_database, synthetic_query
from pipeline.search.data import SearchResult
from pipeline.search.options import SearchOptions
from pipeline.search.qpgesture import search
from pipeline.search.ranks import best, rank
from pipeline.search.released_argsort import released_argsort
from pipeline.search.ties import TieSummary, decided_by_tie, tie_summary

X = np.array([2.0, 1.0, 2.0, 1.0, np.inf, 0.5, np.inf])


def test_min_and_average_ranks_are_scipys():
    np.testing.assert_array_equal(rank(X, "min").value, rankdata(X, method="min") - 1)
    np.testing.assert_array_equal(rank(X, "average").value, rankdata(X, method="average") - 1)
    assert rank(X, "min").value.tolist() == [3, 1, 3, 1, 5, 0, 5]


@pytest.mark.parametrize("rule", ["min", "average", "argsort", "stable"])
def test_rank_spans_and_rows(rule):
    r = rank(X, rule)
    if rule in ("argsort", "stable"):  # an order of the equal values: a permutation inside each group's span
        assert sorted(r.value.tolist()) == list(range(7))
        assert r.low.tolist() == [3, 1, 3, 1, 5, 0, 5] and r.high.tolist() == [4, 2, 4, 2, 6, 0, 6]
        assert ((r.low <= r.value) & (r.value <= r.high)).all()
    else:
        assert r.low is r.value and r.high is r.value  # no order is involved
    rows = np.stack([X, X[::-1], np.zeros(7)])
    table = rank(rows, rule)
    for i, row in enumerate(rows):
        np.testing.assert_array_equal(table.value[i], rank(row, rule).value)


def test_argsort_is_the_released_expression():
    # x.argsort().argsort() as numpy 1.19 (the released run's numpy) computes it
    rng = np.random.default_rng(0)
    x = rng.integers(0, 12, size=512).astype(float)  # Levenshtein-like: 12 values over 512 codes
    np.testing.assert_array_equal(rank(x, "argsort").value, released_argsort(released_argsort(x)))
    rows = rng.integers(0, 12, size=(3, 512)).astype(float)
    for row, ranked in zip(rows, rank(rows, "argsort").value):
        np.testing.assert_array_equal(ranked, released_argsort(released_argsort(row)))


def test_equal_scores_go_to_the_smoother_code_then_the_lower_id():
    score = np.array([3.0, 2.0, 2.0, 5.0, 2.0])
    pose = np.array([0.0, 1.0, 0.5, 0.0, 0.5])
    allowed = np.ones(5, dtype=bool)
    assert best(score, allowed, pose, "min", 1).tolist() == [2]
    assert best(score, allowed, pose, "min", 2).tolist() == [2, 4]
    assert best(score, allowed, pose, "stable", 2).tolist() == [1, 2]
    assert best(score, allowed, pose, "argsort", 5).tolist() == released_argsort(score).tolist() == [1, 2, 4, 0, 3]
    allowed[2] = False
    assert best(score, allowed, pose, "min", 1).tolist() == [4]
    assert best(score, allowed, pose, "argsort", 5).tolist() == [1, 4, 0, 3]


def test_decided_by_tie():
    low, high = np.array([1.0, 2.0, 2.0]), np.array([1.0, 2.0, 3.0])
    allowed = np.ones(3, dtype=bool)
    assert not decided_by_tie(low, high, allowed, np.array([0]))
    assert decided_by_tie(low, high, allowed, np.array([1]))  # code 2 can score 2 as well
    assert not decided_by_tie(low, high, allowed, np.array([0, 1, 2]))
    assert decided_by_tie(low, high, allowed, np.array([0, 1]))  # a top-2 pair: code 2 could join it
    allowed[2] = False  # a code that cannot be chosen does not count
    assert not decided_by_tie(low, high, allowed, np.array([0, 1]))


def test_tie_summary_counts():
    n = 4
    result = SearchResult(
        codes=np.zeros(16, np.int64), window=np.zeros(16, np.int64), position=np.zeros(16, np.int64),
        step_choice=np.array(["first", "audio", "text", "audio"]),
        audio_candidates=np.zeros((n, 2), np.int64), text_candidates=np.array([[0, 0], [0, 1], [1, 1], [-1, -1]]),
        step_query_position=np.arange(0, 16, 4), tie_rank="argsort",
        audio_tied=np.array([True, False, True, True]), text_tied=np.array([False, True, True, True]),
        step_tied=np.array([True, False, True, True]))
    s = tie_summary(result)
    assert s == TieSummary("argsort", steps=4, decided=3, audio_steps=4, audio_tied=3, text_steps=3, text_tied=2)
    assert s.decided_fraction == 0.75
    assert "3/4 (75%)" in s.line() and "argsort" in s.line()
    assert (s + s).decided == 6


def test_with_equal_audio_everywhere_pose_decides_under_min_ranks():
    # Silence everywhere: every code's audio distance is 0, so under 'min' each code's audio rank is 0 and
    # the step goes to the best pose score: rank of L2 to the previous code + 0.05 * rank of 1 - frequency.
    base = synthetic_database(6, n_codes=20, seed=4, signature_dim=8)
    db = dataclasses.replace(base, audio_units=np.zeros_like(base.audio_units))
    query = synthetic_query(6.0, seed=4, with_text=False)
    query = dataclasses.replace(query, audio_units=np.zeros_like(query.audio_units))
    options = SearchOptions(mode="audio_only", use_phase=False)
    result = search(db, query, options)
    present = np.unique(db.codes[:, :26])
    rarity = 0.05 * (rankdata(1.0 - db.code_frequency, method="min") - 1)
    dist = cdist(db.signatures.astype(np.float64), db.signatures.astype(np.float64))
    for q in result.step_query_position[1:]:
        prev = int(result.codes[q - 1])
        d = dist[prev].copy()
        d[prev] = np.inf
        score = rankdata(d, method="min") - 1 + rarity
        allowed = present[present != prev]
        assert result.codes[q] == allowed[np.argmin(score[allowed])], q
    assert not result.step_tied.any()
    # 'stable' ranks the equal audio distances by code id instead: low ids win
    stable = search(db, query, dataclasses.replace(options, tie_rank="stable"))
    assert stable.step_tied.all() and not np.array_equal(stable.codes, result.codes)
