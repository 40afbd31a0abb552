"""What a method's row is called, and which encoder profiles it says it ran with.

QPGesture's paper trains its VQ-VAE, its PAE and its vq-wav2vec at the published sizes (or loads fairseq's
vq-wav2vec). A row is called `qpgesture` only when the database's gesture, phase and audio encoders are such:
profile `paper` with the paper profile's configuration, or `loaded` (published weights registered as they are).
Otherwise the name says what ran instead, in brackets: `qpgesture[small]` (all three encoders at the CPU `small`
profile), `qpgesture[mfcc]` (paper encoders, MFCC k-means units), `qpgesture[small,mfcc]`, or, when the
encoders differ, each one's profile: `qpgesture[gesture=small,phase=paper,audio=loaded]`. A `paper` row whose
configuration departs from the paper profile (`train --steps`, `--option`) counts as `custom`. The baselines
keep their names; every table's header line names every encoder's profile (`profiles_line`).
"""
from __future__ import annotations

import hashlib
from collections.abc import Mapping
from typing import Any, Protocol

# QPGesture searches vq-wav2vec units; a database built on other units is another method.
PAPER_AUDIO_KIND = "audio_units_vqwav2vec"
_UNIT_PREFIX = "audio_units_"
FULL_METHOD = "qpgesture"
# Profiles that are the paper's encoders: the paper profile, and published weights registered as they are
# (`train --vqwav2vec vq-wav2vec.pt`: fairseq's LibriSpeech model; the text encoder's pretrained MiniLM), and
# the paper profile trained by `train --released` (the released schedules, normaliser and augmentation).
PAPER_PROFILES = ("paper", "loaded", "released")
CUSTOM = "custom"  # a `paper` row trained with other settings than the paper profile's
# The encoders the full method's search depends on, in the order a name lists them.
SEARCH_ENCODERS = ("gesture", "phase", "audio")
# Fields a paper row may hold without departing from the profile: set per run or per dataset, not per recipe.
_PER_RUN_FIELDS = frozenset({"seed", "feature_dim"})


class EncoderRow(Protocol):
    """What naming reads of an `encoders` row (warehouse.models.EncoderRecord)."""

    kind: str
    profile: str
    config: dict


def profile_departures(record: EncoderRow) -> dict[str, tuple[Any, Any]]:
    """{field: (stored, paper profile's)} for every configuration field where a `paper` row differs from its
    kind's paper profile (seed and feature_dim excepted; fields the row predates are not compared). Empty for
    rows of other profiles and for kinds without a paper profile."""
    if record.profile != "paper":
        return {}
    from pipeline.encoders.registry import encoder_kind

    config_type = encoder_kind(record.kind).config_type
    if config_type is None or not hasattr(config_type, "paper"):
        return {}
    paper = config_type.paper().to_dict()
    return {k: (v, paper[k]) for k, v in sorted(record.config.items())
            if k in paper and k not in _PER_RUN_FIELDS and v != paper[k]}


def encoder_profile(record: EncoderRow | None) -> str | None:
    """The profile an encoder ran at: its row's profile, `custom` for a paper row that departs from the paper
    profile; None without an encoder."""
    if record is None:
        return None
    return CUSTOM if profile_departures(record) else record.profile


def encoder_profiles(encoders: Mapping[str, EncoderRow | None]) -> dict[str, str | None]:
    """{role: profile} of the encoders that ran (gesture, phase, audio, text, fgd), None for a missing one."""
    return {role: encoder_profile(rec) for role, rec in encoders.items()}


def method_label(method: str, audio_kind: str, profiles: Mapping[str, str | None] | None = None) -> str:
    """`qpgesture` with paper (or loaded) gesture, phase and audio encoders and vq-wav2vec units; otherwise the
    profiles and units in brackets: `qpgesture[small]`, `qpgesture[mfcc]`, `qpgesture[small,mfcc]`,
    `qpgesture[gesture=small,phase=paper,audio=loaded]`. `profiles` is encoder_profiles(); without it only the
    units are judged. The baselines keep their names."""
    if method != FULL_METHOD:
        return method
    parts = []
    # MFCC units have one profile of their own (k-means); the units' name says what they are
    roles = [r for r in SEARCH_ENCODERS if r != "audio" or audio_kind == PAPER_AUDIO_KIND]
    ran = {r: (profiles or {}).get(r) for r in roles}
    known = {r: p for r, p in ran.items() if p is not None}
    if any(p not in PAPER_PROFILES for p in known.values()):
        tags = set(known.values())
        if len(tags) == 1 and len(known) == len(roles):
            parts.append(tags.pop())  # every search encoder at one profile: `small`
        else:
            parts.append(",".join(f"{r}={p}" for r, p in known.items()))
    if audio_kind != PAPER_AUDIO_KIND:
        parts.append(audio_kind.removeprefix(_UNIT_PREFIX))
    return f"{FULL_METHOD}[{','.join(parts)}]" if parts else FULL_METHOD


def profiles_line(encoders: Mapping[str, EncoderRow | None]) -> str:
    """One line naming every encoder's profile, e.g. `encoder profiles: gesture small, phase small, audio small
    (audio_units_vqwav2vec), text loaded, fgd small`; a paper row that departs says how."""
    parts = []
    for role, rec in encoders.items():
        if rec is None:
            parts.append(f"{role} none")
            continue
        text = f"{role} {encoder_profile(rec)}"
        departures = profile_departures(rec)
        if departures:
            text += " (paper profile with " + ", ".join(f"{k} {v} instead of {p}" for k, (v, p) in departures.items()) + ")"
        elif role == "audio":
            text += f" ({rec.kind})"
        parts.append(text)
    verdict = ("paper encoders" if all(encoder_profile(encoders.get(r)) in PAPER_PROFILES
                                       for r in SEARCH_ENCODERS if encoders.get(r) is not None)
               else "not the paper's encoders")
    return f"encoder profiles ({verdict}): " + ", ".join(parts)


def query_seed(seed: int, *key: object) -> int:
    """A seed of its own for one query: the run's seed mixed with what identifies the query (take, range, method).

    One seed for every query gave the random baseline the same windows for every query of the same length,
    so two 30 s queries produced identical motion and a standard deviation of exactly 0.
    """
    digest = hashlib.sha256(":".join(str(k) for k in (seed, *key)).encode()).digest()
    return int.from_bytes(digest[:4], "little")
