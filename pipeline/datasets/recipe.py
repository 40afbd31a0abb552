"""What a dataset recipe states, and the registry of recipes (`gesturedb ingest --dataset NAME`)."""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING

from pipeline.datasets.options import IngestOptions
from pipeline.formats.sources import Prepared, TakeSource
from pipeline.motion.joint_maps import JointMap

if TYPE_CHECKING:  # processed imports numpy: the registry stays cheap for the command line's checks
    from pipeline.datasets.processed import ProcessedTake


@dataclass(frozen=True)
class Preset:
    """`ingest --recipe NAME`: the ingest options that build another tool's database of a dataset."""

    name: str
    help: str  # which database it builds, for --help
    # the options it sets (None: left as given); an option given as well must agree
    split_rule: str | None = None
    take_types: tuple[int, ...] | None = None
    rotation_convention: str | None = None

    def options(self) -> dict[str, object]:
        """Option name -> the value it sets (take_types a list, as `--take-types` gives it)."""
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in ("name", "help")}
        if out["take_types"] is not None:
            out["take_types"] = list(out["take_types"])
        return {name: value for name, value in out.items() if value is not None}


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
    presets: tuple[Preset, ...] = ()  # `ingest --recipe NAME` for this dataset
    # the takes are SMPL-X: their skeletons get bone lengths from the model file `ingest --smplx-model` names;
    # this says how to get one (for a message about a skeleton without them). None: the dataset takes none
    smplx_model_help: str | None = None

    def check_split_rule(self, rule: str) -> str:
        """The rule if this dataset has it, else a ValueError listing the ones it has."""
        if rule not in self.split_rules:
            raise ValueError(f"dataset {self.name} has split rule(s) {', '.join(self.split_rules)}, not {rule!r}")
        return rule

    def check_smplx_model(self, path: str | Path) -> Path:
        """The SMPL-X model file, if this dataset reads one and it is there; else a ValueError or
        FileNotFoundError."""
        if self.smplx_model_help is None:
            takers = [name for name, rec in RECIPES.items() if rec.smplx_model_help is not None]
            raise ValueError(f"--smplx-model is for SMPL-X datasets ({', '.join(takers)}), not {self.name}")
        if not Path(path).is_file():
            raise FileNotFoundError(f"SMPL-X model file {path} not found")
        return Path(path)

    def preset(self, name: str) -> Preset:
        """This dataset's `--recipe NAME`, or a ValueError naming the datasets that have one of that name."""
        for preset in self.presets:
            if preset.name == name:
                return preset
        havers = [rec.name for rec in RECIPES.values() if any(p.name == name for p in rec.presets)]
        raise ValueError(f"--recipe {name} is for {' or '.join(havers) or 'no'} folders, not {self.title}")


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
