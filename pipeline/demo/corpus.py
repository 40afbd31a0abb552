"""A small synthetic corpus in the BEAT v0.2.1 layout whose motion follows its speech-like audio.

Timing rule: a take of `duration_s` seconds has round(duration_s * 16000) audio samples and
F = round(duration_s * 120) motion frames, frame i sampled at t = i / 120 s, so F frames of
1/120 s cover the audio exactly when duration_s is a multiple of 1/40 s (every default take is)
and to within half a frame otherwise. The TextGrid's xmax is duration_s.

A take is synthesized by `pipeline/demo/take.py` (speech plan, voice, motion, labels) and written here with
the writers of `pipeline/formats/`.
"""
from __future__ import annotations

from pathlib import Path

from pipeline.datasets.beat.names import BEAT_FPS
from pipeline.demo.take import DemoTake, SynthTake, synthesize_take
from pipeline.formats.annotations import write_emotion_labels, write_semantic_labels
from pipeline.formats.audio import write_wav
from pipeline.formats.bvh import Bvh, write_bvh
from pipeline.formats.textgrid import TextGrid, contiguous_tier, write_textgrid

__all__ = ["DEMO_TAKES", "DemoTake", "write_demo_corpus", "write_take"]

# Splits under BEAT's rule: speaker 2 is a 4-hour speaker (1-8 test, 57-64 val), speaker 10 a
# 1-hour one (1-4 test, 5-8 val, 65 cut in halves test/val).
DEMO_TAKES: tuple[DemoTake, ...] = (
    DemoTake("2_scott_0_1_1", 2, 61.25, 2001),
    DemoTake("2_scott_0_9_9", 2, 57.5, 2009),
    DemoTake("2_scott_0_10_10", 2, 63.75, 2010, annotated=False),
    DemoTake("2_scott_0_57_57", 2, 59.0, 2057),
    DemoTake("10_kieks_0_1_1", 10, 56.25, 10001),
    DemoTake("10_kieks_0_5_5", 10, 62.5, 10005),
    DemoTake("10_kieks_0_9_9", 10, 60.0, 10009),
    DemoTake("10_kieks_0_10_10", 10, 64.25, 10010, annotated=False),
    DemoTake("10_kieks_0_65_65", 10, 58.75, 10065),
)


def write_take(root: str | Path, synth: SynthTake) -> Path:
    """Write one synthesized take as <root>/<speaker_id>/<take_id>.{bvh,wav,TextGrid[,txt,csv]}."""
    base = Path(root) / str(synth.take.speaker_id) / synth.take_id
    base.parent.mkdir(parents=True, exist_ok=True)
    skel = synth.skeleton
    write_bvh(base.with_suffix(".bvh"), Bvh(
        names=list(skel.names), parents=skel.parents, offsets=skel.offsets, channels=list(skel.channels),
        end_site_parents=skel.end_site_parents, end_site_offsets=skel.end_site_offsets,
        frame_time=1.0 / BEAT_FPS, header_frames=synth.motion_120fps.shape[0], motion=synth.motion_120fps))
    # 16-bit PCM: the samples are int16 values / 32768, so the file holds exactly them
    write_wav(base.with_suffix(".wav"), synth.audio)
    xmax = synth.duration_s
    write_textgrid(base.with_suffix(".TextGrid"), TextGrid(0.0, xmax, {
        "words": contiguous_tier("words", synth.words, xmax),
        "phones": contiguous_tier("phones", synth.phones, xmax)}))
    if synth.take.annotated:
        write_semantic_labels(base.with_suffix(".txt"), synth.semantic)
        write_emotion_labels(base.with_suffix(".csv"), synth.emotion)
    return base


def write_demo_corpus(root: str | Path, takes: tuple[DemoTake, ...] = DEMO_TAKES) -> list[Path]:
    """Synthesize and write every take under `root`; returns the take base paths (no extension)."""
    return [write_take(Path(root), synthesize_take(take)) for take in takes]
