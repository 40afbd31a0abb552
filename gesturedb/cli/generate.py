"""`gesturedb generate` and `gesturedb evaluate`: gestures for new speech, and the objective metrics."""
from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from gesturedb.cli.common import (
    add_warehouse_option,
    check_audio,
    check_encoder_ids,
    check_split,
    check_textgrid,
    existing_warehouse,
    output_file,
    positive,
    speakers,
)
from pipeline.search.choices import CHOICES, RELEASED_SEED, Choice

if TYPE_CHECKING:  # the options module imports numpy: only when a generation is asked for
    from pipeline.search.options import SearchChoices

GENERATE_DESCRIPTION = ("QPGesture's search (steps of 4 codes; audio-unit Levenshtein and text cosine ranked with "
                        "pose continuity; phase picks between the audio and the text candidate) over one speaker's "
                        "database, decoded by the VQ-VAE to a full-skeleton 60 fps BVH. Without a TextGrid it runs "
                        "audio-only, phase picking between the two best audio candidates, and says so. --released "
                        "runs the search as QPGesture's released code does (every difference is one flag). Recorded "
                        "in the generations table.")
EVALUATE_DESCRIPTION = ("Generate every held-out range of a split from the train-split database of its speaker "
                        "with our search and the baselines (random windows, audio-only, text-only, no phase) and "
                        "score them against ground truth by each protocol: genea (GENEA's jerk, acceleration, CCA, "
                        "Hellinger distance of all joints' speeds, FGD), repr (the scripts of QPGesture's authors: "
                        "their derivative scale, wrist speeds, diversity in feature and raw space, Bailando's "
                        "beat-align) and beat (BeatAlign, L1div in metres, SRGR as EMAGE computes them). Writes one "
                        "evaluations row per speaker, method and protocol with its parameters and encoders, and "
                        "prints one table per speaker and protocol, headed by the encoders' profiles; the full "
                        "method is called qpgesture only with the paper's encoders (qpgesture[small] etc. "
                        "otherwise).")


def _add_generate(sub) -> None:
    p = sub.add_parser("generate", help="gestures for new speech by motion matching, written as BVH",
                       description=GENERATE_DESCRIPTION)
    add_warehouse_option(p)
    p.add_argument("--audio", required=True, type=Path, help="query speech (any length >= 0.5 s, any format)")
    p.add_argument("--textgrid", type=Path, help="its words; without one the text term is off")
    p.add_argument("--speaker", type=int, required=True, help="speaker whose database and skeleton to use")
    p.add_argument("--out", type=Path, help="BVH to write")
    p.add_argument("--preview", type=Path,
                   help="stick-figure MP4 of the generated motion with the query speech (a .gif name: a GIF of "
                        "the upper body, no sound)")
    p.add_argument("--split", default="train", help="database split (default: train)")
    p.add_argument("--exclude-take", action="append", default=[], help="control mask: leave out a take")
    p.add_argument("--exclude-emotion", action="append", default=[], help="control mask: leave out an emotion")
    p.add_argument("--substitute", action="append", default=[], metavar="FROM:TO",
                   help="replace a code in the output, e.g. 318:260 (switches the hand in the paper)")
    p.add_argument("--seed", type=int, default=None,
                   help="seed of the random baseline and of the released seed draw and coin (default: 0; "
                        f"{RELEASED_SEED} with --released, as the released script)")
    p.add_argument("--encoder", action="append", default=[], help="encoder_id to use (default: newest per kind)")
    _add_search_choices(p)
    p.set_defaults(run=run_generate)


def _add_search_choices(p) -> None:
    """--released, then one option per search choice of the registry (pipeline.search.choices), named after
    its SearchOptions field: its values, its help, ours the default. A choice that has a released value
    defaults to None, so that --released can set it and a choice given overrides it."""
    p.add_argument("--released", action="store_true",
                   help="every released-code behaviour of QPGesture's GestureKNN.py at once (each choice's "
                        "--released value below, argsort ties included); a choice given as well overrides it")
    for choice in CHOICES.values():
        default = None if choice.released is not None else choice.default
        p.add_argument(choice_flag(choice), choices=choice.values, default=default, help=choice_help(choice))


def choice_flag(choice: Choice) -> str:
    """tie_rank -> --tie-rank."""
    return "--" + choice.name.replace("_", "-")


def choice_help(choice: Choice) -> str:
    """A choice's help with its default and, for a released behaviour, the released value."""
    released = f", --released: {choice.released}" if choice.released is not None else ""
    return f"{choice.help}; default: {choice.default}{released}".replace("%", "%%")


def _add_evaluate(sub) -> None:
    p = sub.add_parser("evaluate", help="objective metrics by the GENEA, ReprGesture and BEAT protocols on a split",
                       description=EVALUATE_DESCRIPTION)
    add_warehouse_option(p)
    p.add_argument("--split", default="test", help="split whose takes are the queries (default: test)")
    p.add_argument("--speakers", type=speakers, help="only these speaker ids, e.g. 2,10 (default: every speaker)")
    p.add_argument("--max-seconds", type=float, default=60.0, help="cut each query to this length")
    p.add_argument("--segment-seconds", type=float,
                   help="split each (cut) held-out range into queries of this length (default: one query per range)")
    p.add_argument("--protocol", action="append", default=[],
                   help="protocol to score by (genea, repr, beat); repeat for several (default: all)")
    p.add_argument("--seed", type=int, default=0, help="mixed with each query's take and range for random")
    p.set_defaults(run=run_evaluate)


