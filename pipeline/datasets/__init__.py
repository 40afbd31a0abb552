"""Dataset recipes, one module per corpus: a folder in its own layout -> takes -> the arrays ingest stores.

`recipe(name)` gives a `Recipe`; its `prepare(root, speakers)` lists the takes of a dataset folder (and the
files that are not takes), its `process(source, options)` reads one, and its `detect(root)` says how surely a
folder is in its layout, so that `detect_recipe(root)` can name the dataset of a folder. Adding a dataset:
write pipeline/datasets/<name>.py (or a package, as beat/) ending in `register(Recipe(...))` and add it to
RECIPE_MODULES. The command line's --dataset, --split-rule and --recipe choices are the registry's.

Importing the package is cheap (no numpy): the recipe modules load on the first `recipes()`.
"""
from __future__ import annotations

import importlib
from pathlib import Path

from pipeline.datasets.recipe import RECIPES, Recipe
from pipeline.errors import DatasetError

RECIPE_MODULES = ("pipeline.datasets.beat", "pipeline.datasets.beat2", "pipeline.datasets.genea2023",
                  "pipeline.datasets.zeggs")


def recipes() -> dict[str, Recipe]:
    """Every registered recipe by name, in RECIPE_MODULES order (each module is named after its dataset)."""
    for module in RECIPE_MODULES:
        importlib.import_module(module)
    order = [m.rsplit(".", 1)[1] for m in RECIPE_MODULES]
    return dict(sorted(RECIPES.items(), key=lambda kv: order.index(kv[0]) if kv[0] in order else len(order)))


def recipe(name: str) -> Recipe:
    """The recipe of one dataset, or a ValueError naming the datasets there are."""
    known = recipes()
    if name not in known:
        raise ValueError(f"unknown dataset {name!r}; datasets are {', '.join(known)}")
    return known[name]


def bone_lengths_help() -> str:
    """How skeletons stored without bone lengths get them (every SMPL-X recipe's `smplx_model_help`), for a
    message about a speaker without positions."""
    return "; ".join(rec.smplx_model_help for rec in recipes().values() if rec.smplx_model_help)


def detection_scores(root: str | Path) -> dict[str, int]:
    """How surely `root` is in each dataset's layout (each recipe's `detect`), by dataset name."""
    root = Path(root)
    return {name: rec.detect(root) for name, rec in recipes().items()}


def detect_recipe(root: str | Path) -> Recipe:
    """The recipe whose layout `root` has: the one that scores highest. A DatasetError (one line, asking for
    --dataset) when no layout fits or two fit equally well."""
    scores = detection_scores(root)
    best = max(scores.values())
    top = [name for name, score in scores.items() if score == best]
    if best > 0 and len(top) == 1:
        return recipe(top[0])
    if best > 0:
        raise DatasetError(root, f"fits the layouts of {' and '.join(top)} equally well: give --dataset "
                                 f"{' or --dataset '.join(top)}")
    raise DatasetError(root, f"cannot tell which dataset this folder is: the layout of none of "
                             f"{', '.join(recipes())} fits it (README, 'Datasets'); give --dataset NAME")


__all__ = ["RECIPE_MODULES", "Recipe", "bone_lengths_help", "detect_recipe", "detection_scores", "recipe", "recipes"]
