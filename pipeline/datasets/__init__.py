"""Dataset recipes, one module per corpus: a folder in its own layout -> takes -> the arrays ingest stores.

`recipe(name)` gives a `Recipe`; its `prepare(root, speakers)` lists the takes of a dataset folder and its
`process(source, options)` reads one. Adding a dataset: write pipeline/datasets/<name>.py ending in
`register(Recipe(...))` and add it to RECIPE_MODULES.
"""
from __future__ import annotations

import importlib

from pipeline.datasets.recipe import RECIPES, Recipe

RECIPE_MODULES = ("pipeline.datasets.beat", "pipeline.datasets.beat2", "pipeline.datasets.genea2023",
                  "pipeline.datasets.zeggs")


def recipes() -> dict[str, Recipe]:
    """Every registered recipe by name, in RECIPE_MODULES order."""
    for module in RECIPE_MODULES:
        importlib.import_module(module)
    return RECIPES


def recipe(name: str) -> Recipe:
    """The recipe of one dataset, or a ValueError naming the datasets there are."""
    known = recipes()
    if name not in known:
        raise ValueError(f"unknown dataset {name!r}; datasets are {', '.join(known)}")
    return known[name]


__all__ = ["RECIPE_MODULES", "Recipe", "recipe", "recipes"]
