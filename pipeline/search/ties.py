"""How often a tie rule, not the distances, decided a search step.

A step's candidate (or, where phase picks between the top two of one modality, its candidate pair) was
decided by a tie rule when another usable code could have scored as well under some order of equal
distances: its smallest possible combined score is at most the largest the chosen one could have had.
Under 'min' and 'average' ranks no order is involved, so that is simply a combined-score tie broken by
the final selection rule; under 'argsort' and 'stable' it also counts the steps the sort order of equal
distances decided.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def decided_by_tie(low: np.ndarray, high: np.ndarray, allowed: np.ndarray, chosen: np.ndarray) -> bool:
    """True when a usable code outside `chosen` could score at most what a chosen one could (a tie decided)."""
    if len(chosen) == 0:
        return False
    # every chosen code is usable and has low <= high <= the worst chosen high: count the others past them
    return int(np.count_nonzero((low <= high[chosen].max()) & allowed)) > len(chosen)


@dataclass(frozen=True)
class TieSummary:
    """Counts over one search (or several, added up): steps, and steps a tie rule decided."""

    tie_rank: str
    steps: int
    decided: int  # steps whose emitted candidate was decided by a tie
    audio_steps: int  # steps that had an audio candidate
    audio_tied: int
    text_steps: int
    text_tied: int

    def __add__(self, other: TieSummary) -> TieSummary:
        """Pool two summaries of the same tie rule."""
        if other.tie_rank != self.tie_rank:
            raise ValueError(f"cannot pool tie summaries of {self.tie_rank!r} and {other.tie_rank!r}")
        return TieSummary(self.tie_rank, *(getattr(self, f) + getattr(other, f) for f in _COUNTS))

    @property
    def decided_fraction(self) -> float:
        """Share of steps a tie decided (0 for an empty search)."""
        return self.decided / self.steps if self.steps else 0.0

    def line(self) -> str:
        """One human-readable line."""
        def pct(a: int, b: int) -> str:
            return f"{a}/{b} ({100 * a / b:.0f}%)" if b else "0/0"

        return (f"ties ({self.tie_rank} ranks) decided {pct(self.decided, self.steps)} steps; audio candidate "
                f"{pct(self.audio_tied, self.audio_steps)}, text candidate {pct(self.text_tied, self.text_steps)}")


_COUNTS = ("steps", "decided", "audio_steps", "audio_tied", "text_steps", "text_tied")


def tie_summary(result) -> TieSummary:
    """Count the steps of a SearchResult that a tie rule decided."""
    has_audio = result.audio_candidates[:, 0] >= 0
    has_text = result.text_candidates[:, 0] >= 0
    return TieSummary(
        tie_rank=result.tie_rank, steps=len(result.step_choice), decided=int(np.sum(result.step_tied)),
        audio_steps=int(has_audio.sum()), audio_tied=int(np.sum(result.audio_tied & has_audio)),
        text_steps=int(has_text.sum()), text_tied=int(np.sum(result.text_tied & has_text)),
    )
