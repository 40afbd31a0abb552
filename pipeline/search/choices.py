"""The search's named choices, a registry: each sets one SearchOptions field to one of its values.

A choice states its values (ours, the default, first), what they do and, for a behaviour of QPGesture's
released code, the value that reproduces it (`SearchOptions.released()` takes every one). `gesturedb generate`
makes one option of each, so a choice registered here is on the command line with its values and help.
A new released behaviour is a SearchOptions field and a `register_choice` here.

Nothing heavy is imported: the command line reads the registry while it builds its parser.
"""
from __future__ import annotations

from dataclasses import dataclass

MODES = ("full", "audio_only", "text_only", "no_phase", "random")
# The released script seeds numpy's global generator with this before it draws anything (SearchOptions.released).
RELEASED_SEED = 123456
TIE_RULES = ("min", "average", "argsort", "stable")


@dataclass(frozen=True)
class Choice:
    """One named choice of the search: the SearchOptions field it sets, its values and what they do."""

    name: str  # the SearchOptions field
    values: tuple[str, ...]  # ours, the default, first
    help: str  # what it decides and what each value does (not the default: that is values[0])
    released: str | None = None  # the value of QPGesture's released code; None: not a released behaviour

    def __post_init__(self) -> None:
        if not self.values:
            raise ValueError(f"search choice {self.name} has no values")
        if self.released is not None and self.released not in self.values:
            raise ValueError(f"search choice {self.name}: released value {self.released!r} is not one of "
                             f"{self.values}")

    @property
    def default(self) -> str:
        """Ours: the first value."""
        return self.values[0]

    def check(self, value: str) -> str:
        """The value if it is one of this choice's, else a ValueError naming them."""
        if value not in self.values:
            raise ValueError(f"{self.name} must be one of {self.values}, got {value!r}")
        return value


CHOICES: dict[str, Choice] = {}


def register_choice(choice: Choice) -> Choice:
    """Add a choice to the registry (or replace the one of its name)."""
    CHOICES[choice.name] = choice
    return choice


def released_values() -> dict[str, str]:
    """Choice name -> the released code's value, of every choice that has one (tie_rank included)."""
    return {name: choice.released for name, choice in CHOICES.items() if choice.released is not None}


register_choice(Choice(
    "mode", MODES,
    "the search: full (QPGesture), or an ablation: audio_only, text_only, no_phase, random (random windows)"))
register_choice(Choice(
    "tie_rank", TIE_RULES,
    "ranks of equal distances: min (equal distances share the smallest rank, so the other term decides), "
    "average, argsort (the released code's argsort of argsort by numpy 1.19's unstable sort, "
    "pipeline.search.released_argsort: the same on every CPU) or stable (lower code id first)",
    released="argsort"))
register_choice(Choice(
    "phase_index", ("true_frame", "released"),
    "where a candidate's phase is read: true_frame (its true frame 8p) or released (the released "
    "int(u / 398 * 240) frame lookups)", released="released"))
register_choice(Choice(
    "step_grid", ("global", "per_window"),
    "global (one step grid over the query) or per_window (the grid restarted in every 4 s query window)",
    released="per_window"))
register_choice(Choice(
    "tail", ("keep", "drop"),
    "keep (a partial last window is searched too) or drop (whole 4 s query windows only)", released="drop"))
register_choice(Choice(
    "first_step", ("no_previous", "random_seed"),
    "no_previous (no previous code at the start) or random_seed (a random database code and its phase)",
    released="random_seed"))
register_choice(Choice(
    "previous_code", ("excluded", "ranked_last"),
    "excluded (the previous code is not chosen again) or ranked_last (L2 = inf: ranked last, still a candidate)",
    released="ranked_last"))
register_choice(Choice(
    "no_phase_rule", ("score", "coin"),
    "mode no_phase: score (the better-scored candidate) or coin (the best pose+audio+text code, a coin flip "
    "between audio and text)", released="coin"))
