"""One demo take: its BEAT name, speaker, length and seed (`DemoTake`), and everything synthesized for it
(`SynthTake`: speech audio, words, phones, labels and motion that follows the speech)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.contract import SAMPLE_RATE
from pipeline.datasets.beat.names import BEAT_FPS, parse_take_name, take_emotion
from pipeline.datasets.beat.skeleton import BeatSkeleton, beat_skeleton, speaker_name
from pipeline.demo.labels import emotion_labels, semantic_labels
from pipeline.demo.motion import render_motion
from pipeline.demo.speech import Intervals, phone_intervals, plan_speech, word_intervals
from pipeline.demo.styles import EMOTION_STYLE, STYLES
from pipeline.demo.voice import render_audio, rms, to_pcm16
from pipeline.formats.annotations import LabelIntervals


@dataclass(frozen=True)
class DemoTake:
    """One take of the demo corpus: BEAT name, speaker, length and the seed that fixes its content."""

    take_id: str
    speaker_id: int
    duration_s: float
    seed: int
    annotated: bool = True  # write the .txt/.csv labels (some takes lack them, as in BEAT)


@dataclass
class SynthTake:
    """Everything synthesized for one take, before it is written to files."""

    take: DemoTake
    audio: np.ndarray  # (N,) float32 at 16 kHz, exactly the 16-bit values the WAV holds (/32768)
    words: Intervals  # spoken words only (no silences)
    phones: Intervals  # coarse phones, one consonant and one vowel per syllable at most
    syllable_onsets_s: np.ndarray  # (S,)
    syllable_ends_s: np.ndarray  # (S,)
    syllable_loudness: np.ndarray  # (S,) relative loudness 0..~1.3 the syllable was rendered at
    syllable_stressed: np.ndarray  # (S,) bool; stressed syllables carry the arm strokes
    rms_100hz: np.ndarray  # (N // 160,) RMS envelope of `audio` in 10 ms hops
    motion_120fps: np.ndarray  # (F, 228) float32, BEAT channel order, cm and degrees
    skeleton: BeatSkeleton
    semantic: LabelIntervals  # gesture type, start, end, score, keywords
    emotion: LabelIntervals  # emotion name, start, end, BEAT emotion id as the score

    @property
    def take_id(self) -> str:
        """BEAT name of the take."""
        return self.take.take_id

    @property
    def duration_s(self) -> float:
        """Length of the take (audio, TextGrid xmax and motion) in seconds."""
        return self.take.duration_s


def synthesize_take(take: DemoTake) -> SynthTake:
    """Synthesize audio, words, phones, labels and motion of one take (deterministic in its seed)."""
    name = parse_take_name(take.take_id)
    if name.speaker_id != take.speaker_id or name.speaker_name != speaker_name(take.speaker_id):
        raise ValueError(f"take {take.take_id!r} does not belong to speaker {take.speaker_id} "
                         f"({speaker_name(take.speaker_id)})")
    if take.speaker_id not in STYLES:
        raise ValueError(f"no demo style for speaker {take.speaker_id}; choose one of {sorted(STYLES)}")
    style, emotion = STYLES[take.speaker_id], take_emotion(name)
    emo = EMOTION_STYLE[emotion]
    skel = beat_skeleton(take.speaker_id)
    # Independent streams, so changing one stage's draws leaves the others' content alone.
    plan_rng, audio_rng, motion_rng, label_rng = (np.random.default_rng([take.seed, i]) for i in range(4))
    plan = plan_speech(take.duration_s, style, emo, plan_rng)

    n_samples = int(round(take.duration_s * SAMPLE_RATE))
    pcm = to_pcm16(render_audio(plan, n_samples, style, audio_rng))
    audio = pcm.astype(np.float32) / 32768.0
    n_frames = int(round(take.duration_s * BEAT_FPS))
    motion = render_motion(plan, n_frames, skel, style, emo[2], motion_rng)
    return SynthTake(
        take=take, audio=audio, words=word_intervals(plan), phones=phone_intervals(plan),
        syllable_onsets_s=plan.syl_start, syllable_ends_s=plan.syl_end,
        syllable_loudness=plan.syl_loud, syllable_stressed=plan.syl_stressed,
        rms_100hz=rms(audio, SAMPLE_RATE // 100), motion_120fps=motion, skeleton=skel,
        semantic=semantic_labels(plan, take.duration_s, label_rng),
        emotion=emotion_labels(plan, take.duration_s, emotion),
    )
