"""`search` with `SearchOptions.released()` gives the codes of a port of the released GestureKNN.py loop."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pipeline.demo.synthetic_search import synthetic_database, synthetic_query
from pipeline.search.choices import released_values
from pipeline.search.options import SearchOptions
from pipeline.search.qpgesture import MatchingDatabase, SearchQuery, search
from tests.search.released_gestureknn import ReleasedCodeFails, first_draw, released_search

# released flags (use_aud, use_txt, use_phase) of each of our modes
FLAGS = {"full": (True, True, True), "audio_only": (True, False, True), "text_only": (False, True, True),
         "no_phase": (True, True, False)}
TEXT_DIM = 16


def _all_codes_searchable(db: MatchingDatabase, rng: np.random.Generator, n_codes: int) -> MatchingDatabase:
    # the released code emits nothing for a code without a database position: give every code one
    codes = db.codes.copy()
    slots = rng.permutation(db.n_windows * 26)[:n_codes]
    codes[slots // 26, slots % 26] = np.arange(n_codes)
    freq = np.bincount(codes.ravel(), minlength=n_codes) / codes.size  # as the released code_to_freq
    return dataclasses.replace(db, codes=codes, code_frequency=freq)


def integer_signatures(rng: np.random.Generator, n_codes: int, low: int, high: int) -> np.ndarray:
    """Small-integer signatures: their L2 distances are exact in float32 and float64 alike."""
    return rng.integers(low, high + 1, size=(n_codes, 6)).astype(np.float32)


def tie_heavy(seed: int) -> tuple[MatchingDatabase, SearchQuery]:
    """Units 0/1, 3 text vectors, signatures in {-1, 0, 1} with duplicates: ties in every term."""
    rng = np.random.default_rng(seed)
    n_codes = 24
    base = synthetic_database(8, n_codes=n_codes, seed=seed, text_dim=TEXT_DIM, signature_dim=6)
    vocab = rng.standard_normal((3, TEXT_DIM)).astype(np.float32)
    signatures = integer_signatures(rng, n_codes, -1, 1)
    signatures[1::3] = signatures[0::3]  # codes 3k and 3k + 1 look the same
    db = dataclasses.replace(base, audio_units=(rng.random(base.audio_units.shape) < 0.2).astype(np.int16),
                             text=vocab[rng.integers(0, 3, size=base.codes.shape)], signatures=signatures)
    db = _all_codes_searchable(db, rng, n_codes)
    query = synthetic_query(9.5, seed=seed + 1, text_dim=TEXT_DIM)  # 2 whole windows and a 1.5 s tail
    query = dataclasses.replace(query, audio_units=(rng.random(query.audio_units.shape) < 0.2).astype(np.int16),
                                text=vocab[rng.integers(0, 3, size=query.n_codes)])
    return db, query


def realistic(seed: int) -> tuple[MatchingDatabase, SearchQuery]:
    """Unit runs, held text contexts, 40 codes (integer signatures), a 3-window query."""
    rng = np.random.default_rng(seed)
    base = synthetic_database(10, n_codes=40, seed=seed, text_dim=TEXT_DIM, signature_dim=6)
    db = _all_codes_searchable(dataclasses.replace(base, signatures=integer_signatures(rng, 40, -4, 4)), rng, 40)
    return db, synthetic_query(12.6, seed=seed + 1, text_dim=TEXT_DIM)


def few_codes(seed: int) -> tuple[MatchingDatabase, SearchQuery]:
    """4 codes: the previous code (ranked last, not excluded) often wins again."""
    rng = np.random.default_rng(seed)
    base = synthetic_database(6, n_codes=4, seed=seed, text_dim=TEXT_DIM, signature_dim=6)
    db = _all_codes_searchable(dataclasses.replace(base, signatures=integer_signatures(rng, 4, -3, 3)), rng, 4)
    return db, synthetic_query(8.2, seed=seed + 1, text_dim=TEXT_DIM)


def float_signatures(seed: int) -> tuple[MatchingDatabase, SearchQuery]:
    """40 codes with standard-normal float32 signatures (L2 rounds differently in float32 and float64)."""
    rng = np.random.default_rng(seed)
    base = synthetic_database(10, n_codes=40, seed=seed, text_dim=TEXT_DIM, signature_dim=6)
    return _all_codes_searchable(base, rng, 40), synthetic_query(8.5, seed=seed + 1, text_dim=TEXT_DIM)


def near_tie_pairs(seed: int, relative: float) -> tuple[MatchingDatabase, SearchQuery]:
    """40 codes in pairs 2k, 2k + 1 that differ only by eps in a dimension every other code has at 0: from any
    previous code the pair's pose distances differ by about `relative` of the distance, on every step."""
    rng = np.random.default_rng(seed)
    base = synthetic_database(10, n_codes=40, seed=seed, text_dim=TEXT_DIM, signature_dim=6)
    signatures = np.zeros((40, 6), np.float32)
    signatures[:, 1:] = np.repeat(rng.standard_normal((20, 5)), 2, axis=0)
    # d^2 to the pair differs by eps^2; d^2 is about 2 * 5 = 10, so eps^2 = 2 * relative * 10 gives d(1 + relative)
    signatures[1::2, 0] = np.sqrt(2 * relative * 10.0)
    db = _all_codes_searchable(dataclasses.replace(base, signatures=signatures), rng, 40)
    return db, synthetic_query(12.6, seed=seed + 1, text_dim=TEXT_DIM)


