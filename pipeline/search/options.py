"""The search's switches: which terms, which baseline, which tie rule, and each released-code behaviour.

Every place where QPGesture's released code (GestureKNN.py, CodeKNN) behaves differently from our default is
one field here, so `SearchOptions.released()` reproduces the released search and any single difference can
be switched on its own. The module docstring of pipeline.search.qpgesture lists what each one changes.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline.contract import CODES_PER_WINDOW

MODES = ("full", "audio_only", "text_only", "no_phase", "random")
TIE_RULES = ("min", "average", "argsort", "stable")
PHASE_INDEXES = ("true_frame", "released")
STEP_GRIDS = ("global", "per_window")
TAILS = ("keep", "drop")
FIRST_STEPS = ("no_previous", "random_seed")
PREVIOUS_CODES = ("excluded", "ranked_last")
NO_PHASE_RULES = ("score", "coin")
# The released script seeds numpy's global generator with this before it draws anything.
RELEASED_SEED = 123456

_CHOICES = {
    "mode": MODES, "tie_rank": TIE_RULES, "phase_index": PHASE_INDEXES, "step_grid": STEP_GRIDS,
    "tail": TAILS, "first_step": FIRST_STEPS, "previous_code": PREVIOUS_CODES, "no_phase_rule": NO_PHASE_RULES,
}
# The value of each switch that reproduces the released code (tie_rank included).
RELEASED = {
    "tie_rank": "argsort", "phase_index": "released", "step_grid": "per_window", "tail": "drop",
    "first_step": "random_seed", "previous_code": "ranked_last", "no_phase_rule": "coin",
}


@dataclass
class SearchOptions:
    """Search switches: step size, rarity weight, terms, baseline mode, control mask, ties, released behaviours."""

    step_codes: int = 4
    rarity_weight: float = 0.05
    use_text: bool = True
    use_phase: bool = True
    mode: str = "full"  # 'full' | 'audio_only' | 'text_only' | 'no_phase' | 'random'
    window_mask: np.ndarray | None = None  # (W,) bool, True = usable
    substitutions: dict[int, int] = field(default_factory=dict)  # applied to emitted codes only
    seed: int = 0  # mode='random', first_step='random_seed' and no_phase_rule='coin' draw from it
    # How equal distances rank: 'min' (equal rank, the smallest), 'average', 'argsort' (released:
    # argsort of argsort by numpy 1.19's default sort, pipeline.search.released_argsort) or 'stable'
    # (lower code id first).
    tie_rank: str = "min"
    phase_index: str = "true_frame"  # 'released': the released int(u / 398 * 240) frame lookups
    step_grid: str = "global"  # 'per_window': restart the grid in every 4 s query window (released)
    tail: str = "keep"  # 'drop': search whole 4 s query windows only (released)
    first_step: str = "no_previous"  # 'random_seed': a random database code and its phase (released)
    previous_code: str = "excluded"  # 'ranked_last': L2 = inf, still a candidate (released)
    no_phase_rule: str = "score"  # 'coin': best pose+audio+text code, coin flip audio/text (released)

    def __post_init__(self) -> None:
        for name, allowed in _CHOICES.items():
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} must be one of {allowed}, got {getattr(self, name)!r}")
        if not 1 <= int(self.step_codes) < CODES_PER_WINDOW:
            raise ValueError(f"step_codes must lie in [1, {CODES_PER_WINDOW - 1}]")
        self.step_codes = int(self.step_codes)

    @classmethod
    def released(cls, seed: int = RELEASED_SEED, **overrides) -> SearchOptions:
        """Every released-code behaviour at once (argsort ties included); `overrides` set other fields."""
        return cls(**{**RELEASED, "seed": seed, **overrides})

    def released_differences(self) -> dict[str, str]:
        """The switches set to the released code's behaviour (name -> value)."""
        return {name: value for name, value in RELEASED.items() if getattr(self, name) == value}
