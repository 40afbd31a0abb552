"""`gesturedb train` and `gesturedb encode`: the encoders of the warehouse."""
from __future__ import annotations

import argparse
from pathlib import Path

from gesturedb.cli.common import (
    add_kind_option,
    add_runner_option,
    add_warehouse_option,
    at_least,
    check_encoder_ids,
    check_kinds,
    check_runner,
    check_split,
    existing_file,
    existing_warehouse,
    speakers,
)

TRAIN_DESCRIPTION = ("Train the gesture VQ-VAE and the DeepPhase PAE on a split's poses, train vq-wav2vec audio units "
                     "on its audio (or register an official vq-wav2vec checkpoint with --vqwav2vec; MFCC k-means "
                     "units, the baseline, with --kind audio_units_mfcc), register the sentence-embedding text "
                     "encoder, and train the GENEA FGD autoencoder that evaluate scores FGD with. Each gets an `encoders` row (encoder_id = content hash) and a checkpoint under "
                     "WAREHOUSE/models/.")
ENCODE_DESCRIPTION = ("Write gesture_codes, phase, audio_units and text_context for every committed take that "
                      "lacks rows from the chosen encoder (newest of each kind unless --encoder).")


def _add_train(sub) -> None:
    p = sub.add_parser("train", help="train (or register) the encoders on the warehouse", description=TRAIN_DESCRIPTION)
    add_warehouse_option(p)
    add_kind_option(p, "encoder to train; repeat for several (default: all five)")
    p.add_argument("--profile", choices=["small", "paper"], default=None,
                   help="small: CPU-sized models for the demo and tests (default); paper: QPGesture's sizes "
                        "(the default with --released)")
    p.add_argument("--released", action="store_true",
                   help="QPGesture's released training recipe: the paper profiles with the released normaliser "
                        "(mean/std of every take), schedules (VQ-VAE 500 epochs, lr x0.1 after 100 and 200; PAE "
                        "warm restarts after 10, 20, 40 epochs, stopped at 70), mirror augmentation, PAE time "
                        "axis and 300x loss, the VQ-VAE's EMA rules, fairseq's vq-wav2vec command; rows of the "
                        "paper profile get profile `released`. With --profile small the schedules are scaled "
                        "to the small step counts. --option still overrides single fields")
    p.add_argument("--text-model", type=Path, metavar="FOLDER",
                   help="register this local sentence-transformers model folder (e.g. a downloaded "
                        "paraphrase-MiniLM-L6-v2, the released text model) as the text encoder instead of the "
                        "bundled all-MiniLM-L6-v2")
    p.add_argument("--split", default="train", help="split to train on (default: train)")
    p.add_argument("--speakers", type=speakers, help="only these speaker ids")
    p.add_argument("--steps", type=int, help="override the profile's training steps")
    p.add_argument("--seed", type=int, default=0, help="random seed")
    p.add_argument("--vqwav2vec", type=Path, help="official vq-wav2vec.pt / vq-wav2vec_kmeans.pt (or a warehouse's "
                                                  "models/audio_units_vqwav2vec/*.pt) to register for the audio units "
                                                  "instead of training vq-wav2vec here")
    p.add_argument("--trust-checkpoint", action="store_true",
                   help="allow unpickling the vq-wav2vec checkpoint's pickled settings (a restricted unpickler that "
                        "admits only data types; still, only for files whose origin you trust)")
    p.add_argument("--option", action="append", default=[], metavar="FIELD=VALUE",
                   help="set a field of the kind's config, e.g. --kind gesture --option encode_scope=take "
                        "(repeatable; one --kind)")
    p.add_argument("--snapshot", type=int, help="train on the warehouse as it was at this snapshot "
                                                "(`gesturedb snapshots`; default: now)")
    p.add_argument("--quiet", action="store_true", help="print only errors")
    p.set_defaults(run=run_train)


def _add_encode(sub) -> None:
    p = sub.add_parser("encode", help="encode every take with the newest encoders (incremental)",
                       description=ENCODE_DESCRIPTION)
    add_warehouse_option(p)
    add_kind_option(p, "which encoders to run; repeat for several (default: every kind that writes per-take tables)")
    p.add_argument("--encoder", action="append", help="use this encoder_id for its kind (repeatable)")
    p.add_argument("--speakers", type=speakers, help="only these speaker ids")
    add_runner_option(p)
    p.add_argument("--workers", type=int, default=0, help="threads of --runner threads (default: CPU count)")
    p.add_argument("--quiet", action="store_true", help="print only errors")
    p.set_defaults(run=run_encode)


PARSERS = {"train": _add_train, "encode": _add_encode}


