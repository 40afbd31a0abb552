"""pipeline.search.qpgesture against the slow reference, plus edge cases, taps, ranks and Levenshtein."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pipeline.contract import TAP_OFFSETS
from pipeline.demo.synthetic_search import synthetic_database, synthetic_query
from pipeline.search import qpgesture as S
from pipeline.search.qpgesture import MatchingDatabase, SearchOptions, SearchQuery
from pipeline.search.ranks import rank
from pipeline.search.reference import levenshtein, ranks, reference_search, tap_offsets, taps
from pipeline.search.steps import step_grid

FIELDS = ("codes", "window", "position", "step_choice", "audio_candidates", "text_candidates",
          "step_query_position", "runner_up", "picked_runner_up", "audio_tied", "text_tied", "step_tied")


def assert_same(a: S.SearchResult, b: S.SearchResult) -> None:
    """Every output and per-step field is identical."""
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert (a.ran_as, a.tie_rank, a.seed) == (b.ran_as, b.tie_rank, b.seed)


def both(db: MatchingDatabase, query: SearchQuery, options: SearchOptions | None = None) -> S.SearchResult:
    """Fast search, checked identical to the reference."""
    fast = S.search(db, query, options)
    assert_same(fast, reference_search(db, query, options))
    return fast


@pytest.fixture(scope="module")
def db() -> MatchingDatabase:
    """14 windows, 48 codes."""
    return synthetic_database(14, n_codes=48, seed=1)


@pytest.fixture(scope="module")
def query() -> SearchQuery:
    """9 s of speech with text: 67 codes, 17 steps."""
    return synthetic_query(9.0, seed=2)


def tie_heavy_database(seed: int = 5) -> MatchingDatabase:
    """Few distinct units, duplicated signatures and text vectors: ties everywhere."""
    base = synthetic_database(10, n_codes=24, seed=seed)
    rng = np.random.default_rng(seed)
    units = (rng.random(base.audio_units.shape) < 0.2).astype(np.int16)  # symbols 0, 1, 320, 321
    vocab = rng.standard_normal((4, base.text_dim)).astype(np.float32)
    text = vocab[rng.integers(0, 4, size=base.codes.shape)]
    signatures = base.signatures.copy()
    signatures[1::2] = signatures[0::2]  # codes 2k and 2k + 1 look the same
    freq = np.round(base.code_frequency, 2)  # equal frequencies tie in the rarity rank
    return dataclasses.replace(base, audio_units=units, text=text, signatures=signatures,
                               code_frequency=freq)


# ---------------------------------------------------------------------------------------------
# Reference equality


@pytest.mark.parametrize("mode", S.MODES)
def test_modes_match_reference(db, query, mode):
    result = both(db, query, SearchOptions(mode=mode, seed=7))
    assert len(result.codes) == query.n_codes == 67
    assert set(result.step_choice) <= {"audio", "text", "first", "random"}


@pytest.mark.slow
@pytest.mark.parametrize("seed", [3, 4])
def test_other_databases_match_reference(seed):
    db = synthetic_database(9 + seed, n_codes=40 + 8 * seed, seed=seed)
    query = synthetic_query(7.3 + seed, seed=seed + 20)
    both(db, query)
    both(db, query, SearchOptions(use_phase=False))
    both(db, query, SearchOptions(rarity_weight=0.5, step_codes=3))


@pytest.mark.slow
def test_tie_heavy_database_matches_reference():
    db = tie_heavy_database()
    query = synthetic_query(6.0, seed=9)
    for mode in ("full", "audio_only", "text_only", "no_phase"):
        both(db, query, SearchOptions(mode=mode))


def test_text_near_ties_below_float32_resolution_match_reference():
    # contexts that differ by ~1e-6: float32 products cannot order them, float64 can
    base = synthetic_database(10, n_codes=24, seed=11)
    rng = np.random.default_rng(11)
    vocab = rng.standard_normal((3, base.text_dim))
    noise = 1e-6 * rng.standard_normal(base.text.shape)
    text = (vocab[rng.integers(0, 3, size=base.codes.shape)] + noise).astype(np.float32)
    db = dataclasses.replace(base, text=text)
    query = synthetic_query(6.0, seed=12)
    query = dataclasses.replace(query, text=vocab[rng.integers(0, 3, size=query.n_codes)])
    both(db, query, SearchOptions(mode="text_only"))
    both(db, query)


def test_mask_and_substitution_match_reference(db, query):
    mask = np.ones(db.n_windows, dtype=bool)
    mask[[1, 4, 5, 9]] = False
    both(db, query, SearchOptions(window_mask=mask, substitutions={3: 7, 7: 3}))
    both(db, query, SearchOptions(window_mask=mask, mode="random", seed=2))


# ---------------------------------------------------------------------------------------------
# Edge cases


def test_query_shorter_than_4s(db):
    query = synthetic_query(2.5, seed=3)
    assert query.audio_units.shape[0] == 1 and query.n_codes == 18  # floor(2.5 * 60 / 8)
    result = both(db, query)
    assert len(result.codes) == 18
    np.testing.assert_array_equal(result.step_query_position, [0, 4, 8, 12, 16])
    # the partial last step emits only the 2 codes still needed
    assert result.position[16] + 1 == result.position[17]


def test_tiny_query_without_codes(db):
    query = synthetic_query(0.1, seed=3)
    assert query.n_codes == 0
    result = S.search(db, query)
    assert result.codes.shape == (0,) and result.step_choice.shape == (0,)


@pytest.mark.slow
def test_silence(db):
    query = synthetic_query(8.0, seed=4)
    silent = dataclasses.replace(query, audio_units=np.zeros_like(query.audio_units))
    assert (S.query_taps(silent.audio_units) == 0).all()
    both(db, silent)
    both(db, silent, SearchOptions(mode="audio_only"))


def test_no_text_runs_audio_only_with_phase_and_says_so(db, query):
    no_text = dataclasses.replace(query, text=None)
    result = both(db, no_text)
    assert result.ran_as == "audio_only"
    assert (result.step_choice == "audio").all()
    assert (result.text_candidates == -1).all()
    assert_same(result, S.search(db, query, SearchOptions(use_text=False)))
    assert_same(result, S.search(db, query, SearchOptions(mode="audio_only")))
    with pytest.raises(ValueError, match="text"):
        S.search(db, no_text, SearchOptions(mode="text_only"))


@pytest.mark.parametrize("mode", ["audio_only", "text_only"])
def test_ablations_let_phase_pick_between_the_two_best_codes(db, query, mode):
    result = S.search(db, query, SearchOptions(mode=mode))
    assert result.ran_as == mode
    first = result.audio_candidates if mode == "audio_only" else result.text_candidates
    starts = np.stack([result.window[result.step_query_position], result.position[result.step_query_position]], 1)
    np.testing.assert_array_equal(starts, np.where(result.picked_runner_up[:, None], result.runner_up, first))
    assert result.picked_runner_up.any() and not result.picked_runner_up.all()
    assert not result.picked_runner_up[0]  # no previous output to join at the first step
    plain = S.search(db, query, SearchOptions(mode=mode, use_phase=False))  # the best code, every step
    assert plain.ran_as == f"{mode}_no_phase" and not plain.picked_runner_up.any() and (plain.runner_up == -1).all()
    np.testing.assert_array_equal(plain.window[plain.step_query_position],
                                  (plain.audio_candidates if mode == "audio_only" else plain.text_candidates)[:, 0])


SMALL_DIM = 16  # short text contexts keep the reference fast


@pytest.mark.parametrize("switch", [
    {"tie_rank": "average"}, {"tie_rank": "argsort"}, {"tie_rank": "stable"}, {"phase_index": "released"},
    {"previous_code": "ranked_last"}, {"step_grid": "per_window"}, {"tail": "drop"},
    {"first_step": "random_seed", "seed": 4}, {"mode": "no_phase", "no_phase_rule": "coin", "seed": 2},
    {"mode": "audio_only", "tie_rank": "argsort", "step_grid": "per_window"}, {"mode": "text_only", "tail": "drop"},
])
def test_each_switch_matches_reference(switch):
    db = synthetic_database(6, n_codes=12, seed=21, text_dim=SMALL_DIM)
    query = synthetic_query(9.5, seed=22, text_dim=SMALL_DIM)
    result = both(db, query, SearchOptions(**switch))
    assert len(result.codes) == (60 if switch.get("tail") == "drop" else query.n_codes)


def test_one_window_database(query):
    db = synthetic_database(1, n_codes=32, seed=6)
    result = both(db, query)
    assert (result.window == 0).all()
    assert (result.position <= 29).all()


@pytest.mark.parametrize("n_codes", [3, 4, 48])
def test_a_step_never_starts_with_the_code_it_follows(query, n_codes):
    db = synthetic_database(6, n_codes=n_codes, seed=n_codes)
    for mode in ("full", "audio_only", "text_only"):
        result = S.search(db, query, SearchOptions(mode=mode))
        q = result.step_query_position[1:]
        assert (result.codes[q] != result.codes[q - 1]).all()


def test_one_window_with_one_code_repeats_it(query):
    # the previous code is excluded unless it is the only one the database has
    base = synthetic_database(1, n_codes=8, seed=6)
    db = dataclasses.replace(base, codes=np.full_like(base.codes, 5))
    result = both(db, query)
    assert (result.codes == 5).all()


def test_mask_excludes_exactly_the_masked_windows(db, query):
    for masked in ([0], [2, 3, 11], list(range(1, db.n_windows))):
        mask = np.ones(db.n_windows, dtype=bool)
        mask[masked] = False
        for mode in ("full", "random"):
            result = S.search(db, query, SearchOptions(window_mask=mask, mode=mode))
            assert not np.isin(result.window, masked).any()
            cands = np.concatenate([result.audio_candidates[:, 0], result.text_candidates[:, 0]])
            assert not np.isin(cands, masked).any()


def test_mask_of_windows_holding_no_best_position_changes_nothing():
    # A window that holds no step's per-code best (audio or text) cannot change any rank.
    db = synthetic_database(120, n_codes=16, seed=8)
    query = synthetic_query(2.0, seed=8)
    full = S.search(db, query)
    q, _, _ = step_grid(query.n_codes, 4)
    index = S._position_index(db, np.ones(db.n_windows, dtype=bool), 4)
    used = set()
    for table in (S._audio_table(db, query, q, index), S._text_table(db, query, q, index)):
        flat = table.position[table.position >= 0]
        used |= set((flat // index.n_pos).tolist())
    spare = sorted(set(range(db.n_windows)) - used)
    assert spare, "test database too small to leave a window unused"
    mask = np.ones(db.n_windows, dtype=bool)
    mask[spare] = False
    assert_same(S.search(db, query, SearchOptions(window_mask=mask)), full)


def test_empty_mask_and_bad_mask_raise(db, query):
    with pytest.raises(ValueError, match="no usable"):
        S.search(db, query, SearchOptions(window_mask=np.zeros(db.n_windows, dtype=bool)))
    with pytest.raises(ValueError, match="no usable"):
        reference_search(db, query, SearchOptions(window_mask=np.zeros(db.n_windows, dtype=bool)))
    with pytest.raises(ValueError, match="window_mask"):
        S.search(db, query, SearchOptions(window_mask=np.ones(3, dtype=bool)))


def test_substitution_changes_exactly_the_substituted_codes(db, query):
    plain = S.search(db, query)
    src = int(np.bincount(plain.codes).argmax())
    dst = (src + 1) % db.n_codes
    swapped = S.search(db, query, SearchOptions(substitutions={src: dst}))
    np.testing.assert_array_equal(swapped.codes, np.where(plain.codes == src, dst, plain.codes))
    for name in FIELDS[1:]:
        np.testing.assert_array_equal(getattr(swapped, name), getattr(plain, name))
    with pytest.raises(ValueError, match="substitution"):
        S.search(db, query, SearchOptions(substitutions={src: db.n_codes}))


def test_random_mode_is_seeded(db, query):
    a = S.search(db, query, SearchOptions(mode="random", seed=1))
    b = S.search(db, query, SearchOptions(mode="random", seed=1))
    c = S.search(db, query, SearchOptions(mode="random", seed=2))
    assert_same(a, b)
    assert not np.array_equal(a.window, c.window)
    assert (a.step_choice == "random").all()
    np.testing.assert_array_equal(a.codes, db.codes[a.window, a.position])


def test_outputs_come_from_their_database_positions(db, query):
    result = S.search(db, query)
    np.testing.assert_array_equal(result.codes, db.codes[result.window, result.position])
    assert (result.position[::4] <= 25).all()
    # an emitted continuation is the audio or the text candidate of its step
    starts = np.stack([result.window[::4], result.position[::4]], axis=1)
    is_audio = (starts == result.audio_candidates).all(axis=1)
    is_text = (starts == result.text_candidates).all(axis=1)
    assert (is_audio | is_text).all()


def test_database_validation():
    good = synthetic_database(2, n_codes=8)
    with pytest.raises(ValueError, match="audio_units"):
        dataclasses.replace(good, audio_units=good.audio_units[:, :100])
    with pytest.raises(ValueError, match="codes must lie"):
        dataclasses.replace(good, codes=good.codes + 8)
    with pytest.raises(ValueError, match="phase"):
        dataclasses.replace(good, phase=good.phase[:, :, :8])
    with pytest.raises(ValueError, match="n_codes"):
        SearchQuery(audio_units=np.zeros((1, 398, 2)), text=None, n_codes=31)
    np.testing.assert_allclose(np.linalg.norm(good.text, axis=-1), 1.0, rtol=1e-6)
    assert good.n_windows == 2 and good.n_codes == 8


# ---------------------------------------------------------------------------------------------
# Taps, ranks, Levenshtein


def test_tap_offsets():
    expected = [-66, -53, -39, -26, -13, 0, 13, 26, 39, 53, 66]
    assert TAP_OFFSETS.tolist() == expected
    assert tap_offsets() == expected


def test_taps_read_the_right_units_and_pad_with_zero():
    # unit u of window w carries symbol 1000 * w + u + 1, so every tap tells where it read
    n_windows = 2
    sym = 1000 * np.arange(n_windows)[:, None] + np.arange(398)[None, :] + 1
    units = np.stack([sym // 320, sym % 320], axis=-1).astype(np.int16)
    got = S.query_taps(units)
    assert got.shape == (60, 11)
    expect_q0 = [0, 0, 0, 0, 0, 1, 14, 27, 40, 54, 67]  # unit index 0: left taps padded
    assert got[0].tolist() == expect_q0
    centre = (29 * 398) // 30  # 384: right taps beyond 397 padded
    expect_q29 = [centre + o + 1 if centre + o < 398 else 0 for o in TAP_OFFSETS]
    assert got[29].tolist() == expect_q29
    assert got[30].tolist() == [0] * 5 + [1001, 1014, 1027, 1040, 1054, 1067]  # window 1, position 0
    for q in range(60):
        assert got[q].tolist() == taps(units[q // 30].tolist(), q % 30)
    db = dataclasses.replace(synthetic_database(n_windows, n_codes=8), audio_units=units)
    db_taps = S.database_taps(db)
    assert db_taps.shape == (n_windows * 26, 11)
    np.testing.assert_array_equal(db_taps[26 + 7], got[30 + 7])  # window 1, position 7
    # the database keeps the taps of all 30 positions of each window, built once from its units
    assert db.position_taps.shape == (n_windows, 30, 11) and db.position_taps.dtype == np.int32
    np.testing.assert_array_equal(db.position_taps.reshape(-1, 11), got)
    assert db.position_taps is db.position_taps


def test_rank_ties_are_deterministic():
    x = np.array([2.0, 1.0, 2.0, 1.0, np.inf, 0.5, np.inf])
    expected = [3, 1, 4, 2, 5, 0, 6]
    assert rank(x, "stable").value.tolist() == expected
    assert ranks(x.tolist()) == expected
    db = tie_heavy_database(6)
    query = synthetic_query(5.0, seed=1)
    assert_same(S.search(db, query), S.search(db, query))


HAND_CASES = [
    ("kitten", "sitting", 3),
    ("flaw", "lawn", 2),
    ("abcdefghijk", "abcdefghijk", 0),
    ("abcdefghijk", "bcdefghijkx", 2),  # shift: one deletion + one insertion
    ("abcdefghijk", "abcdeXghijk", 1),
    ("abcdefghijk", "lmnopqrstuv", 11),
    ("a", "b", 1),
    ("ab", "ba", 2),
]


@pytest.mark.parametrize("a, b, d", HAND_CASES)
def test_levenshtein_hand_cases(a, b, d):
    sa = np.array([[ord(c) for c in a]])
    sb = np.array([[ord(c) for c in b]])
    assert levenshtein(sa[0].tolist(), sb[0].tolist()) == d
    assert S.levenshtein_matrix(sa, sb, backend="numpy")[0, 0] == d
    if S._rf_process is not None:
        assert S.levenshtein_matrix(sa, sb, backend="rapidfuzz")[0, 0] == d


def test_search_without_rapidfuzz_gives_the_same_result(db, query, monkeypatch):
    with_rapidfuzz = S.search(db, query)
    monkeypatch.setattr(S, "_rf_process", None)
    assert_same(S.search(db, query), with_rapidfuzz)


def test_levenshtein_backends_agree_with_reference():
    rng = np.random.default_rng(0)
    # symbol 0 (padding) and symbols above 65535 exercise the string encoding
    a = rng.choice([0, 1, 2, 70000, 102399], size=(9, 11))
    b = rng.choice([0, 1, 2, 3, 70000], size=(40, 11))
    expected = np.array([[levenshtein(x.tolist(), y.tolist()) for y in b] for x in a])
    np.testing.assert_array_equal(S.levenshtein_matrix(a, b, backend="numpy"), expected)
    np.testing.assert_array_equal(S.levenshtein_matrix(a, b), expected)
    big = np.array([[1 << 40, 5]])
    assert S.levenshtein_matrix(big, np.array([[5, 1 << 40]]))[0, 0] == 2
