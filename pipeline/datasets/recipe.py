"""What a dataset recipe states, and the registry of recipes (`gesturedb ingest --dataset NAME`)."""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from pipeline.datasets.take import IngestOptions, ProcessedTake
from pipeline.formats.sources import Prepared, TakeSource
from pipeline.motion.joint_maps import JointMap


@dataclass(frozen=True)
class Recipe:
    """One dataset: its layout, joint map, frame rate, words source and split rules, and how to read a take."""

    name: str
    title: str
    layout: str  # the folder layout `prepare` reads, for --help and the README
    joint_map: JointMap
    source_fps: str  # the motion's own rate (ingest resamples to the contract's 60 fps)
    words: str  # where a take's words come from
    split_rules: tuple[str, ...]  # the first is the default; each described in `splits`
    splits: str
    # a dataset folder -> its takes (sorted) and the files that are not takes; a folder not in this layout
    # (or metadata that does not say what it must) raises a DatasetError or FileNotFoundError in one line
    prepare: Callable[[Path, set[int] | None], Prepared]
    process: Callable[[TakeSource, IngestOptions], ProcessedTake]  # one take -> its arrays, or an InputError
    # how surely a folder is in this layout, looking only at its top (cheap): 0 not at all, 1 its files are
    # named as this dataset names them, 2 it holds the dataset's own marker (a metadata file, a folder name)
    detect: Callable[[Path], int]
    # a take id -> its take type (BEAT names: the <type> digit, 0 English speech, 1 English conversation, ...),
    # what `ingest --take-types` filters on; None: the dataset's names carry no type
    take_type: Callable[[str], int | None] | None = None

    def check_split_rule(self, rule: str) -> str:
        """The rule if this dataset has it, else a ValueError listing the ones it has."""
        if rule not in self.split_rules:
            raise ValueError(f"dataset {self.name} has split rule(s) {', '.join(self.split_rules)}, not {rule!r}")
        return rule


def keep_take_types(rec: Recipe, found: Prepared, take_types: list[int] | None) -> Prepared:
    """`found` with only the takes of these types (all when None); ValueError for a dataset without types."""
    if take_types is None:
        return found
    if rec.take_type is None:
        raise ValueError(f"--take-types filters on BEAT take names' type digit; {rec.title} takes have none")
    from dataclasses import replace

    wanted = {int(t) for t in take_types}
    return replace(found, takes=[t for t in found.takes if rec.take_type(t.take_id) in wanted])


RECIPES: dict[str, Recipe] = {}


def register(recipe: Recipe) -> Recipe:
    """Add a recipe to the registry (each module in pipeline/datasets registers its own at import)."""
    RECIPES[recipe.name] = recipe
    return recipe
