"""Where the search's steps fall on the query, how the released code starts, and where phase is read.

Our default walks one grid of `step_codes`-code steps over the whole query and keeps a partial last
window; the released code restarts the grid in every 4 s query window (8 steps of 4 codes, the last
one cut from 4 codes to 2) and searches whole windows only. The released code seeds its first step
with a random database code and the phase of 8 frames, and looks phase up at int(u / 398 * 240) for
an audio candidate found at unit u and at int(8p / 398 * 240) for a text candidate at code p.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.contract import CODES_PER_WINDOW, FRAMES_PER_CODE, FRAMES_PER_WINDOW, STEPS_PER_WINDOW

JUNCTION_LONG = 5  # frames of one side of the phase junction (and the previous output's tail kept)
JUNCTION_SHORT = 3
# The released seed: a unit index j in [0, 398 - 8), read as code j // 30 and as phase frames j .. j + 7.
SEED_UNITS = STEPS_PER_WINDOW - FRAMES_PER_CODE


def step_grid(n_codes: int, step_codes: int, grid: str = "global", tail: str = "keep"
              ) -> tuple[np.ndarray, np.ndarray, int]:
    """(first query code of each step, codes each step emits, output length) for a query of n_codes."""
    n_out = n_codes
    if tail == "drop":
        n_out = CODES_PER_WINDOW * (n_codes // CODES_PER_WINDOW)
        if n_out == 0:
            raise ValueError(f"tail='drop' (the released code) searches whole 4 s windows only; this query has "
                             f"{n_codes} codes, fewer than one window's {CODES_PER_WINDOW}")
    if grid == "global":
        q = np.arange(0, n_out, step_codes, dtype=np.int64)
        return q, np.minimum(step_codes, n_out - q), n_out
    within = np.arange(0, CODES_PER_WINDOW, step_codes, dtype=np.int64)
    n_windows = -(-n_out // CODES_PER_WINDOW)
    q = (np.arange(n_windows, dtype=np.int64)[:, None] * CODES_PER_WINDOW + within).ravel()
    q = q[q < n_out]
    # a step stops at its window's end (released: 32 codes searched, 30 kept) and at the query's
    k = np.minimum(np.minimum(step_codes, CODES_PER_WINDOW - q % CODES_PER_WINDOW), n_out - q)
    return q, k, n_out


def phase_start(position: int, modality: str, rule: str) -> int:
    """First phase frame of a candidate at code `position`: its true frame 8p, or the released lookup."""
    if rule == "true_frame":
        return FRAMES_PER_CODE * position
    if modality == "audio":  # released: the unit index it scanned, read as if it were a fraction of 398 frames
        unit = position * STEPS_PER_WINDOW // CODES_PER_WINDOW
        return int(unit / STEPS_PER_WINDOW * FRAMES_PER_WINDOW)
    return int(FRAMES_PER_CODE * position / STEPS_PER_WINDOW * FRAMES_PER_WINDOW)  # a frame read as a unit


def continuation_tail(phase: np.ndarray, window: int, start: int, step_codes: int) -> np.ndarray:
    """The last JUNCTION_LONG phase frames of the step_codes-code continuation whose phase starts at `start`."""
    end = start + FRAMES_PER_CODE * step_codes
    return phase[window, end - JUNCTION_LONG:end]


@dataclass
class Seed:
    """The released first step's stand-in for a previous output: a database code and 5 phase frames."""

    window: int
    unit: int  # j, drawn in [0, 390)
    code: int
    tail: np.ndarray | None  # (5, 16), None where the search uses no phase


def released_seed(codes: np.ndarray, phase: np.ndarray, usable: np.ndarray, rs: np.random.RandomState,
                  need_phase: bool) -> Seed:
    """Draw the released seed: window, then unit j; code j // 30 and phase frames j .. j + 7 of that window.

    The released code reads frames j .. j + 7 of a 240-frame window with j up to 389, and fails where
    fewer than 5 of them exist (j > 235); here such a draw is drawn again.
    """
    windows = np.flatnonzero(usable)
    while True:
        w = int(windows[rs.randint(0, len(windows))])
        j = int(rs.randint(0, SEED_UNITS))
        frames = phase[w, j:j + FRAMES_PER_CODE]
        if not need_phase or len(frames) >= JUNCTION_LONG:
            break
    return Seed(w, j, int(codes[w, j // CODES_PER_WINDOW]), frames[-JUNCTION_LONG:] if need_phase else None)
