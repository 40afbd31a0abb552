"""Audio tap symbols: the 11 vq-wav2vec units around a code position that the audio term compares.

A code position p of a 4 s window reads the units at int(p * 398 / 30) + TAP_OFFSETS (0, +-13, ..., +-66),
zero beyond the window, each unit pair as one symbol g0 * 320 + g1 ("combine" mode), as QPGesture's
load_db_codebook / wavvq_distances build them.
"""
from __future__ import annotations

import numpy as np

from pipeline.contract import CODES_PER_WINDOW, N_TAPS, STEPS_PER_WINDOW, TAP_OFFSETS, UNITS_PER_GROUP


def positions_per_window(step_codes: int = 4) -> int:
    """Database code positions per window: 0 .. 29 - step_codes (26 for 4 codes, as QPGesture scans)."""
    return CODES_PER_WINDOW - step_codes


def _unit_index(code_position: np.ndarray) -> np.ndarray:
    return (np.asarray(code_position) * STEPS_PER_WINDOW) // CODES_PER_WINDOW


def _window_symbols(audio_units: np.ndarray) -> np.ndarray:
    """(W, 398) symbols g0 * 320 + g1 framed by TAP_REACH taps' worth of zero padding."""
    sym = audio_units[..., 0].astype(np.int32) * UNITS_PER_GROUP + audio_units[..., 1]
    pad = int(TAP_OFFSETS[-1])
    return np.pad(sym, ((0, 0), (pad, pad)))


def _taps_at(audio_units: np.ndarray, windows: np.ndarray, code_positions: np.ndarray) -> np.ndarray:
    padded = _window_symbols(audio_units)
    columns = _unit_index(code_positions)[:, None] + TAP_OFFSETS[None, :] + int(TAP_OFFSETS[-1])
    return padded[np.asarray(windows)[:, None], columns]


def query_taps(audio_units: np.ndarray, n_codes: int | None = None) -> np.ndarray:
    """(Nq, 11) int32 tap symbols of every query code q (window q // 30, position q % 30)."""
    audio_units = np.asarray(audio_units)
    n = audio_units.shape[0] * CODES_PER_WINDOW if n_codes is None else int(n_codes)
    q = np.arange(n)
    return _taps_at(audio_units, q // CODES_PER_WINDOW, q % CODES_PER_WINDOW)


def window_taps(audio_units: np.ndarray) -> np.ndarray:
    """(W, 30, 11) int32 tap symbols of every code position of every database window."""
    return query_taps(audio_units).reshape(len(audio_units), CODES_PER_WINDOW, N_TAPS)
