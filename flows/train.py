"""Prefect flow `train`: fit (or register) the four encoders on the warehouse and record them."""
from __future__ import annotations

import flows.settings  # noqa: F401  (environment first)

import os
import sys
import time
from dataclasses import replace

import numpy as np
from prefect import flow, task
from prefect.cache_policies import NO_CACHE

from warehouse.catalog import build_catalog
from warehouse.features import list_takes, split_segments, take_audio, training_poses, fingerprint
from warehouse.models import EncoderRecord, encoder_id_for, save_encoder
from warehouse.rows import code_signature_table
from warehouse.store import Warehouse

KINDS = ("gesture", "phase", "audio", "text")


def _threads() -> None:
    import torch

    torch.set_num_threads(max(1, os.cpu_count() or 1))


def _say(quiet: bool, msg: str) -> None:
    if not quiet:
        print(msg, file=sys.stderr, flush=True)


def _train_motion_model(warehouse: str, kind: str, profile: str, split: str, speakers: list[int] | None,
                        steps: int | None, seed: int):
    """Train the VQ-VAE or the PAE on a split's poses and store it; returns (warehouse, record, trained, seconds)."""
    from pipeline import gesture_vqvae, phase

    module, config_cls, train_fn = {
        "gesture_vqvae": (gesture_vqvae, gesture_vqvae.VQVAEConfig, gesture_vqvae.train_vqvae),
        "phase_pae": (phase, phase.PAEConfig, phase.train_pae)}[kind]
    _threads()
    wh = Warehouse(warehouse)
    data = training_poses(wh, split, speakers)
    config = config_cls.paper() if profile == "paper" else config_cls.small()
    config = replace(config, seed=seed, **({"steps": steps} if steps else {}))
    t0 = time.perf_counter()
    trained = train_fn(data.segments, config)
    seconds = time.perf_counter() - t0
    state = module.state_for_checkpoint(trained)
    metrics = {**trained.metrics, "train_seconds": round(seconds, 2), "first_loss": _first(trained.history),
               "last_loss": _last(trained.history)}
    record = EncoderRecord(encoder_id_for(kind, state, data.fingerprint), kind, profile, config.to_dict(),
                           n_codes=getattr(config, "n_codes", None), train_fingerprint=data.fingerprint,
                           train_speakers=data.speakers, train_split=split, train_takes=len(data.takes),
                           train_frames=data.n_frames, metrics=_plain(metrics))
    save_encoder(wh, record, state)
    return wh, record, trained, seconds


@task(name="train-gesture-vqvae", cache_policy=NO_CACHE)
def train_gesture(warehouse: str, profile: str, split: str, speakers: list[int] | None, steps: int | None,
                  seed: int, quiet: bool) -> str:
    """Train the gesture VQ-VAE, store it and its code signatures."""
    from pipeline.gesture_vqvae import code_signatures

    wh, record, trained, seconds = _train_motion_model(warehouse, "gesture_vqvae", profile, split, speakers,
                                                       steps, seed)
    wh.write_global("code_signatures", record.encoder_id,
                    code_signature_table(record.encoder_id, code_signatures(trained)))
    _say(quiet, f"train: gesture VQ-VAE {record.encoder_id} ({profile}, {record.train_frames} frames, {seconds:.1f} s)")
    return record.encoder_id


@task(name="train-phase-pae", cache_policy=NO_CACHE)
def train_phase(warehouse: str, profile: str, split: str, speakers: list[int] | None, steps: int | None,
                seed: int, quiet: bool) -> str:
    """Train the DeepPhase periodic autoencoder and store it."""
    _, record, _, seconds = _train_motion_model(warehouse, "phase_pae", profile, split, speakers, steps, seed)
    _say(quiet, f"train: phase PAE {record.encoder_id} ({profile}, {record.train_frames} frames, {seconds:.1f} s)")
    return record.encoder_id


@task(name="fit-audio-units", cache_policy=NO_CACHE)
def fit_audio(warehouse: str, split: str, speakers: list[int] | None, seed: int, quiet: bool) -> str:
    """Fit MFCC product-quantiser units on the split's audio and store them."""
    from pipeline import audio_units as au

    wh = Warehouse(warehouse)
    segs = split_segments(wh, split, speakers)
    if not segs:
        raise ValueError(f"no takes in split {split!r} in {wh.root}")
    audios: dict[str, np.ndarray] = {}
    clips = []
    for take, f0, f1 in segs:  # a handful of ranges per take; each decodes its file once
        if take.take_id not in audios:
            audios[take.take_id] = take_audio(wh, take.take_id)
        clips.append(audios[take.take_id][int(f0 / 60 * 16000): int(f1 / 60 * 16000)])
    config = replace(au.MFCCUnitConfig(), seed=seed)
    t0 = time.perf_counter()
    units = au.fit_mfcc_units(clips, config)
    seconds = time.perf_counter() - t0
    state = units.to_state()
    fp = fingerprint(segs, split)
    encoder_id = encoder_id_for("audio_units_mfcc", state, fp)
    record = EncoderRecord(encoder_id, "audio_units_mfcc", "default", config.to_dict(), n_codes=au.N_UNITS,
                           train_fingerprint=fp, train_speakers=sorted({t.speaker_id for t, _, _ in segs}),
                           train_split=split, train_takes=len(audios), train_frames=int(sum(len(c) for c in clips)),
                           metrics={"fit_seconds": round(seconds, 2)})
    save_encoder(wh, record, state)
    _say(quiet, f"train: audio units {encoder_id} ({sum(len(c) for c in clips) / 16000:.0f} s of audio, "
                f"{seconds:.1f} s)")
    return encoder_id


