"""What discrete audio units say about speech: codebook use, and purity / mutual information with phones.

Pure functions over integer arrays. Phone labels come from a TextGrid `phones` tier and are sampled at
the unit steps (100 Hz): step t of window w sees samples [64000 w + 160 t, + 465), and takes the phone
under the middle of that span. Stress digits are folded (AH0, AH1 -> AH) and silence ("") is a label of
its own, as in HuBERT's phone purity and PNMI.
"""
from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from pipeline.contract import AUDIO_HOP, AUDIO_RECEPTIVE_FIELD, SAMPLE_RATE, STEPS_PER_WINDOW, WINDOW_SAMPLES

SILENCE = "sil"
_STRESS = re.compile(r"\d+$")


def usage_and_perplexity(units: np.ndarray, n_units: int) -> tuple[int, float]:
    """(distinct units used, perplexity exp(entropy) of their frequencies) of a 1-D unit sequence."""
    units = np.asarray(units).ravel()
    if units.size == 0:
        raise ValueError("no units to count")
    if units.min() < 0 or units.max() >= n_units:
        raise ValueError(f"units must lie in [0, {n_units}), got [{units.min()}, {units.max()}]")
    counts = np.bincount(units, minlength=n_units)
    p = counts[counts > 0] / units.size
    return int((counts > 0).sum()), float(np.exp(-(p * np.log(p)).sum()))


def fold_phone(label: str) -> str:
    """ARPAbet label without its stress digit, silence ("" or sil/sp) as SILENCE."""
    label = _STRESS.sub("", label.strip()).upper()
    return SILENCE if label in ("", "SIL", "SP", "SPN") else label


def step_times(n_samples: int) -> np.ndarray:
    """(W*398,) seconds of the middle of each unit step's receptive field, window by window."""
    n_windows = max(1, -(-n_samples // WINDOW_SAMPLES))
    starts = WINDOW_SAMPLES * np.arange(n_windows)[:, None] + AUDIO_HOP * np.arange(STEPS_PER_WINDOW)
    return ((starts + AUDIO_RECEPTIVE_FIELD / 2) / SAMPLE_RATE).ravel()


def labels_at(times: np.ndarray, starts: np.ndarray, ends: np.ndarray, labels: list[str]) -> np.ndarray:
    """The folded label of the interval holding each time; None where no interval does (past the tier)."""
    starts, ends = np.asarray(starts, dtype=np.float64), np.asarray(ends, dtype=np.float64)
    if not len(starts):
        return np.full(len(times), None, dtype=object)
    order = np.argsort(starts, kind="stable")
    starts, ends = starts[order], ends[order]
    folded = np.array([fold_phone(labels[i]) for i in order] + [None], dtype=object)
    at = np.searchsorted(starts, times, side="right") - 1
    inside = (at >= 0) & (times < ends[np.clip(at, 0, None)])
    # gaps between intervals are silence, as the contiguous TextGrid tiers write them
    out = np.where(inside, folded[np.clip(at, 0, None)], SILENCE)
    out[times >= ends.max()] = None
    return out


def _contingency(units: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """(distinct units, distinct labels) co-occurrence counts."""
    _, u = np.unique(np.asarray(units), return_inverse=True)
    _, lab = np.unique(np.asarray(labels).astype(str), return_inverse=True)
    table = np.zeros((u.max() + 1, lab.max() + 1), dtype=np.int64)
    np.add.at(table, (u.ravel(), lab.ravel()), 1)
    return table


@dataclass(frozen=True)
class PhoneScores:
    """How well units predict phones: purity, mutual information, and its share of the phone entropy."""

    purity: float  # share of steps whose phone is the most common phone of their unit
    mutual_information_bits: float  # I(unit; phone), plug-in estimate
    phone_entropy_bits: float  # H(phone)
    pnmi: float  # I / H(phone): HuBERT's phone-normalised mutual information
    chance_mi_bits: float  # I(unit; phone) with the phones moved half the sequence away: the estimator's bias
    n_steps: int


def _mi_bits(table: np.ndarray) -> tuple[float, float]:
    """(I(row; column), H(column)) in bits of a contingency table."""
    n = table.sum()
    p = table / n
    pu, pl = p.sum(1, keepdims=True), p.sum(0, keepdims=True)
    nz = p > 0
    mi = float((p[nz] * np.log2(p[nz] / (pu @ pl)[nz])).sum())
    pl = pl[pl > 0]
    return max(mi, 0.0), float(-(pl * np.log2(pl)).sum())


def phone_scores(units: np.ndarray, labels: np.ndarray) -> PhoneScores:
    """Purity and mutual information of paired step arrays (steps without a label, None, are dropped)."""
    units, labels = np.asarray(units).ravel(), np.asarray(labels, dtype=object).ravel()
    if units.shape != labels.shape:
        raise ValueError(f"units and labels must pair up step by step, got {units.shape} and {labels.shape}")
    keep = np.array([lab is not None for lab in labels], dtype=bool)
    units, labels = units[keep], labels[keep].astype(str)
    if units.size < 2:
        raise ValueError(f"only {units.size} labelled steps: nothing to score")
    table = _contingency(units, labels)
    mi, h = _mi_bits(table)
    chance, _ = _mi_bits(_contingency(units, np.roll(labels, units.size // 2)))
    purity = float(table.max(1).sum() / units.size)
    return PhoneScores(purity, mi, h, mi / h if h > 0 else 0.0, chance, int(units.size))
