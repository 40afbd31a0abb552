"""The search's switches: which terms, which baseline, which tie rule, and each released-code behaviour.

Every place where QPGesture's released code (GestureKNN.py, CodeKNN) behaves differently from our default is
one field here, so `SearchOptions.released()` reproduces the released search and any single difference can
be switched on its own. The module docstring of pipeline.search.qpgesture lists what each one changes; the
named ones (mode, tie_rank and the released switches) are the registry of pipeline.search.choices.
`SearchChoices` is what a generation asks for before its database is loaded.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline.contract import CODES_PER_WINDOW

# MODES and TIE_RULES: the values of two choices, as the search and the benchmarks import them from here
from pipeline.search.choices import CHOICES, MODES, RELEASED_SEED, TIE_RULES, released_values  # noqa: F401


@dataclass
class SearchOptions:
    """Search switches: step size, rarity weight, terms, baseline mode, control mask, ties, released behaviours."""

    step_codes: int = 4
    rarity_weight: float = 0.05
    use_text: bool = True
    use_phase: bool = True
    mode: str = CHOICES["mode"].default  # each named choice's values and meaning: pipeline.search.choices
    window_mask: np.ndarray | None = None  # (W,) bool, True = usable
    substitutions: dict[int, int] = field(default_factory=dict)  # applied to emitted codes only
    seed: int = 0  # mode='random', first_step='random_seed' and no_phase_rule='coin' draw from it
    tie_rank: str = CHOICES["tie_rank"].default
    phase_index: str = CHOICES["phase_index"].default
    step_grid: str = CHOICES["step_grid"].default
    tail: str = CHOICES["tail"].default
    first_step: str = CHOICES["first_step"].default
    previous_code: str = CHOICES["previous_code"].default
    no_phase_rule: str = CHOICES["no_phase_rule"].default

    def __post_init__(self) -> None:
        for name, choice in CHOICES.items():
            choice.check(getattr(self, name))
        if not 1 <= int(self.step_codes) < CODES_PER_WINDOW:
            raise ValueError(f"step_codes must lie in [1, {CODES_PER_WINDOW - 1}]")
        self.step_codes = int(self.step_codes)

    @classmethod
    def released(cls, seed: int = RELEASED_SEED, **overrides) -> SearchOptions:
        """Every released-code behaviour at once (argsort ties included); `overrides` set other fields."""
        return cls(**{**released_values(), "seed": seed, **overrides})

    def released_differences(self) -> dict[str, str]:
        """The switches set to the released code's behaviour (name -> value)."""
        return {name: value for name, value in released_values().items() if getattr(self, name) == value}


@dataclass(frozen=True)
class SearchChoices:
    """The search as a generation asks for it: the released behaviours at once, named choices over them, a seed."""

    released: bool = False  # every released-code behaviour (SearchOptions.released), argsort ties included
    given: dict[str, str] = field(default_factory=dict)  # choice name -> value (pipeline.search.choices)
    seed: int | None = None  # None: 0, or the released script's RELEASED_SEED with `released`

    def __post_init__(self) -> None:
        unknown = set(self.given) - set(CHOICES)
        if unknown:
            raise ValueError(f"unknown search choices {sorted(unknown)}; choose from {sorted(CHOICES)}")

    def options(self, **fields) -> SearchOptions:
        """The SearchOptions of these choices; `fields` set the others (window_mask, substitutions, ...)."""
        seed = self.seed if self.seed is not None else RELEASED_SEED if self.released else 0
        chosen = {**(released_values() if self.released else {}), **self.given}
        return SearchOptions(seed=seed, **chosen, **fields)