def add_parser(subparsers, command: str | None = None) -> None:
    """Register `command` (default: both of this module's commands)."""
    for name in [command] if command else PARSERS:
        PARSERS[name](subparsers)


def _checkpoints(args: argparse.Namespace) -> dict[str, str] | None:
    """--vqwav2vec FILE for each asked-for group or kind that registers checkpoint files of audio (audio, by
    default), --text-model FOLDER for those of words (text)."""
    out: dict[str, str] = {}
    for option, path, reads, what in (("--vqwav2vec", args.vqwav2vec, "audio", "audio units"),
                                      ("--text-model", getattr(args, "text_model", None), "words", "the text encoder")):
        if not path:
            continue
        from pipeline.encoders.registry import encoder_kinds

        takers = [k for k in encoder_kinds() if k.takes_checkpoint and k.reads == reads]
        groups = list(dict.fromkeys(k.group for k in takers))
        names = args.kind or groups
        targets = [n for n in names if n in groups or n in {k.name for k in takers}]
        if not targets:
            raise ValueError(f"{option} registers {what}, but --kind asks for {', '.join(names)}: "
                             f"add --kind {' or '.join(groups)}")
        out.update({n: str(path) for n in targets})
    return out or None


def check_train(args: argparse.Namespace) -> None:
    """Steps, kinds, the checkpoint file, then the warehouse and the split the data comes from."""
    from pipeline.encoders.registry import TrainRequest, kind_for_training
    from warehouse.features import list_takes

    at_least("--steps", args.steps, 1)
    names = check_kinds(args.kind)
    if config_options(args.option) and len(names) != 1:
        raise ValueError("--option sets a field of one kind's config: name that kind with one --kind")
    existing_file("--vqwav2vec", args.vqwav2vec)
    if args.text_model is not None:
        from pipeline.encoders.text_minilm import check_model_folder

        check_model_folder(args.text_model)  # one line when the folder is not a sentence-transformers model
    wh = existing_warehouse(args.warehouse)
    if args.snapshot is not None:
        from warehouse.lake import check_snapshot

        check_snapshot(wh.connection(), args.snapshot)
        return  # the flow checks the split at that snapshot
    checkpoints = _checkpoints(args) or {}
    trains = any(kind_for_training(n, request).needs_training_data(request)
                 for n in names for request in [TrainRequest(checkpoint=checkpoints.get(n))])
    if trains:  # an encoder that only registers a model needs no training data, only committed takes
        check_split(wh, args.split, args.speakers)
    elif not list_takes(wh, args.speakers):
        raise ValueError(f"no committed takes in {wh.root}: run `gesturedb ingest` first")


def config_options(items: list[str]) -> dict[str, str]:
    """`--option FIELD=VALUE` items as a dict, refusing malformed ones."""
    options = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name.strip():
            raise ValueError(f"--option {item!r}: expected FIELD=VALUE")
        options[name.strip()] = value.strip()
    return options


def run_train(args: argparse.Namespace) -> int:
    """`gesturedb train`: prints one `group<TAB>encoder_id` line per encoder."""
    check_train(args)
    from flows.train import run_train as train_flow

    profile = args.profile or ("paper" if args.released else "small")
    ids = train_flow(args.warehouse, kinds=args.kind, profile=profile, split=args.split, speakers=args.speakers,
                     steps=args.steps, seed=args.seed, checkpoints=_checkpoints(args),
                     trust_checkpoint=args.trust_checkpoint, snapshot=args.snapshot,
                     options=config_options(args.option), released=args.released, quiet=args.quiet)
    for kind, encoder_id in ids.items():
        print(f"{kind}\t{encoder_id}")
    return 0


def check_encode(args: argparse.Namespace) -> None:
    """Workers, kinds, then the warehouse, the --encoder ids and an encoder for every kind asked for."""
    from flows.encode import writes_tables
    from warehouse.models import find_encoder

    at_least("--workers", args.workers, 0)
    check_runner(args)
    names = check_kinds(args.kind)
    wh = existing_warehouse(args.warehouse)
    check_encoder_ids(wh, args.encoder)
    for name in names:
        if writes_tables(name):  # FGD's autoencoder writes nothing per take: encode never needs it
            find_encoder(wh, name)  # ValueError "no <kind> encoder in WAREHOUSE: run `gesturedb train` first"


def run_encode(args: argparse.Namespace) -> int:
    """`gesturedb encode`: 1 when any take failed."""
    check_encode(args)
    from flows.encode import run_encode as encode_flow

    summary = encode_flow(args.warehouse, workers=args.workers, runner=args.runner, kinds=args.kind, encoder_ids=args.encoder,
                          speakers=args.speakers, quiet=args.quiet)
    return 1 if summary.count("failed") else 0
