"""Prefect flow `train`: fit (or register) encoders on one split of the warehouse and record them."""
from __future__ import annotations

import sys
import time
from dataclasses import replace
from datetime import datetime, timezone

from prefect import flow, task
from prefect.cache_policies import NO_CACHE

import flows.settings  # its environment (before torch is imported), and torch_threads
from flows.runners import current_run_id
from pipeline.encoders.registry import PROFILES, TrainRequest, check_kind_names, kind_for_training
from warehouse.features import list_takes, training_set
from warehouse.lake import check_snapshot, current_snapshot
from warehouse.models import EncoderRecord, encoder_id_for, save_encoder
from warehouse.rows import training_output_table
from warehouse.runs import record_run
from warehouse.store import Warehouse


def _say(quiet: bool, msg: str) -> None:
    if not quiet:
        print(msg, file=sys.stderr, flush=True)


@task(name="train-encoder", task_run_name="train-{name}", cache_policy=NO_CACHE)
def train_encoder(wh: Warehouse, name: str, request: TrainRequest, split: str, speakers: list[int] | None,
                  snapshot: int, quiet: bool, released: bool = False) -> str:
    """Train (or register) the kind a `--kind` group or kind name picks; store checkpoint, row, outputs.

    `released`: the kind's released training fields (its `released` options at the request's profile and
    steps) under the request's own options; a paper-profile row made so is stored with profile `released`."""
    import torch

    torch.set_num_threads(flows.settings.torch_threads())  # one model at a time: each uses every core
    kind = kind_for_training(name, request)
    preset = (kind.released(request.profile, request.steps)
              if released and kind.released is not None and kind.needs_training_data(request) else {})
    request = replace(request, options={**preset, **request.options})
    data = training_set(wh, kind.trains_on, split, speakers, snapshot) if kind.needs_training_data(request) else None
    t0 = time.perf_counter()
    fitted = kind.fit(data, request)
    ignored = sorted(set(request.options) - set(fitted.config))
    if ignored:  # a kind that builds its config without apply_options must not drop the user's choice
        raise ValueError(f"encoder kind {kind.name} has no config option {', '.join(ignored)}")
    seconds = time.perf_counter() - t0
    encoder_id = encoder_id_for(kind.name, *fitted.identity)
    profile = fitted.profile or ("released" if preset and request.profile == "paper" else request.profile)
    record = EncoderRecord(
        encoder_id, kind.name, profile, fitted.config, n_codes=fitted.n_codes,
        model_id=fitted.model_id, weights_sha256=fitted.weights_sha256, checkpoint=fitted.checkpoint,
        train_fingerprint=data.fingerprint if data else None, train_speakers=data.speakers if data else [],
        train_split=split if data else None, train_takes=data.n_takes if data else 0,
        train_frames=data.n_items if data else 0, metrics=fitted.metrics, train_snapshot=snapshot if data else None)
    save_encoder(wh, record, fitted.state)
    for table in kind.train_tables:
        wh.write_global(table, encoder_id, training_output_table(table, encoder_id, fitted.outputs[table]))
    on = f", {data.n_items} {kind.trains_on} items of split {split}" if data else ""
    _say(quiet, f"train: {kind.group} {kind.name} {encoder_id} ({record.profile}{on}, {seconds:.1f} s)")
    return encoder_id


@flow(name="train", log_prints=False)
def train(warehouse: str, kinds: list[str] | None = None, profile: str = "small", split: str = "train",
          speakers: list[int] | None = None, steps: int | None = None, seed: int = 0,
          checkpoints: dict[str, str] | None = None, trust_checkpoint: bool = False,
          snapshot: int | None = None, options: dict[str, str] | None = None, released: bool = False,
          quiet: bool = False) -> dict[str, str]:
    """Train or register encoders on one split; returns each name (group or kind) -> encoder_id.

    `kinds` are groups (gesture, phase, audio, text) or kind names; `checkpoints` maps one of them to a
    pretrained file (or, for text, a sentence-transformers folder) to register instead of training (e.g.
    {"audio": "vq-wav2vec.pt"}). `snapshot` trains on the lake as it was then (default: now); the encoders
    row records the snapshot either way. `options` set fields of the kind's config (one kind at a time);
    `released` sets every kind's released training fields first (QPGesture's released recipe).
    """
    names = check_kind_names(kinds)
    options = dict(options or {})
    if options and len(names) != 1:
        raise ValueError("config options apply to one encoder kind at a time: name one with --kind")
    if profile not in PROFILES:
        raise ValueError(f"unknown profile {profile!r}; choose {' or '.join(PROFILES)}")
    checkpoints = dict(checkpoints or {})
    check_kind_names(list(checkpoints))
    started = datetime.now(timezone.utc)
    wh = Warehouse(warehouse).for_run(current_run_id())
    con = wh.connection()
    snapshot = current_snapshot(con) if snapshot is None else check_snapshot(con, snapshot)
    if not list_takes(wh, speakers, snapshot=snapshot):
        raise ValueError(f"no committed takes in {wh.root} at snapshot {snapshot}: run `gesturedb ingest` first")
    positions = {bool(p is None or p) for p in wh.read("takes", ["has_positions"]).column("has_positions").to_pylist()}
    if kinds is None and False in positions:  # FGD's autoencoder scores positions: none without bone lengths
        names = [n for n in names if n != "fgd"]
        if not quiet:
            print("train: fgd skipped: the takes' skeletons have no bone lengths (BEAT2: ingest with "
                  "--smplx-model)", file=sys.stderr)
    out: dict[str, str] = {}
    for name in names:  # one model at a time: each already uses every core
        request = TrainRequest(profile=profile, seed=seed, steps=steps, checkpoint=checkpoints.get(name),
                               trust_checkpoint=trust_checkpoint, options=options)
        out[name] = train_encoder(wh, name, request, split, speakers, snapshot, quiet, released)
    record_run(wh, "train", started, {"kinds": kinds, "profile": profile, "split": split, "speakers": speakers,
                                      "steps": steps, "seed": seed, "checkpoints": checkpoints, "snapshot": snapshot,
                                      "options": options, "released": released},
               "threads:1", " ".join(f"{k}={v}" for k, v in out.items()))
    return out


def run_train(warehouse, **kwargs) -> dict[str, str]:
    """Run the train flow with gesturedb's Prefect settings."""
    from flows.settings import flow_settings

    with flow_settings():
        return train(warehouse=str(warehouse), **kwargs)
