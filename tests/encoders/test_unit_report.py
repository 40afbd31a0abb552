"""Unit usage, perplexity, phone purity and mutual information against values worked out by hand."""
from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.encoders.unit_report import (
    SILENCE,
    fold_phone,
    labels_at,
    phone_scores,
    step_times,
    usage_and_perplexity,
)


def test_usage_and_perplexity_by_hand():
    assert usage_and_perplexity(np.array([0, 0, 1, 1]), 320) == (2, pytest.approx(2.0))
    assert usage_and_perplexity(np.array([3, 1, 2, 0]), 320) == (4, pytest.approx(4.0))
    # H = -(3/4 ln 3/4 + 1/4 ln 1/4) = 0.562335 nats
    assert usage_and_perplexity(np.array([5, 5, 5, 7]), 320) == (2, pytest.approx(math.exp(0.5623351446)))
    with pytest.raises(ValueError, match=r"\[0, 320\)"):
        usage_and_perplexity(np.array([0, 320]), 320)


def test_purity_and_mutual_information_by_hand():
    # units 0 0 1 1 1 2 against phones a a a b b c:
    #   purity = (2 + 2 + 1) / 6
    #   I = 1/3 log2 2 + 1/6 log2 (2/3) + 1/3 log2 2 + 1/6 log2 6 = 2/3 + 1/6 log2 4 = 1 bit
    #   H(phone) = 1/2 log2 2 + 1/3 log2 3 + 1/6 log2 6 = 1.459148 bits
    scores = phone_scores(np.array([0, 0, 1, 1, 1, 2]), np.array(["a", "a", "a", "b", "b", "c"], dtype=object))
    assert scores.purity == pytest.approx(5 / 6)
    assert scores.mutual_information_bits == pytest.approx(1.0)
    assert scores.phone_entropy_bits == pytest.approx(1.4591479170)
    assert scores.pnmi == pytest.approx(1.0 / 1.4591479170)
    assert scores.n_steps == 6


def test_units_that_are_the_phones_carry_all_their_entropy_and_constant_units_none():
    rng = np.random.default_rng(0)
    phones = rng.choice(np.array(["AA", "IY", "S", SILENCE], dtype=object), size=4000, p=[0.4, 0.3, 0.2, 0.1])
    codes = np.searchsorted(np.array(["AA", "IY", "S", SILENCE]), phones.astype(str))
    perfect = phone_scores(codes, phones)
    entropy = -sum(p * math.log2(p) for p in (0.4, 0.3, 0.2, 0.1))  # 1.846 bits
    assert perfect.purity == 1.0 and perfect.pnmi == pytest.approx(1.0)
    assert perfect.mutual_information_bits == pytest.approx(entropy, abs=0.03)
    assert perfect.chance_mi_bits < 0.01  # moving the labels away destroys the dependence
    constant = phone_scores(np.zeros(4000, dtype=int), phones)
    assert constant.mutual_information_bits == pytest.approx(0.0, abs=1e-12)
    assert constant.purity == pytest.approx(np.mean(phones == "AA"))


def test_unlabelled_steps_are_dropped_and_shapes_must_match():
    scores = phone_scores(np.array([0, 1, 1, 9]), np.array(["a", "b", "b", None], dtype=object))
    assert scores.n_steps == 3 and scores.purity == 1.0
    with pytest.raises(ValueError, match="pair up"):
        phone_scores(np.array([0, 1]), np.array(["a"], dtype=object))


def test_phones_are_folded_and_sampled_at_the_middle_of_each_step():
    assert [fold_phone(p) for p in ("AH0", "er1 ", "", "sp", "T")] == ["AH", "ER", SILENCE, SILENCE, "T"]
    # step t of window w covers samples [64000 w + 160 t, + 465): its middle is 232.5 samples in
    times = step_times(64001)
    assert times.shape == (2 * 398,)
    assert times[0] == pytest.approx(232.5 / 16000) and times[1] - times[0] == pytest.approx(0.01)
    assert times[398] == pytest.approx((64000 + 232.5) / 16000)
    got = labels_at(np.array([0.05, 0.15, 0.25, 0.35, 0.42]), np.array([0.2, 0.1, 0.0, 0.4]),
                    np.array([0.3, 0.2, 0.1, 0.45]), ["T", "AH0", "", "S"])
    assert list(got) == [SILENCE, "AH", "T", SILENCE, "S"]  # 0.35 falls in a gap: silence
    assert list(labels_at(np.array([0.5]), np.array([0.0]), np.array([0.45]), ["S"])) == [None]  # past the tier