PARSERS = {"generate": _add_generate, "evaluate": _add_evaluate}


def add_parser(subparsers, command: str | None = None) -> None:
    """Register `command` (default: both of this module's commands)."""
    for name in [command] if command else PARSERS:
        PARSERS[name](subparsers)


def substitutions(items: list[str]) -> dict[int, int]:
    """--substitute FROM:TO pairs as {from: to}."""
    subs = {}
    for item in items:
        a, _, b = item.partition(":")
        if not (a.isdigit() and b.isdigit()):
            raise ValueError(f"--substitute takes FROM:TO code pairs like 318:260, not {item!r}")
        subs[int(a)] = int(b)
    return subs


def _request(args: argparse.Namespace):
    """The generation the arguments ask for, checked: files, values, warehouse and encoders."""
    from flows.generate import MIN_QUERY_S, GenerateRequest
    from pipeline.encoders.registry import encoder_kind
    from warehouse.models import find_encoder

    subs = substitutions(args.substitute)
    output_file("--out", args.out)
    output_file("--preview", args.preview)
    check_audio("--audio", args.audio, MIN_QUERY_S)  # before the database loads: a bad file fails in a second
    check_textgrid("--textgrid", args.textgrid)
    wh = existing_warehouse(args.warehouse)
    check_encoder_ids(wh, args.encoder)
    check_split(wh, args.split, [args.speaker])
    if args.preview is not None:
        from warehouse.features import has_positions

        if not has_positions(wh, args.speaker):  # a figure without bone lengths is a dot
            from pipeline.datasets import bone_lengths_help

            raise ValueError(f"--preview: speaker {args.speaker}'s skeleton has no bone lengths; "
                             f"{bone_lengths_help()}")
    ids = {encoder_kind(find_encoder(wh, "", e).kind).group: e for e in args.encoder}
    return GenerateRequest(args.audio, args.speaker, args.textgrid, args.out, args.split,
                           exclude_takes=tuple(args.exclude_take), exclude_emotions=tuple(args.exclude_emotion),
                           substitutions=subs, encoder_ids=ids, search=search_choices(args))


def search_choices(args: argparse.Namespace) -> SearchChoices:
    """The search the arguments ask for: --released, the choices given, --seed."""
    from pipeline.search.options import SearchChoices

    given = {name: getattr(args, name) for name in CHOICES if getattr(args, name, None) is not None}
    return SearchChoices(released=args.released, given=given, seed=args.seed)


def run_generate(args: argparse.Namespace) -> int:
    """`gesturedb generate`: search, decode, write the BVH (and the preview, drawn here: flows draw nothing)."""
    request = _request(args)
    from flows.generate import generate

    gen = generate(args.warehouse, request)
    if args.preview:
        _preview(gen, args.preview, args.audio, args.speaker, args.mode)
    print(f"generation {gen.generation_id}: {len(gen.result.codes)} codes, {gen.n_frames} frames"
          + (f" -> {gen.output_bvh}" if gen.output_bvh else ""))
    return 0


def _preview(gen, path: Path, audio: Path, speaker: int, mode: str) -> None:
    """The MP4 of the generated motion with its query speech (captioned with the generation's id, speaker and
    mode), or the GIF when the name ends in .gif."""
    sk = gen.skeleton
    if path.suffix.lower() != ".gif":
        from gesturedb.cli.preview import generation_caption, write_motion_preview
        from pipeline.contract import FPS

        write_motion_preview(path, sk, gen.motion, FPS, audio, caption=generation_caption(gen.generation_id,
                                                                                            speaker, mode))
        return
    from gesturedb.plots import stick_animation
    from pipeline.formats.atomic import atomic_output
    from pipeline.motion.kinematics import forward_kinematics

    positions = forward_kinematics(sk.parents, sk.offsets, sk.channels, gen.motion)
    with atomic_output(path) as tmp:  # a temporary .gif beside `path`, renamed onto it once the GIF is whole
        stick_animation(positions, sk.parents, sk.names, tmp)


def check_evaluate(args: argparse.Namespace) -> None:
    """--max-seconds, --segment-seconds, --protocol, the warehouse, its encoders and the split's takes."""
    from pipeline.evaluation.protocol import get_protocol
    from warehouse.search_db import choose_encoders

    positive("--max-seconds", args.max_seconds)
    positive("--segment-seconds", args.segment_seconds)
    for name in args.protocol:
        get_protocol(name)  # ValueError "unknown evaluation protocol ...; choose from genea, repr, beat"
    wh = existing_warehouse(args.warehouse)
    choose_encoders(wh)  # ValueError "no gesture encoder ...: run `gesturedb train` first"
    check_split(wh, args.split, args.speakers)


def run_evaluate(args: argparse.Namespace) -> int:
    """`gesturedb evaluate`: prints a table per speaker and protocol and writes the evaluations rows."""
    check_evaluate(args)
    from flows.evaluate import run_evaluate as evaluate_flow

    evaluate_flow(args.warehouse, split=args.split, speakers=args.speakers, max_seconds=args.max_seconds,
                  segment_seconds=args.segment_seconds, protocols=args.protocol or None, seed=args.seed)
    return 0
