"""The search's inputs and output: the matching database, a query, and what a search returns."""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from pipeline.contract import (
    AUDIO_GROUPS,
    CODES_PER_WINDOW,
    FRAMES_PER_WINDOW,
    PHASE_CHANNELS,
    STEPS_PER_WINDOW,
    UNITS_PER_GROUP,
)
from pipeline.search.taps import window_taps

PHASE_VALUES = 2 * PHASE_CHANNELS  # per frame: 8 phases, then 8 amplitudes
# The arrays of a MatchingDatabase and the dtypes __post_init__ gives them.
_STORED_DTYPES = {"codes": np.int16, "audio_units": np.int16, "text": np.float32, "phase": np.float32,
                  "take_ids": object, "start_s": np.float64, "signatures": np.float32, "code_frequency": np.float64}


@dataclass
class MatchingDatabase:
    """Per 4 s window: codes, units, text contexts, phase and provenance; per code: signature, frequency.

    The arrays must not be mutated after construction: what is derived from them (`position_taps`) is
    built once, on first use, and kept."""

    codes: np.ndarray  # (W, 30) int16
    audio_units: np.ndarray  # (W, 398, 2) int16, values in [0, 320)
    text: np.ndarray  # (W, 30, D) float32, L2-normalised here
    phase: np.ndarray  # (W, 240, 16) float32
    take_ids: np.ndarray  # (W,) object
    start_s: np.ndarray  # (W,) float64
    signatures: np.ndarray  # (n_codes, K) float32
    code_frequency: np.ndarray  # (n_codes,) float64

    def __post_init__(self) -> None:
        self.codes = np.ascontiguousarray(self.codes, dtype=np.int16)
        self.audio_units = np.ascontiguousarray(self.audio_units, dtype=np.int16)
        self.text = normalise_rows(np.asarray(self.text, dtype=np.float32))
        self.phase = np.ascontiguousarray(self.phase, dtype=np.float32)
        self.take_ids = np.asarray(self.take_ids, dtype=object)
        self.start_s = np.asarray(self.start_s, dtype=np.float64)
        self.signatures = np.ascontiguousarray(self.signatures, dtype=np.float32)
        self.code_frequency = np.asarray(self.code_frequency, dtype=np.float64)
        self._validate()

    @classmethod
    def from_stored(cls, **arrays: np.ndarray) -> MatchingDatabase:
        """A database from arrays as a built one holds them (a cache file's): already in their dtypes and
        layout, text already L2-normalised, so not converted or normalised again (normalising twice is not
        exact in float32); shapes and value ranges are still checked."""
        db = cls.__new__(cls)
        for name, dtype in _STORED_DTYPES.items():
            value = arrays[name]
            if name != "take_ids" and (value.dtype != dtype or not value.flags.c_contiguous):
                raise ValueError(f"{name}: stored arrays must be C-contiguous {np.dtype(dtype)}, got {value.dtype}")
            setattr(db, name, value if name != "take_ids" else np.asarray(value, dtype=object))
        db._validate()
        return db

    @property
    def n_windows(self) -> int:
        """Number of 4 s windows."""
        return int(self.codes.shape[0])

    @property
    def n_codes(self) -> int:
        """Codebook size."""
        return int(self.signatures.shape[0])

    @property
    def text_dim(self) -> int:
        """Length of one text-context embedding."""
        return int(self.text.shape[-1])

    @cached_property
    def position_taps(self) -> np.ndarray:
        """(W, 30, 11) int32 audio tap symbols of every code position of every window (built on first use)."""
        return window_taps(self.audio_units)

    def _validate(self) -> None:
        w = self.codes.shape[0] if self.codes.ndim == 2 else -1
        _expect(self.codes, (w, CODES_PER_WINDOW), "codes")
        if w < 1:
            raise ValueError("MatchingDatabase needs at least one window")
        _expect(self.audio_units, (w, STEPS_PER_WINDOW, AUDIO_GROUPS), "audio_units")
        if self.text.ndim != 3 or self.text.shape[:2] != (w, CODES_PER_WINDOW):
            raise ValueError(f"text must be ({w}, {CODES_PER_WINDOW}, D), got {self.text.shape}")
        _expect(self.phase, (w, FRAMES_PER_WINDOW, PHASE_VALUES), "phase")
        _expect(self.take_ids, (w,), "take_ids")
        _expect(self.start_s, (w,), "start_s")
        if self.signatures.ndim != 2 or self.signatures.shape[0] < 1:
            raise ValueError(f"signatures must be (n_codes, K), got {self.signatures.shape}")
        _expect(self.code_frequency, (self.signatures.shape[0],), "code_frequency")
        if self.codes.min() < 0 or self.codes.max() >= self.n_codes:
            raise ValueError(f"codes must lie in [0, {self.n_codes})")
        if self.audio_units.min() < 0 or self.audio_units.max() >= UNITS_PER_GROUP:
            raise ValueError(f"audio_units must lie in [0, {UNITS_PER_GROUP})")


