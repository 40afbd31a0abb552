"""Encode throughput of every encoder on CPU, with the PAE's batched inference against a per-frame loop,
and what the audio units say about phones: trained vq-wav2vec (small) against the MFCC baseline.

Throughput uses one synthetic demo take of a minute (speech-like audio, motion that follows it). Models are the
small profiles after a short training (throughput does not depend on how well they are trained) and the paper
VQ-VAE and vq-wav2vec untrained. The unit report trains vq-wav2vec (small profile) and MFCC units on the train
split of the demo corpus and reports, on its test split, used units and perplexity per group, and phone purity
and mutual information (bits) between the units (each group, and the fused symbol g0*320+g1) and the phones of
the TextGrid tier at the 100 Hz steps. With ../shared it does the same on real BEAT speech: trained on
2_scott_0_2_2, _3_3 and _103_103, scored on the held-out 2_scott_0_1_1 (64 s, its `phones` tier; 2_scott_0_4_4
has phones but no audio). "chance" is the MI with the phones moved half the sequence away, the plug-in
estimator's bias for that many symbols; "excess" = MI - chance, the figure to compare. Last line: one JSON object.

    .venv/bin/python bench/encoders.py [--seconds 60] [--naive-frames 600] [--threads N] [--quick]

--quick is a seconds-long smoke run (an 8 s take, 30 frames of the naive PAE loop, one torch thread, which
on a busy machine avoids OpenMP spin-waiting, 2 training steps of the small VQ-VAE and PAE, each throughput
timed once, the paper vq-wav2vec on 2 s, 5 vq-wav2vec updates on 8 s crops of audio); its figures are
meaningless. GESTUREDB_SHARED points the BEAT part at another shared folder (or at none: it is skipped).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout, installed or not

import flows.settings  # noqa: F401  (quiet model loading, no telemetry)
from pipeline.contract import AUDIO_GROUPS, SAMPLE_RATE, UNITS_PER_GROUP
from pipeline.datasets.beat.names import parse_take_name
from pipeline.datasets.beat.splits import take_splits
from pipeline.demo.corpus import DEMO_TAKES, DemoTake
from pipeline.demo.take import synthesize_take
from pipeline.encoders import gesture_vqvae as gv
from pipeline.encoders import mfcc_units as au
from pipeline.encoders import phase_pae as ph
from pipeline.encoders import vqwav2vec as w2v
from pipeline.encoders.text_minilm import context_texts, load_sentence_encoder
from pipeline.encoders.unit_report import labels_at, phone_scores, step_times, usage_and_perplexity
from pipeline.encoders.vqwav2vec import train as w2vt
from pipeline.formats.audio import load_audio
from pipeline.formats.textgrid import read_textgrid
from pipeline.motion.resample import resample_motion
from pipeline.motion.upper_body import upper_body_rotmat

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("GESTUREDB_SHARED") or ROOT.parent / "shared")
BEAT = SHARED / "fixtures" / "beat"
BEAT_TRAIN = ("2_scott_0_2_2", "2_scott_0_3_3", "2_scott_0_103_103")
BEAT_TEST = "2_scott_0_1_1"


@dataclass
class Clip:
    """Audio with its phone intervals (seconds from the clip's start); phones None for training audio."""

    audio: np.ndarray
    phones: tuple[np.ndarray, np.ndarray, list[str]] | None = None


def _cut(audio: np.ndarray, phones, start_s: float, end_s: float) -> Clip:
    """The part of a take in [start_s, end_s), phones shifted to the cut's start and clipped to it."""
    a, b = round(start_s * SAMPLE_RATE), round(end_s * SAMPLE_RATE)
    starts, ends, labels = (np.asarray(phones[0]), np.asarray(phones[1]), list(phones[2]))
    keep = (ends > start_s) & (starts < end_s)
    return Clip(audio[a:b], (np.clip(starts[keep], start_s, end_s) - start_s,
                             np.clip(ends[keep], start_s, end_s) - start_s, [x for x, k in zip(labels, keep) if k]))


def demo_clips(seconds: float | None) -> tuple[list[Clip], list[Clip]]:
    """(train, test) parts of the demo corpus by BEAT's split rule, each take cut to `seconds` if given."""
    train, test = [], []
    for take in DEMO_TAKES:
        take = replace(take, duration_s=min(take.duration_s, seconds or take.duration_s))
        synth = synthesize_take(take)
        phones = (synth.phones.starts, synth.phones.ends, synth.phones.labels)
        for r in take_splits(parse_take_name(take.take_id), take.duration_s):
            if r.split in ("train", "test"):
                (train if r.split == "train" else test).append(_cut(synth.audio, phones, r.start_s, r.end_s))
    return train, test


def beat_clips(seconds: float | None) -> tuple[list[Clip], list[Clip]] | None:
    """(train, test) real BEAT speech from ../shared, or None when the fixtures are absent."""
    if not all((BEAT / f"{t}.wav").is_file() for t in BEAT_TRAIN + (BEAT_TEST,)):
        return None
    limit = int(seconds * SAMPLE_RATE) if seconds else None
    train = [Clip(load_audio(BEAT / f"{t}.wav").samples[:limit]) for t in BEAT_TRAIN]
    tier = read_textgrid(BEAT / f"{BEAT_TEST}.TextGrid").tiers["phones"]
    audio = load_audio(BEAT / f"{BEAT_TEST}.wav").samples
    return train, [_cut(audio, (tier.starts, tier.ends, tier.labels), 0.0, (limit or len(audio)) / SAMPLE_RATE)]


def unit_report(encode, clips: list[Clip]) -> dict[str, float]:
    """Usage, perplexity, purity and MI (bits) of a unit encoder over labelled clips, per group and fused."""
    units, labels = [], []
    for clip in clips:
        units.append(encode(clip.audio).reshape(-1, AUDIO_GROUPS))
        labels.append(labels_at(step_times(len(clip.audio)), *clip.phones))
    u, lab = np.concatenate(units), np.concatenate(labels)
    out: dict[str, float] = {}
    for name, symbols in (("g0", u[:, 0]), ("g1", u[:, 1]), ("both", au.unit_symbols(u))):
        if name != "both":
            out[f"{name}_used"], out[f"{name}_perplexity"] = usage_and_perplexity(symbols, UNITS_PER_GROUP)
        scores = phone_scores(symbols, lab)
        out[f"{name}_purity"], out[f"{name}_mi_bits"] = scores.purity, scores.mutual_information_bits
        out[f"{name}_chance_bits"] = scores.chance_mi_bits
        out[f"{name}_excess_bits"] = scores.mutual_information_bits - scores.chance_mi_bits
    out["phone_entropy_bits"], out["steps"] = scores.phone_entropy_bits, scores.n_steps
    return out


def compare_units(corpus: str, train: list[Clip], test: list[Clip], w2v_steps: int | None,
                  out: dict[str, float]) -> None:
    """Train vq-wav2vec (small) and MFCC units on `train`, report both on `test`, print the table and ratios."""
    audio = [c.audio for c in train]
    config = w2vt.VqWav2VecTrainConfig.small()
    config = replace(config, steps=w2v_steps, warmup_steps=min(config.warmup_steps, w2v_steps)) if w2v_steps else config
    t0 = time.perf_counter()
    trained = w2vt.train_vqwav2vec(audio, config, device="cpu")
    out[f"{corpus}_w2v_train_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    mfcc = au.fit_mfcc_units(audio, au.MFCCUnitConfig())
    out[f"{corpus}_mfcc_fit_s"] = time.perf_counter() - t0
    reports = {"w2v": unit_report(lambda a: w2v.encode_units_vqwav2vec(trained.model, a), test),
               "mfcc": unit_report(lambda a: au.encode_units(mfcc, a), test)}
    for model, rep in reports.items():
        out.update({f"{corpus}_{model}_{k}": v for k, v in rep.items()})
    hours = sum(len(a) for a in audio) / SAMPLE_RATE
    r = reports["w2v"]
    print(f"units vs phones, {corpus}: trained on {hours:.0f} s, scored on {r['steps']} steps "
          f"(H(phone) {r['phone_entropy_bits']:.2f} bits); vq-wav2vec {config.steps} updates in "
          f"{out[f'{corpus}_w2v_train_s']:.0f} s, contrastive accuracy {trained.metrics['last_accuracy']:.2f}")
    print(f"  {'':10}{'group':>6}{'used':>6}{'perpl':>8}{'purity':>8}{'MI':>7}{'chance':>8}{'excess':>8}")
    for model, rep in reports.items():
        for g in ("g0", "g1", "both"):
            used = f"{rep[f'{g}_used']:>6}{rep[f'{g}_perplexity']:>8.1f}" if g != "both" else f"{'':>14}"
            print(f"  {model:10}{g:>6}{used}{rep[f'{g}_purity']:>8.3f}{rep[f'{g}_mi_bits']:>7.2f}"
                  f"{rep[f'{g}_chance_bits']:>8.2f}{rep[f'{g}_excess_bits']:>8.2f}")
    ratios = []
    for g in ("g0", "g1", "both"):
        for metric in ("purity", "excess_bits"):
            base = reports["mfcc"][f"{g}_{metric}"]
            ratio = reports["w2v"][f"{g}_{metric}"] / base if base > 0 else float("nan")
            out[f"{corpus}_w2v_over_mfcc_{g}_{metric}"] = ratio
            ratios.append(f"{g} {metric.split('_')[0]} {ratio:.2f}x")
    print("  vq-wav2vec / MFCC: " + ", ".join(ratios))


def _timed(fn, repeats=3):
    best, out = float("inf"), None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def throughput(args, train_steps: int, repeats: int, paper_seconds: int) -> dict[str, float]:
    """Encode throughput of every encoder on one synthetic take, printed and returned."""
    synth = synthesize_take(DemoTake("2_scott_0_9_9", 2, args.seconds, 3))
    skel = synth.skeleton
    motion = resample_motion(synth.motion_120fps, list(skel.channels), 120, 60)
    rotmat = upper_body_rotmat(list(skel.names), list(skel.channels), motion)
    frames = rotmat.shape[0]
    out: dict[str, float] = {"frames": frames, "audio_seconds": len(synth.audio) / 16000}

    vq_small = gv.train_vqvae([rotmat], replace(gv.VQVAEConfig.small(), steps=train_steps))
    t, _ = _timed(lambda: gv.encode_takes(vq_small, [rotmat]), repeats)
    out["vqvae_small_frames_s"] = frames / t
    paper_cfg = gv.VQVAEConfig.paper()
    torch.manual_seed(0)
    vq_paper = gv.TrainedVQVAE(gv.GestureVQVAE(paper_cfg).eval(), *gv.fit_normalizer([rotmat]), paper_cfg)
    t, _ = _timed(lambda: gv.encode_takes(vq_paper, [rotmat]), repeats=1)
    out["vqvae_paper_frames_s"] = frames / t

    pae = ph.train_pae([rotmat], replace(ph.PAEConfig.small(), steps=train_steps))
    t_batched, _ = _timed(lambda: ph.encode_phase(pae, rotmat), repeats)
    # The naive loop is slow: time it on 10 s (--naive-frames); its cost per frame does not depend on length.
    short = rotmat[:args.naive_frames]
    t_naive, _ = _timed(lambda: ph.encode_phase_naive(pae, short), repeats=1)
    out["pae_batched_frames_s"] = frames / t_batched
    out["pae_naive_frames_s"] = len(short) / t_naive
    out["pae_batched_over_naive"] = out["pae_batched_frames_s"] / out["pae_naive_frames_s"]

    units = au.fit_mfcc_units([synth.audio], au.MFCCUnitConfig())
    t, _ = _timed(lambda: au.encode_units(units, synth.audio), repeats)
    out["mfcc_units_audio_s_per_s"] = out["audio_seconds"] / t

    small = w2v.VqWav2Vec(w2vt.VqWav2VecTrainConfig.small().model_config())
    t, _ = _timed(lambda: w2v.encode_units_vqwav2vec(small, synth.audio), repeats)
    out["vqwav2vec_small_audio_s_per_s"] = out["audio_seconds"] / t
    ten_s = synth.audio[: paper_seconds * SAMPLE_RATE]  # the 512-channel model is slow on CPU: 10 s of it
    t, _ = _timed(lambda: w2v.encode_units_vqwav2vec(w2v.VqWav2Vec(), ten_s), repeats=1)
    out["vqwav2vec_paper_audio_s_per_s"] = len(ten_s) / SAMPLE_RATE / t

    enc = load_sentence_encoder()
    s, e, w = synth.words
    texts = context_texts(np.asarray(s), np.asarray(e), list(w), frames // 8)
    t, _ = _timed(lambda: enc.encode(texts), repeats=1)
    out["text_contexts_s"] = len(texts) / t
    out["text_unique_fraction"] = len(set(texts)) / len(texts)

    print(f"one take: {frames} frames at 60 fps, {out['audio_seconds']:.0f} s of audio, {args.threads} CPU threads")
    print(f"  VQ-VAE small   {out['vqvae_small_frames_s']:>12,.0f} frames/s")
    print(f"  VQ-VAE paper   {out['vqvae_paper_frames_s']:>12,.0f} frames/s")
    print(f"  PAE batched    {out['pae_batched_frames_s']:>12,.0f} frames/s   naive per-frame loop "
          f"{out['pae_naive_frames_s']:,.0f} frames/s   ratio {out['pae_batched_over_naive']:.0f}x (goal >= 50x)")
    print(f"  MFCC units     {out['mfcc_units_audio_s_per_s']:>12,.0f} audio s/s")
    print(f"  vq-wav2vec     {out['vqwav2vec_small_audio_s_per_s']:>12,.0f} audio s/s small, "
          f"{out['vqwav2vec_paper_audio_s_per_s']:,.1f} audio s/s paper (512 channels)")
    print(f"  text contexts  {out['text_contexts_s']:>12,.0f} contexts/s ({out['text_unique_fraction']:.0%} unique)")
    print("  GPU: none on this machine; paper-profile GPU step time not measured")

    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="length of the synthetic take (at least 5 s)")
    ap.add_argument("--naive-frames", type=int, default=600, help="frames the per-frame PAE loop is timed on")
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 1, help="torch threads (default: all CPUs)")
    ap.add_argument("--quick", action="store_true", help="tiny smoke run: an 8 s take, 30 naive frames, 1 thread")
    ap.add_argument("--parts", default="throughput,units",
                    help="comma-separated: throughput (encode speed per encoder), units (units vs phones)")
    args = ap.parse_args()
    parts = {p.strip() for p in args.parts.split(",") if p.strip()}
    if not parts or parts - {"throughput", "units"}:
        ap.error(f"--parts takes throughput and/or units, not {args.parts!r}")
    # training steps of the small VQ-VAE and PAE, timed runs of each throughput, seconds of the paper vq-wav2vec,
    # vq-wav2vec updates of the unit report (None: its profile's)
    train_steps, repeats, paper_seconds, w2v_steps = 20, 3, 10, None
    if args.quick:  # every model and path once, at sizes that only show they run
        args.seconds, args.naive_frames, args.threads = 8.0, 30, 1
        train_steps, repeats, paper_seconds, w2v_steps = 2, 1, 2, 5
    torch.set_num_threads(args.threads)
    out: dict[str, float] = throughput(args, train_steps, repeats, paper_seconds) if "throughput" in parts else {}
    if "units" not in parts:
        print(json.dumps({k: round(v, 3) if isinstance(v, float) else v for k, v in out.items()}))
        return
    compare_units("demo", *demo_clips(8.0 if args.quick else None), w2v_steps, out)
    beat = beat_clips(10.0 if args.quick else None)
    if beat is None:
        print(f"units vs phones, beat: skipped, no BEAT fixtures under {BEAT}")
    else:
        compare_units("beat", *beat, w2v_steps, out)
    print(json.dumps({k: round(v, 3) if isinstance(v, float) else v for k, v in out.items()}))


if __name__ == "__main__":
    main()