def missing_codes(seed: int, n_codes: int, n_missing: int) -> tuple[MatchingDatabase, SearchQuery]:
    """n_missing of n_codes codes have no searchable position (some only at positions 26 .. 29)."""
    rng = np.random.default_rng(seed)
    base = synthetic_database(6, n_codes=n_codes, seed=seed, text_dim=TEXT_DIM, signature_dim=6)
    present = np.setdiff1d(np.arange(n_codes), rng.choice(n_codes, n_missing, replace=False))
    codes = present[rng.integers(0, len(present), size=base.codes.shape)]
    codes[:, 26:] = rng.integers(0, n_codes, size=(base.n_windows, 4))  # positions no search reads
    db = dataclasses.replace(base, codes=codes.astype(np.int16),
                             code_frequency=np.bincount(codes.ravel(), minlength=n_codes) / codes.size)
    return db, synthetic_query(8.2, seed=seed + 1, text_dim=TEXT_DIM)


def valid_seed(n_windows: int, start: int) -> int:
    """The first seed from `start` whose released draw has 5 phase frames (the released code fails otherwise)."""
    seed = start
    while first_draw(seed, n_windows)[1] > 235:
        seed += 1
    return seed


def assert_matches_released(db: MatchingDatabase, query: SearchQuery, mode: str, seed: int) -> None:
    """Same codes, the same database position and modality at every step, the same seed draw."""
    use_aud, use_txt, use_phase = FLAGS[mode]
    expected = released_search(db, query, seed, use_aud=use_aud, use_txt=use_txt and query.text is not None,
                               use_phase=use_phase)
    got = search(db, query, SearchOptions.released(seed=seed, mode=mode))
    assert got.codes.tolist() == expected.codes
    q = got.step_query_position
    steps = list(zip(got.window[q].tolist(), got.position[q].tolist(), got.step_choice.tolist()))
    assert steps == expected.steps
    assert got.seed == expected.seed


@pytest.mark.parametrize("mode", ["full", "audio_only", "text_only", "no_phase"])
def test_tie_heavy_database_matches_the_released_loop(mode):
    db, query = tie_heavy(3)
    seed = valid_seed(db.n_windows, 100)
    assert_matches_released(db, query, mode, seed)
    result = search(db, query, SearchOptions.released(seed=seed, mode=mode))
    assert len(result.codes) == 60  # the 1.5 s tail is not generated
    np.testing.assert_array_equal(result.step_query_position, [0, 4, 8, 12, 16, 20, 24, 28] + [30, 34, 38, 42, 46,
                                                                                               50, 54, 58])
    assert result.step_tied.any(), "the database should make ties decide some steps"


@pytest.mark.parametrize("mode", ["full", "audio_only"])
def test_realistic_database_matches_the_released_loop(mode):
    db, query = realistic(7)
    assert query.n_codes // 30 == 3
    assert_matches_released(db, query, mode, valid_seed(db.n_windows, 5))


@pytest.mark.parametrize("mode", ["full", "audio_only"])
def test_the_previous_code_ranked_last_can_win_again_as_released(mode):
    db, query = few_codes(1)
    seed = valid_seed(db.n_windows, 1)
    assert_matches_released(db, query, mode, seed)
    result = search(db, query, SearchOptions.released(seed=seed, mode=mode))
    q = result.step_query_position[1:]
    assert (result.codes[q] == result.codes[q - 1]).any()  # ours ('excluded') never repeats across steps


@pytest.mark.parametrize("mode", ["full", "audio_only"])
def test_float_signatures_match_the_released_loop(mode):
    for seed in (0, 1):
        db, query = float_signatures(seed)
        assert_matches_released(db, query, mode, valid_seed(db.n_windows, 1))