@task(name="register-vqwav2vec", cache_policy=NO_CACHE)
def register_vqwav2vec(warehouse: str, checkpoint: str, trust_checkpoint: bool, quiet: bool) -> str:
    """Register an official vq-wav2vec checkpoint (loaded from the user's path) as an audio-unit encoder."""
    from pipeline.sources import sha256_file
    from pipeline.vqwav2vec import load_vqwav2vec

    wh = Warehouse(warehouse)
    model = load_vqwav2vec(checkpoint, trust_checkpoint=trust_checkpoint)  # refuses without trust
    sha = sha256_file(checkpoint)
    encoder_id = encoder_id_for("audio_units_vqwav2vec", sha)
    record = EncoderRecord(encoder_id, "audio_units_vqwav2vec", "loaded",
                           {"quantizer": getattr(model, "kind", "unknown")}, n_codes=320,
                           model_id="fairseq vq-wav2vec", weights_sha256=sha, checkpoint=os.path.abspath(checkpoint))
    save_encoder(wh, record, None)
    _say(quiet, f"train: registered vq-wav2vec {encoder_id} from {checkpoint}")
    return encoder_id


@task(name="register-text-encoder", cache_policy=NO_CACHE)
def register_text(warehouse: str, radius: int, quiet: bool) -> str:
    """Register the sentence-embedding model (loaded offline from its package) as the text encoder."""
    from pipeline.text_context import load_sentence_encoder

    wh = Warehouse(warehouse)
    enc = load_sentence_encoder()
    config = {"radius_codes": radius, "frames_per_code": 8, "fps": 60, "dim": enc.dim}
    encoder_id = encoder_id_for("text_minilm", enc.model_id, enc.weights_sha256, config)
    record = EncoderRecord(encoder_id, "text_minilm", "loaded", config, model_id=enc.model_id,
                           weights_sha256=enc.weights_sha256)
    save_encoder(wh, record, None)
    _say(quiet, f"train: text encoder {encoder_id} ({enc.model_id})")
    return encoder_id


def _first(history: dict | list) -> float | None:
    series = history.get("loss", next(iter(history.values()), [])) if isinstance(history, dict) else history
    return float(np.mean(series[:10])) if len(series) else None


def _last(history: dict | list) -> float | None:
    series = history.get("loss", next(iter(history.values()), [])) if isinstance(history, dict) else history
    return float(np.mean(series[-10:])) if len(series) else None


def _plain(d: dict) -> dict:
    return {k: (float(v) if isinstance(v, (np.floating, float)) else int(v) if isinstance(v, (np.integer, int))
                else v) for k, v in d.items() if isinstance(v, (int, float, str, bool, np.number, list, dict))}


@flow(name="train", log_prints=False)
def train(warehouse: str, kinds: list[str] | None = None, profile: str = "small", split: str = "train",
          speakers: list[int] | None = None, steps: int | None = None, seed: int = 0,
          vqwav2vec: str | None = None, trust_checkpoint: bool = False, quiet: bool = False) -> dict[str, str]:
    """Train or register encoders (gesture, phase, audio, text) on one split; returns kind -> encoder_id."""
    kinds = list(kinds or KINDS)
    unknown = set(kinds) - set(KINDS)
    if unknown:
        raise ValueError(f"unknown encoder kind(s) {sorted(unknown)}; choose from {', '.join(KINDS)}")
    if profile not in ("small", "paper"):
        raise ValueError(f"unknown profile {profile!r}; choose small or paper")
    wh = Warehouse(warehouse)
    if not list_takes(wh, speakers):
        raise ValueError(f"no committed takes in {wh.root}: run `gesturedb ingest` first")
    out: dict[str, str] = {}
    with wh.write_lock():
        # One model at a time: each already uses every core.
        if "gesture" in kinds:
            out["gesture"] = train_gesture(str(wh.root), profile, split, speakers, steps, seed, quiet)
        if "phase" in kinds:
            out["phase"] = train_phase(str(wh.root), profile, split, speakers, steps, seed, quiet)
        if "audio" in kinds:
            out["audio"] = (register_vqwav2vec(str(wh.root), vqwav2vec, trust_checkpoint, quiet) if vqwav2vec
                            else fit_audio(str(wh.root), split, speakers, seed, quiet))
        if "text" in kinds:
            out["text"] = register_text(str(wh.root), 3, quiet)
        build_catalog(wh)
    return out


def run_train(warehouse, **kwargs) -> dict[str, str]:
    """Run the train flow with gesturedb's Prefect settings."""
    from flows.settings import flow_settings

    with flow_settings():
        return train(warehouse=str(warehouse), **kwargs)