@dataclass
class SearchQuery:
    """New speech: units of its own 4 s windows (last one padded), optional per-code text contexts."""

    audio_units: np.ndarray  # (Wq, 398, 2)
    text: np.ndarray | None  # (Nq, D) or None
    n_codes: int  # Nq <= 30 * Wq

    def __post_init__(self) -> None:
        self.audio_units = np.ascontiguousarray(self.audio_units, dtype=np.int16)
        wq = self.audio_units.shape[0] if self.audio_units.ndim == 3 else -1
        _expect(self.audio_units, (wq, STEPS_PER_WINDOW, AUDIO_GROUPS), "query audio_units")
        if wq < 1:
            raise ValueError("a query needs at least one (padded) 4 s window of units")
        if self.audio_units.min() < 0 or self.audio_units.max() >= UNITS_PER_GROUP:
            raise ValueError(f"query audio_units must lie in [0, {UNITS_PER_GROUP})")
        self.n_codes = int(self.n_codes)
        if not 0 <= self.n_codes <= wq * CODES_PER_WINDOW:
            raise ValueError(f"n_codes must lie in [0, {wq * CODES_PER_WINDOW}] for {wq} windows")
        if self.text is not None:
            self.text = np.asarray(self.text, dtype=np.float32)
            if self.text.ndim != 2 or self.text.shape[0] != self.n_codes:
                raise ValueError(f"query text must be ({self.n_codes}, D), got {self.text.shape}")


@dataclass
class SearchResult:
    """Emitted codes with their database origin, per-step choices and candidates, and what decided them."""

    codes: np.ndarray  # (Nq,) int64, after substitution
    window: np.ndarray  # (Nq,) int64, database window of each output code
    position: np.ndarray  # (Nq,) int64, code position inside that window
    step_choice: np.ndarray  # (n_steps,) str: 'audio' | 'text' | 'random' | 'first'
    audio_candidates: np.ndarray  # (n_steps, 2) int64 (window, position); -1 when not computed
    text_candidates: np.ndarray  # (n_steps, 2) int64 (window, position); -1 when not computed
    step_query_position: np.ndarray  # (n_steps,) int64, query code index q of each step
    # What actually ran: the mode, or e.g. 'audio_only' for a 'full' search without query text.
    ran_as: str = "full"
    tie_rank: str = "min"
    # Where phase picks between the top two of one modality: the second, and whether it was emitted.
    runner_up: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int64))  # (n_steps, 2), -1: none
    picked_runner_up: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))  # (n_steps,)
    # Whether a tie rule decided the audio / text candidate (pipeline.search.ties), and the emitted one.
    audio_tied: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))  # (n_steps,)
    text_tied: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))  # (n_steps,)
    step_tied: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))  # (n_steps,)
    seed: tuple[int, int] | None = None  # first_step='random_seed': (window, unit j) drawn
    # Steps whose selection rule ranked a code with no usable database position first (or in the top 2
    # phase picks from): it was skipped for the best code that has one; the released code emits nothing there.
    skipped_unpositioned: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))  # (n_steps,)


def _expect(array: np.ndarray, shape: tuple[int, ...], name: str) -> None:
    if array.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {array.shape}")


def normalise_rows(x: np.ndarray) -> np.ndarray:
    """L2-normalise along the last axis in float32; all-zero rows stay zero."""
    x = np.asarray(x, dtype=np.float32)
    norm = np.sqrt(np.einsum("...d,...d->...", x, x, dtype=np.float64))
    scale = np.divide(1.0, norm, out=np.zeros_like(norm), where=norm > 0).astype(np.float32)
    return x * scale[..., None]  # float32 throughout: the 16x benchmark database is 1.7 GB of text