@pytest.mark.parametrize("mode", ["full", "audio_only"])
def test_near_ties_a_few_float32_steps_apart_match_the_released_loop(mode):
    # 1e-5 of a distance near 3.2 is about 130 float32 steps (2**-22 there): far above the released float32 sum's
    # rounding (a few steps) and far above our 2**-30 grid, so both order every pair the same way on any CPU.
    # Pairs closer than float32's own rounding are not compared: which of them the released code puts first
    # depends on the order its BLAS sums the squares in (np.linalg.norm of float32), so no port can pin it.
    db, query = near_tie_pairs(4, relative=1e-5)
    prev = 0
    d = np.linalg.norm(db.signatures.astype(np.float64) - db.signatures[prev], axis=1)
    assert 0 < (d[3] - d[2]) / d[2] < 2e-5 and 0 < (d[5] - d[4]) / d[4] < 2e-5  # the pairs are near-ties
    assert_matches_released(db, query, mode, valid_seed(db.n_windows, 3))


@pytest.mark.parametrize("mode", ["full", "audio_only", "no_phase"])
def test_codes_without_a_position_that_are_never_first_match_the_released_loop(mode):
    db, query = missing_codes(0, n_codes=10, n_missing=3)
    seed = valid_seed(db.n_windows, 1)
    assert_matches_released(db, query, mode, seed)
    assert not search(db, query, SearchOptions.released(seed=seed, mode=mode)).skipped_unpositioned.any()


@pytest.mark.parametrize(("seed", "mode", "fails_at"), [(2, "full", 7), (2, "audio_only", 3), (1, "audio_only", 0)])
def test_where_the_released_code_fails_on_a_code_without_a_position_ours_says_so(seed, mode, fails_at):
    db, query = missing_codes(seed, n_codes=8, n_missing=4)
    s = valid_seed(db.n_windows, 1)
    use_aud, use_txt, use_phase = FLAGS[mode]
    with pytest.raises(ReleasedCodeFails, match="no database position") as failure:
        released_search(db, query, s, use_aud=use_aud, use_txt=use_txt, use_phase=use_phase)
    got = search(db, query, SearchOptions.released(seed=s, mode=mode))
    partial = failure.value.partial
    assert len(partial.steps) == fails_at == int(np.flatnonzero(got.skipped_unpositioned)[0])
    q = got.step_query_position[:fails_at]
    assert list(zip(got.window[q].tolist(), got.position[q].tolist(), got.step_choice[:fails_at].tolist())) \
        == partial.steps  # the same search up to the step the released code cannot emit
    assert len(got.codes) == 60  # ours goes on with the best code that has a position


def test_without_text_matches_the_released_loop_without_text():
    db, query = realistic(8)
    no_text = dataclasses.replace(query, text=None)
    assert_matches_released(db, no_text, "full", valid_seed(db.n_windows, 1))
    result = search(db, no_text, SearchOptions.released(seed=valid_seed(db.n_windows, 1)))
    assert result.ran_as == "audio_only" and set(result.step_choice) == {"audio"}


def test_a_seed_the_released_code_cannot_use_is_drawn_again():
    db, query = tie_heavy(3)
    bad = next(s for s in range(1000) if first_draw(s, db.n_windows)[1] > 235)
    with pytest.raises(ReleasedCodeFails, match="phase frames"):
        released_search(db, query, bad)
    result = search(db, query, SearchOptions.released(seed=bad))
    assert result.seed != first_draw(bad, db.n_windows) and result.seed[1] <= 235
    # without phase the released code uses the first draw as it is
    no_phase = search(db, query, SearchOptions.released(seed=bad, mode="no_phase"))
    assert no_phase.seed == first_draw(bad, db.n_windows)


def test_released_options_refuse_a_query_under_4s():
    db, _ = tie_heavy(3)
    short = synthetic_query(3.5, seed=1, text_dim=TEXT_DIM)
    with pytest.raises(ValueError, match="whole 4 s windows"):
        search(db, short, SearchOptions.released())
    assert len(search(db, short).codes) == short.n_codes  # ours keeps it


def test_released_sets_every_released_switch():
    opts = SearchOptions.released(seed=9, mode="audio_only")
    assert opts.released_differences() == released_values() and opts.seed == 9 and opts.mode == "audio_only"
    assert SearchOptions().released_differences() == {}
    assert SearchOptions.released().seed == 123456  # the released script's np.random.seed
    with pytest.raises(ValueError, match="tie_rank"):
        SearchOptions(tie_rank="dense")
