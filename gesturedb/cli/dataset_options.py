"""The dataset options of `gesturedb ingest` and `gesturedb schedule`, from the recipe registry.

--dataset, --split-rule and --recipe offer what the recipes (pipeline.datasets) register, and their help is
written from the recipes' titles, split rules and presets; --overlap and --rotation-convention are
IngestOptions' own. A recipe registered is on the command line without a change here.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from gesturedb.cli.registry_options import RegistryOption
from pipeline.datasets.options import OVERLAP_RULES, ROTATION_CONVENTIONS, IngestOptions
from pipeline.datasets.recipe import Recipe

DEFAULTS = IngestOptions()  # the defaults of the options that change a take's rows


def dataset_names() -> list[str]:
    """Every registered recipe's name."""
    from pipeline.datasets import recipes

    return list(recipes())


def split_rule_names() -> list[str]:
    """Every recipe's split rules, each once, in recipe order."""
    from pipeline.datasets import recipes

    return list(dict.fromkeys(rule for rec in recipes().values() for rule in rec.split_rules))


def preset_names() -> list[str]:
    """Every recipe's `--recipe` presets, each name once."""
    from pipeline.datasets import recipes

    return list(dict.fromkeys(p.name for rec in recipes().values() for p in rec.presets))


def _dataset_help() -> str:
    from pipeline.datasets import recipes

    layouts = ", ".join(f"{name} = {rec.title}" for name, rec in recipes().items())
    return (f"the folder's layout: {layouts} (README: Datasets); default: detected from the folder (a folder "
            "that fits none, or two, asks for --dataset)")


def _split_rule_help() -> str:
    from pipeline.datasets import recipes

    rules = " ".join(f"{rec.title}: {rec.splits}." for rec in recipes().values())
    return f"default: the dataset's own (its first). {rules}"


def _preset_help() -> str:
    from pipeline.datasets import recipes

    presets = [f"{p.name} ({rec.name}) = {flags(p.options())}, {p.help}"
               for rec in recipes().values() for p in rec.presets]
    return f"a preset over these options: {'; '.join(presets)}; an option given as well must agree with it"


def flags(options: dict[str, object]) -> str:
    """{"split_rule": "qpgesture", "take_types": [0]} -> `--split-rule qpgesture --take-types 0`."""
    return " ".join(f"--{name.replace('_', '-')} {shown(value)}" for name, value in options.items())


def shown(value: object) -> str:
    """An option's value as it is typed: a list comma-joined."""
    return ",".join(map(str, value)) if isinstance(value, list) else str(value)


def add_dataset_options(p: argparse.ArgumentParser) -> None:
    """--dataset, --split-rule, --take-types, --recipe, --overlap, --smplx-model and --rotation-convention, as
    ingest and schedule take them."""
    p.add_argument("--dataset", action=RegistryOption, names=dataset_names, describe=_dataset_help, default=None)
    p.add_argument("--split-rule", action=RegistryOption, names=split_rule_names, describe=_split_rule_help,
                   metavar="RULE", default=None)
    p.add_argument("--take-types", type=take_types, metavar="TYPES",
                   help="BEAT, BEAT2: only takes of these types, the <type> digit of <speaker>_<name>_<type>_<start>_"
                        "<end> (0 English speech, 1 English conversation, 2-7 other languages), e.g. 0 or 0,1")
    p.add_argument("--recipe", action=RegistryOption, names=preset_names, describe=_preset_help, default=None)
    p.add_argument("--overlap", choices=OVERLAP_RULES, default=DEFAULTS.overlap,
                   help="when audio and motion lengths differ: trim both (and the words) to the span both cover; "
                        "pad the shorter (last pose held, silence); refuse takes that differ by more than 1 s "
                        "(trimming the rest). `gesturedb report alignment` shows every take's lengths "
                        "(default: %(default)s)")
    p.add_argument("--smplx-model", type=Path, metavar="NPZ",
                   help="beat2: the SMPL-X model file (licensed, never shipped) that gives the skeleton its bone "
                        "lengths; without it rotations are stored and positions (metrics, previews) are unavailable")
    p.add_argument("--rotation-convention", choices=ROTATION_CONVENTIONS, default=None,
                   help=f"physical: each joint's Euler channels in file order; qpgesture: scipy 'ZXY' on BEAT's "
                        f"XYZ triples, as QPGesture's released code did (for its checkpoints; --recipe qpgesture "
                        f"sets it). Default: {DEFAULTS.rotation_convention}")


def take_types(text: str) -> list[int]:
    """--take-types 0,1 -> [0, 1] (argparse type)."""
    try:
        out = sorted({int(t) for t in text.split(",") if t.strip()})
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected digits like 0 or 0,1, got {text!r}") from None
    if not out or any(not 0 <= t <= 9 for t in out):
        raise argparse.ArgumentTypeError(f"expected digits 0-9 like 0 or 0,1, got {text!r}")
    return out


def apply_preset(args: argparse.Namespace, rec: Recipe) -> None:
    """Set the options the dataset's --recipe presets (refusing one given otherwise as well), then the default
    rotation convention."""
    if getattr(args, "recipe", None):
        for name, value in rec.preset(args.recipe).options().items():
            given = getattr(args, name)
            if given is not None and given != value:
                flag = "--" + name.replace("_", "-")
                raise ValueError(f"--recipe {args.recipe} sets {flag} {shown(value)}; you gave {flag} "
                                 f"{shown(given)}: drop one")
            setattr(args, name, value)
    args.rotation_convention = args.rotation_convention or DEFAULTS.rotation_convention


def dataset_kwargs(args: argparse.Namespace) -> dict:
    """The flow parameters of the dataset options."""
    return {"dataset": args.dataset, "split_rule": args.split_rule, "overlap": args.overlap,
            "smplx_model": str(args.smplx_model) if args.smplx_model else None,
            "rotation_convention": args.rotation_convention, "take_types": args.take_types}
