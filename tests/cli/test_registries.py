"""Registries are the only lists: a dataset recipe or a search choice registered is on the command line, in
its --help and its accepted values, with no change to the command line's code."""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from gesturedb.cli import build_parser
from gesturedb.cli.generate import search_choices
from pipeline.datasets import recipes
from pipeline.datasets.recipe import RECIPES, Preset, Recipe, register
from pipeline.motion.joint_maps import BEAT
from pipeline.search.choices import CHOICES, Choice, register_choice

REPO = Path(__file__).resolve().parents[2]


def _reads_nothing(*_args):
    raise AssertionError("the throwaway recipe is never asked to read a folder")


@pytest.fixture
def throwaway_recipe():
    """A recipe registered beside the real ones for one test, with a split rule and a preset of its own."""
    recipes()  # the real recipes first: the throwaway is one more, not the only one
    rec = register(Recipe(
        name="throwaway", title="Throwaway Corpus", layout="<root>/nothing", joint_map=BEAT, source_fps="60",
        words="none", split_rules=("coinflip",), splits="coinflip: a throwaway rule", prepare=_reads_nothing,
        process=_reads_nothing, detect=lambda root: 0,
        presets=(Preset("throwaway_preset", "a throwaway database", split_rule="coinflip"),)))
    yield rec
    del RECIPES[rec.name]


@pytest.fixture
def throwaway_choices():
    """For one test: a new search switch, and a new value of an existing one (tail)."""
    tail = CHOICES["tail"]
    register_choice(replace(tail, values=(*tail.values, "throwaway_tail")))
    register_choice(Choice("throwaway_rule", ("ours", "theirs"), "a throwaway switch: ours or theirs",
                           released="theirs"))
    yield
    register_choice(tail)
    del CHOICES["throwaway_rule"]


def _subparser(parser: argparse.ArgumentParser, command: str) -> argparse.ArgumentParser:
    return {a.dest: a for a in parser._actions}["command"].choices[command]


def _help(parser: argparse.ArgumentParser, command: str) -> str:
    """A command's --help as one line (argparse wraps it)."""
    return " ".join(_subparser(parser, command).format_help().split())


def _choices(parser: argparse.ArgumentParser, command: str, flag: str) -> list[str]:
    """The values a command's option accepts."""
    action, = [a for a in _subparser(parser, command)._actions if flag in a.option_strings]
    return list(action.choices)


def test_a_registered_recipe_is_a_dataset_split_rule_and_preset_of_ingest_and_schedule(throwaway_recipe):
    parser = build_parser()
    for command in ("ingest", "schedule"):
        text = _help(parser, command)
        assert "throwaway = Throwaway Corpus" in text and "beat = BEAT v0.2.1" in text
        assert "Throwaway Corpus: coinflip: a throwaway rule." in text
        assert "throwaway_preset (throwaway) = --split-rule coinflip, a throwaway database" in text
        assert _choices(parser, command, "--dataset")[-1] == "throwaway"
        assert "coinflip" in _choices(parser, command, "--split-rule")
        assert "throwaway_preset" in _choices(parser, command, "--recipe")
    args = parser.parse_args(["ingest", "src", "--warehouse", "wh", "--dataset", "throwaway", "--split-rule",
                              "coinflip", "--recipe", "throwaway_preset"])
    assert (args.dataset, args.split_rule, args.recipe) == ("throwaway", "coinflip", "throwaway_preset")


def test_a_recipe_no_longer_registered_is_refused(capsys):
    assert "throwaway" not in RECIPES  # the fixture above cleaned up
    with pytest.raises(SystemExit) as exited:
        build_parser().parse_args(["ingest", "src", "--warehouse", "wh", "--dataset", "throwaway"])
    assert exited.value.code == 2
    assert "invalid choice: 'throwaway' (choose from 'beat', 'beat2'" in capsys.readouterr().err


def test_a_registered_search_choice_is_an_option_of_generate(throwaway_choices):
    parser = build_parser()
    text = _help(parser, "generate")
    assert "--throwaway-rule {ours,theirs}" in text
    assert "a throwaway switch: ours or theirs; default: ours, --released: theirs" in text
    assert "--tail {keep,drop,throwaway_tail}" in text
    assert _choices(parser, "generate", "--throwaway-rule") == ["ours", "theirs"]
    assert _choices(parser, "generate", "--tail") == ["keep", "drop", "throwaway_tail"]
    args = parser.parse_args(["generate", "--warehouse", "w", "--audio", "a.wav", "--speaker", "2",
                              "--throwaway-rule", "theirs", "--tail", "throwaway_tail"])
    assert search_choices(args).given == {"mode": "full", "throwaway_rule": "theirs", "tail": "throwaway_tail"}


def test_every_registered_search_choice_is_a_search_options_field_with_its_default():
    from dataclasses import fields

    from pipeline.search.options import SearchOptions

    defaults = {f.name: f.default for f in fields(SearchOptions)}
    assert {name: defaults.get(name) for name in CHOICES} == {name: c.default for name, c in CHOICES.items()}


def test_building_the_parser_reads_no_recipe_module():
    # the recipes import numpy and scipy: a command that needs no dataset (or --help) does not wait for them
    code = ("import sys; from gesturedb.cli import build_parser; build_parser(); "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('numpy', 'scipy', 'prefect', 'torch') "
            "or m.startswith('pipeline.datasets.beat')))")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env,
                          cwd=REPO, check=True)
    assert proc.stdout.strip() == "[]", proc.stdout
