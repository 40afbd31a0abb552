"""A small synthetic corpus in the BEAT v0.2.1 layout whose motion follows its speech-like audio.

Timing rule: a take of `duration_s` seconds has round(duration_s * 16000) audio samples and
F = round(duration_s * 120) motion frames, frame i sampled at t = i / 120 s, so F frames of
1/120 s cover the audio exactly when duration_s is a multiple of 1/40 s (every default take is)
and to within half a frame otherwise. The TextGrid's xmax is duration_s.
"""
from __future__ import annotations

import wave
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np
from scipy import signal
from scipy.ndimage import gaussian_filter1d

from pipeline.beat.names import BEAT_FPS, parse_take_name, take_emotion
from pipeline.beat.skeleton import (
    BEAT_CHANNEL_NAMES,
    BeatSkeleton,
    beat_skeleton,
    speaker_name,
)
from pipeline.contract import SAMPLE_RATE
from pipeline.formats.bvh import Bvh, write_bvh
from pipeline.formats.textgrid import IntervalTier, TextGrid, write_textgrid

__all__ = [
    "BEAT_FPS",
    "DEMO_TAKES",
    "SAMPLE_RATE",
    "DemoTake",
    "Intervals",
    "SynthTake",
    "speaker_name",
    "synthesize_take",
    "write_demo_corpus",
    "write_take",
]


@dataclass(frozen=True)
class DemoTake:
    """One take of the demo corpus: BEAT name, speaker, length and the seed that fixes its content."""

    take_id: str
    speaker_id: int
    duration_s: float
    seed: int
    annotated: bool = True  # write the .txt/.csv labels (some takes lack them, as in BEAT)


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


class Intervals(NamedTuple):
    """Labelled time intervals (seconds) as parallel arrays."""

    starts: np.ndarray
    ends: np.ndarray
    labels: list[str]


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
    semantic: list[tuple[str, float, float, float, float, str]]  # type, start, end, dur, score, keywords
    emotion: list[tuple[str, float, float, float, int]]  # name, start, end, duration, score

    @property
    def take_id(self) -> str:
        """BEAT name of the take."""
        return self.take.take_id

    @property
    def duration_s(self) -> float:
        """Length of the take (audio, TextGrid xmax and motion) in seconds."""
        return self.take.duration_s


# ---------------------------------------------------------------- vocabulary

# Unstressed function words come first; they are also the most frequent.
_FUNCTION = ["the", "a", "and", "to", "of", "i", "you", "it", "that", "in", "is", "we", "was", "for", "this", "they", "on", "with", "but", "so", "be", "have", "not", "at", "as", "or", "if", "my", "what", "are", "just", "can", "do", "all", "there", "would", "me", "your"]
_ONE = ["think", "know", "time", "good", "make", "way", "thing", "day", "year", "work", "life", "world", "home", "school", "house", "hand", "mind", "part", "place", "case", "point", "fact", "word", "game", "book", "friend", "talk", "help", "start", "show", "feel", "try", "call", "keep", "find", "give", "tell", "ask", "need", "want", "come", "look", "use", "put", "mean", "seem", "leave", "turn", "move", "play", "run", "live", "bring", "hold", "stand", "hear", "read", "learn", "change", "grow", "write", "sit", "lose", "pay", "meet", "lead", "set", "speak", "spend", "love", "wait", "serve", "send", "build", "stay", "fall", "cut", "reach", "raise", "pass", "sell", "last", "buy", "big", "small", "long", "great", "right", "old", "young", "high", "best", "sure", "real", "hard", "free", "full", "clear", "strong", "whole", "dark", "cold", "warm", "fast", "slow", "light", "deep", "car", "street", "room", "door", "night", "week", "month", "group", "name", "side", "kind", "head", "face", "eye", "voice", "rule", "law", "team", "job", "land", "food", "air", "sea", "sky", "town", "ground", "plan", "health", "sound", "age", "heart", "war", "art", "truth", "price", "trip", "club", "dream", "smile", "walk"]
_TWO_FIRST = ["people", "really", "little", "very", "always", "money", "problem", "into", "only", "other", "over", "after", "even", "also", "something", "nothing", "never", "maybe", "student", "teacher", "question", "answer", "music", "story", "water", "morning", "evening", "language", "children", "city", "number", "system", "program", "power", "doctor", "market", "moment", "person", "reason", "office", "parent", "letter", "paper", "picture", "river", "table", "window", "garden", "coffee", "dinner", "travel", "happen", "follow", "finish", "open", "wonder", "listen", "promise", "simple", "easy", "happy", "busy", "funny", "pretty", "heavy", "early", "later", "every", "english", "many", "any", "often", "movie", "subject", "pattern", "weekend", "country", "brother", "sister", "mother", "father", "special", "public", "business", "future", "husband", "lucky"]
_TWO_SECOND = ["about", "again", "because", "before", "between", "around", "against", "until", "begin", "enjoy", "believe", "today"]
_THREE_FIRST = ["family", "already", "history", "beautiful", "animal", "possible", "usually", "everything", "somebody", "several", "energy", "library", "exercise", "holiday", "character", "natural", "popular", "personal", "similar", "difficult", "wonderful", "educate", "interest", "government", "restaurant"]
_THREE_SECOND = ["another", "important", "remember", "tomorrow", "example", "position", "decision", "director", "computer", "together", "consider", "continue", "develop"]


class _Word(NamedTuple):
    text: str
    n_syl: int
    stress: int  # index of the stressed syllable, -1 for unstressed function words
    weight: float


def _vocabulary() -> tuple[_Word, ...]:
    """Words with syllable counts, stress and Zipf-like frequencies."""
    groups = ((_FUNCTION, 1, -1), (_ONE, 1, 0), (_TWO_FIRST, 2, 0), (_TWO_SECOND, 2, 1),
              (_THREE_FIRST, 3, 0), (_THREE_SECOND, 3, 1))
    n_content = sum(len(g[0]) for g in groups[1:])
    words: list[_Word] = []
    for texts, n_syl, stress in groups:
        # Function words make up about 45 % of running English; content words share the rest.
        share = 0.45 if stress < 0 else 0.55 * len(texts) / n_content
        ranks = np.arange(1, len(texts) + 1)
        zipf = 1.0 / ranks ** (1.0 if stress < 0 else 0.5)
        for text, w in zip(texts, share * zipf / zipf.sum()):
            words.append(_Word(text, n_syl, stress, float(w)))
    return tuple(words)


_VOCAB = _vocabulary()
_VOCAB_P = np.array([w.weight for w in _VOCAB])
_VOCAB_P /= _VOCAB_P.sum()

# Coarse phone inventory: consonant class -> labels, and vowels with male formants (Hz).
_CONS_NONE, _CONS_PLOSIVE, _CONS_FRICATIVE, _CONS_NASAL = 0, 1, 2, 3
_CONS_LABELS = {_CONS_PLOSIVE: ("P", "T", "K", "B", "D", "G"),
                _CONS_FRICATIVE: ("S", "F", "SH", "TH", "Z", "V", "HH"),
                _CONS_NASAL: ("M", "N", "L")}
_VOWELS = (("AA", (730, 1090, 2440)), ("IY", (270, 2290, 3010)), ("UW", (300, 870, 2240)),
           ("EH", (530, 1840, 2480)), ("AH", (640, 1190, 2390)), ("AE", (660, 1720, 2410)),
           ("ER", (490, 1350, 1690)), ("OW", (570, 840, 2410)))
_NASAL_FORMANTS = (250, 1100, 2300)


def _word_phones(text: str, n_syl: int) -> list[tuple[int, str, int]]:
    """(consonant class, consonant label, vowel index) per syllable, fixed by the word's spelling."""
    # Seeding by the spelling makes every occurrence of a word sound alike, as in real speech.
    rng = np.random.default_rng(zlib.crc32(text.encode()))
    out = []
    for _ in range(n_syl):
        cls = int(rng.choice(4, p=[0.2, 0.35, 0.3, 0.15]))
        label = "" if cls == _CONS_NONE else str(rng.choice(_CONS_LABELS[cls]))
        out.append((cls, label, int(rng.integers(len(_VOWELS)))))
    return out


_PHONES = {w.text: _word_phones(w.text, w.n_syl) for w in _VOCAB}


# ---------------------------------------------------------------- speaker and emotion styles

@dataclass(frozen=True)
class _Style:
    """How a speaker sounds and gestures."""

    f0_hz: float  # mean pitch
    f0_swing: float  # relative intonation range over a phrase
    formant_scale: float  # shorter vocal tracts have higher formants
    syllable_s: float  # mean unstressed syllable length
    p_right: float  # share of strokes made by the right hand alone
    p_both: float  # share made by both hands (the rest: left alone)
    stroke_deg: float  # shoulder flexion of a full-loudness stroke
    sole_cm: float  # ankle-to-floor height added to the leg length for Hips Y


_STYLES = {2: _Style(118.0, 0.18, 1.0, 0.17, 0.55, 0.30, 34.0, 3.0),
           10: _Style(182.0, 0.15, 1.16, 0.16, 0.45, 0.40, 28.0, 3.0)}

# emotion -> (loudness gain, pitch gain, gesture gain), in BEAT's emotion id order 0..7
_EMOTION_STYLE = {"neutral": (1.0, 1.0, 1.0), "happiness": (1.2, 1.1, 1.3), "anger": (1.3, 1.05, 1.45),
                  "sadness": (0.7, 0.92, 0.6), "contempt": (0.9, 0.97, 0.8), "surprise": (1.2, 1.12, 1.3),
                  "fear": (0.9, 1.08, 0.9), "disgust": (1.0, 0.96, 1.0)}
_EMOTION_IDS = {name: i for i, name in enumerate(_EMOTION_STYLE)}


# ---------------------------------------------------------------- speech plan

@dataclass
class _Plan:
    """Syllable, word and phrase tables of a take (times in seconds)."""

    syl_start: np.ndarray
    syl_vstart: np.ndarray  # where the vowel begins (after the consonant)
    syl_end: np.ndarray
    syl_cons: np.ndarray  # consonant class
    syl_vowel: np.ndarray
    syl_stressed: np.ndarray
    syl_loud: np.ndarray
    syl_f0: np.ndarray
    cons_labels: list[str]
    word_start: np.ndarray
    word_end: np.ndarray
    words: list[str]
    word_stressed: np.ndarray
    phrase_start: np.ndarray
    phrase_end: np.ndarray
    phrase_loud: np.ndarray


def _plan_speech(duration: float, style: _Style, emo: tuple[float, float, float],
                 rng: np.random.Generator) -> _Plan:
    """Phrases of words of syllables, separated by pauses, filling the take."""
    syl: list[tuple] = []
    words: list[tuple] = []
    phrases: list[tuple] = []
    t = round(float(rng.uniform(0.4, 0.9)), 2)
    while True:
        n_words = int(rng.integers(4, 15))
        loud = float(rng.uniform(0.35, 1.0)) * emo[0]
        rate = float(rng.uniform(0.85, 1.15))
        picks = rng.choice(len(_VOCAB), size=n_words, p=_VOCAB_P)
        n_syl = sum(_VOCAB[i].n_syl for i in picks)
        phrase_syl: list[tuple] = []
        phrase_words: list[tuple] = []
        tt, k = t, 0
        for wi, vi in enumerate(picks):
            word = _VOCAB[vi]
            w0 = tt
            for s, (cls, clabel, vowel) in enumerate(_PHONES[word.text]):
                pos = k / max(n_syl - 1, 1)  # position in the phrase drives declination
                stressed = s == word.stress
                dur = style.syllable_s * rate * float(rng.uniform(0.75, 1.25)) * (1.35 if stressed else 1.0)
                if wi == n_words - 1 and s == word.n_syl - 1:
                    dur *= 1.4  # phrase-final lengthening
                # Times sit on a 10 ms grid, as forced-aligner output does.
                dur = round(dur, 2)
                cdur = 0.0 if cls == _CONS_NONE else max(round(dur * float(rng.uniform(0.25, 0.4)), 2), 0.02)
                gain = loud * (1.0 - 0.3 * pos) * (1.0 if stressed else 0.6) * float(rng.uniform(0.85, 1.15))
                f0 = style.f0_hz * emo[1] * (1.0 + style.f0_swing * (0.6 - 0.8 * pos)
                                             + (0.1 if stressed else 0.0) + 0.03 * float(rng.standard_normal()))
                phrase_syl.append((tt, tt + cdur, tt + dur, cls, vowel, stressed, gain, f0, clabel))
                tt += dur
                k += 1
            phrase_words.append((w0, tt, word.text, word.stress >= 0))
        if tt > duration - 0.3:
            # The last phrase is cut after the last word that ends in time, leaving a closing silence.
            fits = [w for w in phrase_words if w[1] <= duration - 0.3]
            if fits:
                syl += [x for x in phrase_syl if x[2] <= fits[-1][1]]
                words += fits
                phrases.append((t, fits[-1][1], loud))
            break
        syl += phrase_syl
        words += phrase_words
        phrases.append((t, tt, loud))
        # Mostly short breaths, sometimes a long thinking pause.
        t = round(tt + float(rng.uniform(1.2, 2.8) if rng.random() < 0.2 else rng.uniform(0.3, 1.0)), 2)
    if not words:
        raise ValueError(f"a {duration} s take is too short to hold a word; use at least 3 s")
    cols = list(zip(*syl))
    wcols = list(zip(*words))
    pcols = list(zip(*phrases))

    def grid(x: tuple) -> np.ndarray:
        return np.round(np.array(x, dtype=np.float64), 2)  # undo float drift of the running sums

    return _Plan(
        syl_start=grid(cols[0]), syl_vstart=grid(cols[1]), syl_end=grid(cols[2]),
        syl_cons=np.array(cols[3], dtype=np.int64), syl_vowel=np.array(cols[4], dtype=np.int64),
        syl_stressed=np.array(cols[5], dtype=bool), syl_loud=np.array(cols[6]), syl_f0=np.array(cols[7]),
        cons_labels=list(cols[8]),
        word_start=grid(wcols[0]), word_end=grid(wcols[1]), words=list(wcols[2]),
        word_stressed=np.array(wcols[3], dtype=bool),
        phrase_start=grid(pcols[0]), phrase_end=grid(pcols[1]), phrase_loud=np.array(pcols[2]),
    )


# ---------------------------------------------------------------- audio

def _resonator_bank(formants: tuple[float, ...], scale: float) -> tuple[np.ndarray, np.ndarray]:
    """One IIR filter (b, a) cascading a two-pole resonance per formant."""
    a = np.array([1.0])
    for i, f in enumerate(formants):
        bw = 80.0 + 40.0 * i  # higher formants are broader
        r = np.exp(-np.pi * bw / SAMPLE_RATE)
        a = np.convolve(a, [1.0, -2.0 * r * np.cos(2 * np.pi * f * scale / SAMPLE_RATE), r * r])
    return np.array([1.0, -1.0]), a  # the zero at DC removes the glottal pulses' offset


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _segment_samples(start_s: np.ndarray, end_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sample indices covered by each [start, end) segment, the segment of each, and time into it."""
    s = np.round(start_s * SAMPLE_RATE).astype(np.int64)
    cnt = np.maximum(np.round(end_s * SAMPLE_RATE).astype(np.int64) - s, 0)
    seg = np.repeat(np.arange(s.shape[0]), cnt)
    offset = np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    return s[seg] + offset, seg, offset / SAMPLE_RATE


def _glottal(f0: np.ndarray) -> np.ndarray:
    """Rosenberg-like glottal pulses at the per-sample pitch f0 (Hz)."""
    phase = np.cumsum(f0 / SAMPLE_RATE)
    frac = phase - np.floor(phase)
    return np.where(frac < 0.4, 0.5 - 0.5 * np.cos(np.pi * frac / 0.4),
                    np.where(frac < 0.6, np.cos(0.5 * np.pi * (frac - 0.4) / 0.2), 0.0))


def _filtered(x: np.ndarray, formants: tuple[float, ...], scale: float) -> np.ndarray:
    """x through a formant filter, normalised to unit RMS so vowels differ in colour, not level."""
    y = signal.lfilter(*_resonator_bank(formants, scale), x)
    return y / max(float(np.sqrt(np.mean(y * y))), 1e-12)


def _render_audio(plan: _Plan, n: int, style: _Style, rng: np.random.Generator) -> np.ndarray:
    """Speech-like float64 signal of n samples from the syllable table."""
    out = 0.002 * signal.lfilter([1.0], [1.0, -0.9], rng.standard_normal(n))  # room tone

    # Vowels: glottal pulses, pitch gliding towards the next syllable's, through the vowel's formants.
    idx, k, tv = _segment_samples(plan.syl_vstart, plan.syl_end)
    vdur = (plan.syl_end - plan.syl_vstart)[k]
    f0_next = np.append(plan.syl_f0[1:], plan.syl_f0[-1])
    f0 = plan.syl_f0[k] + 0.4 * (f0_next - plan.syl_f0)[k] * (tv / vdur)
    source = _glottal(f0 * (1.0 + 0.01 * np.sin(2 * np.pi * 5.0 * tv))) + 0.05 * rng.standard_normal(idx.shape[0])
    # Runs of one vowel are filtered as one stream; ringing across a join dies out under the attack.
    vowel = plan.syl_vowel[k]
    voiced = np.zeros(idx.shape[0])
    for v, (_, formants) in enumerate(_VOWELS):
        sel = vowel == v
        if sel.any():
            voiced[sel] = _filtered(source[sel], formants, style.formant_scale)
    env = _smoothstep(tv / 0.025) * _smoothstep((vdur - tv) / 0.06)
    out[idx] += plan.syl_loud[k] * env * voiced

    # Consonants: nasal murmur, fricative hiss, or a plosive's silent closure and release burst.
    idx, k, tc = _segment_samples(plan.syl_start, plan.syl_vstart)
    cdur = (plan.syl_vstart - plan.syl_start)[k]
    cons = plan.syl_cons[k]
    shape = np.sin(np.pi * np.clip(tc / cdur, 0.0, 1.0))
    white = rng.standard_normal(idx.shape[0])
    sound = np.zeros(idx.shape[0])
    sel = cons == _CONS_NASAL
    if sel.any():
        murmur = _filtered(_glottal(plan.syl_f0[k[sel]]), _NASAL_FORMANTS, style.formant_scale)
        sound[sel] = 0.3 * shape[sel] * murmur
    sel = cons == _CONS_FRICATIVE
    if sel.any():
        hiss = signal.sosfilt(signal.butter(4, 2500, "high", fs=SAMPLE_RATE, output="sos"), white[sel])
        sound[sel] = 0.5 * hiss * np.sqrt(shape[sel])
    sel = (cons == _CONS_PLOSIVE) & (tc >= cdur - 0.015)
    sound[sel] = 0.8 * white[sel] * np.exp(-(tc[sel] - (cdur[sel] - 0.015)) / 0.004)
    out[idx] += plan.syl_loud[k] * sound
    return out


def _to_pcm16(x: np.ndarray) -> np.ndarray:
    """Peak-normalise to 0.8 of full scale and quantise to int16."""
    return np.round(x * (0.8 * 32767 / np.abs(x).max())).astype(np.int16)


def _rms(audio: np.ndarray, hop: int) -> np.ndarray:
    """RMS of consecutive non-overlapping blocks of `hop` samples."""
    m = audio.shape[0] // hop
    return np.sqrt(np.mean(audio[: m * hop].astype(np.float64).reshape(m, hop) ** 2, axis=1))


# ---------------------------------------------------------------- motion

def _bumps(n_frames: int, start_s: np.ndarray, length_s: np.ndarray, amp: np.ndarray) -> np.ndarray:
    """Sum of raised-cosine bumps (one per event) sampled at the motion rate."""
    if start_s.shape[0] == 0:
        return np.zeros(n_frames)
    start = np.round(start_s * BEAT_FPS).astype(np.int64)
    length = np.maximum(np.round(length_s * BEAT_FPS).astype(np.int64), 2)
    k = np.arange(length.max())[None, :]
    w = 0.5 - 0.5 * np.cos(2 * np.pi * k / length[:, None])
    idx = start[:, None] + k
    ok = (k < length[:, None]) & (idx >= 0) & (idx < n_frames)
    return np.bincount(idx[ok], weights=(amp[:, None] * w)[ok], minlength=n_frames)


def _slow_noise(rng: np.random.Generator, n_frames: int, n: int, sigma_s: float) -> np.ndarray:
    """(n_frames, n) smooth unit-variance noise with a Gaussian correlation time of sigma_s."""
    x = gaussian_filter1d(rng.standard_normal((n_frames, n)), sigma_s * BEAT_FPS, axis=0, mode="reflect")
    return x / x.std(axis=0, keepdims=True)


_COL = {name: i for i, name in enumerate(BEAT_CHANNEL_NAMES)}
_FINGERS = ("Index", "Middle", "Ring", "Pinky")
_CURL_DEG = (12.0, 22.0, 16.0, 6.0)  # per phalanx 1..4: a relaxed, slightly closed hand


def _col(joint: str, axis: str) -> int:
    return _COL[f"{joint}_{axis}rotation"]


def _rest_pose(skel: BeatSkeleton, style: _Style) -> np.ndarray:
    """(228,) standing pose: arms hanging by the sides, elbows a little bent, fingers curled."""
    pose = np.zeros(len(BEAT_CHANNEL_NAMES))
    # Floor contact: the leg chain's vertical offsets plus the ankle-to-sole height.
    leg = -sum(skel.offsets[skel.index(j), 1] for j in ("RightLeg", "RightFoot", "RightForeFoot"))
    pose[_COL["Hips_Yposition"]] = leg + style.sole_cm
    for side, sign in (("Right", 1.0), ("Left", -1.0)):
        # T-pose arms point along -X (right) / +X (left); Z rotation swings them down to the hips.
        pose[_col(f"{side}Arm", "Z")] = sign * 76.0
        pose[_col(f"{side}Arm", "X")] = -6.0  # a touch forward of the body
        pose[_col(f"{side}ForeArm", "Y")] = sign * 18.0  # elbow flexion towards the front
        pose[_col(f"{side}Hand", "Z")] = sign * 6.0
        for finger in _FINGERS:
            for p, curl in enumerate(_CURL_DEG, start=1):
                pose[_col(f"{side}Hand{finger}{p}", "Z")] = sign * curl
        for p, (y, z) in enumerate(((10.0, 5.0), (8.0, 8.0), (4.0, 10.0), (0.0, 4.0)), start=1):
            pose[_col(f"{side}HandThumb{p}", "Y")] = sign * y
            pose[_col(f"{side}HandThumb{p}", "Z")] = sign * z
    pose[_col("Spine", "X")] = 2.0
    pose[_col("Neck", "X")] = -3.0
    pose[_col("Head", "X")] = 2.0
    return pose


def _render_motion(plan: _Plan, n_frames: int, skel: BeatSkeleton, style: _Style, gesture_gain: float,
                   rng: np.random.Generator) -> np.ndarray:
    """(F, 228) motion: rest pose + breathing/sway + head nods and arm strokes on stressed syllables."""
    t = np.arange(n_frames) / BEAT_FPS
    m = np.tile(_rest_pose(skel, style), (n_frames, 1))

    # Strokes: one per stressed syllable, led slightly ahead of it (gesture anticipates speech).
    on = plan.syl_start[plan.syl_stressed]
    amp = plan.syl_loud[plan.syl_stressed] * gesture_gain
    n = on.shape[0]
    length = rng.uniform(0.3, 0.6, n)
    lead = rng.uniform(-0.02, 0.08, n)
    hand = rng.choice(3, size=n, p=[style.p_right, style.p_both, 1.0 - style.p_right - style.p_both])
    # Each stroke mixes three movement directions, so gestures are not all alike.
    mix = rng.dirichlet([2.0, 1.0, 1.0], size=n)
    for side, sign, uses in (("Right", 1.0, hand != 2), ("Left", -1.0, hand != 0)):
        a = amp * uses * (1.0 if side == "Right" else 0.85)
        flex, abduct, twist = (np.tanh(_bumps(n_frames, on - lead, length, a * mix[:, g])) for g in range(3))
        m[:, _col(f"{side}Arm", "X")] -= style.stroke_deg * flex
        m[:, _col(f"{side}ForeArm", "Y")] += sign * 1.6 * style.stroke_deg * flex
        m[:, _col(f"{side}Arm", "Z")] -= sign * 0.8 * style.stroke_deg * abduct
        m[:, _col(f"{side}ForeArm", "Y")] += sign * 0.6 * style.stroke_deg * abduct
        m[:, _col(f"{side}ForeArm", "X")] += sign * 40.0 * twist
        m[:, _col(f"{side}ForeArm", "Y")] += sign * 0.9 * style.stroke_deg * twist
        m[:, _col(f"{side}Hand", "Z")] += sign * 12.0 * (flex - twist)
        m[:, _col(f"{side}Hand", "X")] += 8.0 * abduct

    # Unstressed syllables get small beats of the forearm and wrist, so every syllable moves a little.
    weak = ~plan.syl_stressed
    beat = np.tanh(_bumps(n_frames, plan.syl_start[weak], np.full(int(weak.sum()), 0.25),
                          plan.syl_loud[weak] * gesture_gain))
    for side, sign, gain in (("Right", 1.0, 1.0), ("Left", -1.0, 0.6)):
        m[:, _col(f"{side}ForeArm", "Y")] += sign * gain * 0.5 * style.stroke_deg * beat
        m[:, _col(f"{side}Hand", "Z")] += sign * gain * 10.0 * beat

    # Between strokes of a phrase the hands stay raised a little in the gesture space.
    active = np.zeros(n_frames)
    for s, e, loud in zip(plan.phrase_start, plan.phrase_end, plan.phrase_loud):
        active[int(s * BEAT_FPS): int(e * BEAT_FPS)] = loud * gesture_gain
    hold = gaussian_filter1d(active, 0.3 * BEAT_FPS)
    for side, sign in (("Right", 1.0), ("Left", -1.0)):
        m[:, _col(f"{side}ForeArm", "Y")] += sign * 20.0 * hold
        m[:, _col(f"{side}Arm", "X")] -= 8.0 * hold
    m[:, _col("Spine1", "X")] += 2.0 * hold  # lean in while talking

    # Head nods on every stressed syllable, bigger when louder.
    nod = _bumps(n_frames, on - 0.03, np.full(n, 0.3), amp)
    m[:, _col("Head", "X")] += 5.0 * nod
    m[:, _col("Neck", "X")] += 1.5 * nod

    # Breathing and slow postural sway.
    breath = np.sin(2 * np.pi * rng.uniform(0.22, 0.3) * t + rng.uniform(0, 2 * np.pi))
    m[:, _col("Spine", "X")] += 0.6 * breath
    m[:, _col("Spine1", "X")] += 0.4 * breath
    m[:, _COL["Hips_Yposition"]] += 0.15 * breath
    sway_cols = [_COL["Hips_Xposition"], _COL["Hips_Zposition"], _col("Hips", "Y"), _col("Hips", "Z"),
                 _col("Spine2", "Z"), _col("Neck", "Y"), _col("Head", "Y"), _col("Head", "Z")]
    m[:, sway_cols] += _slow_noise(rng, n_frames, len(sway_cols), 0.8) * [0.8, 0.8, 2.0, 0.5, 0.7, 3.0, 2.0, 1.0]
    # Capture-like tremor on the arms so rest is never perfectly still.
    arm_cols = [_col(f"{s}{j}", a) for s in ("Right", "Left") for j in ("Arm", "ForeArm", "Hand") for a in "XYZ"]
    m[:, arm_cols] += 0.3 * _slow_noise(rng, n_frames, len(arm_cols), 0.06)
    return m.astype(np.float32)


# ---------------------------------------------------------------- labels

_SEMANTIC_TYPES = ("beat_align", "deictic_l", "deictic_m", "deictic_h", "iconic_l", "iconic_m", "iconic_h",
                   "metaphoric_l", "metaphoric_m", "metaphoric_h", "habit")
_SEMANTIC_P = np.array([4, 2, 1.5, 1, 1, 1, 0.5, 2, 1.5, 1, 0.5])


def _semantic_rows(plan: _Plan, duration: float, rng: np.random.Generator) -> list[tuple]:
    """Semantic gesture labels on a few stressed content words, 2-8 s apart."""
    rows = []
    next_t = float(rng.uniform(1.0, 4.0))
    for i in np.flatnonzero(plan.word_stressed):
        if plan.word_start[i] < next_t:
            continue
        kind = str(rng.choice(_SEMANTIC_TYPES, p=_SEMANTIC_P / _SEMANTIC_P.sum()))
        start = round(max(plan.word_start[i] - float(rng.uniform(0.1, 0.4)), 0.0), 3)
        end = round(min(plan.word_end[i] + float(rng.uniform(0.2, 0.6)), duration), 3)
        keywords = "" if kind in ("beat_align", "habit") else plan.words[i]
        rows.append((kind, start, end, round(end - start, 3), round(float(rng.uniform(0.3, 1.0)), 2), keywords))
        next_t = end + float(rng.uniform(2.0, 8.0))
    return rows


def _emotion_rows(plan: _Plan, duration: float, emotion: str) -> list[tuple]:
    """Emotion labels: the whole take, or a neutral lead-in before the first word of an emotional take."""
    if emotion == "neutral":
        return [("neutral", 0.0, duration, duration, 0)]
    onset = round(float(plan.word_start[0]), 3)
    return [("neutral", 0.0, onset, onset, 0),
            (emotion, onset, duration, round(duration - onset, 3), _EMOTION_IDS[emotion])]


def _num(x: float) -> str:
    """Shortest decimal text of a label time or score (at most 3 decimals)."""
    s = f"{x:.3f}".rstrip("0")
    return s + "0" if s.endswith(".") else s


# ---------------------------------------------------------------- public API

def synthesize_take(take: DemoTake) -> SynthTake:
    """Synthesize audio, words, phones, labels and motion of one take (deterministic in its seed)."""
    name = parse_take_name(take.take_id)
    if name.speaker_id != take.speaker_id or name.speaker_name != speaker_name(take.speaker_id):
        raise ValueError(f"take {take.take_id!r} does not belong to speaker {take.speaker_id} "
                         f"({speaker_name(take.speaker_id)})")
    if take.speaker_id not in _STYLES:
        raise ValueError(f"no demo style for speaker {take.speaker_id}; choose one of {sorted(_STYLES)}")
    style, emotion = _STYLES[take.speaker_id], take_emotion(name)
    emo = _EMOTION_STYLE[emotion]
    skel = beat_skeleton(take.speaker_id)
    # Independent streams, so changing one stage's draws leaves the others' content alone.
    plan_rng, audio_rng, motion_rng, label_rng = (np.random.default_rng([take.seed, i]) for i in range(4))
    plan = _plan_speech(take.duration_s, style, emo, plan_rng)

    n_samples = int(round(take.duration_s * SAMPLE_RATE))
    pcm = _to_pcm16(_render_audio(plan, n_samples, style, audio_rng))
    audio = pcm.astype(np.float32) / 32768.0
    n_frames = int(round(take.duration_s * BEAT_FPS))
    motion = _render_motion(plan, n_frames, skel, style, emo[2], motion_rng)

    has_cons = plan.syl_vstart > plan.syl_start
    vowel_labels = [_VOWELS[v][0] + ("1" if s else "0") for v, s in zip(plan.syl_vowel, plan.syl_stressed)]
    ph_start = np.concatenate([plan.syl_start[has_cons], plan.syl_vstart])
    ph_end = np.concatenate([plan.syl_vstart[has_cons], plan.syl_end])
    ph_label = [c for c, h in zip(plan.cons_labels, has_cons) if h] + vowel_labels
    order = np.argsort(ph_start, kind="stable")
    return SynthTake(
        take=take, audio=audio,
        words=Intervals(plan.word_start, plan.word_end, plan.words),
        phones=Intervals(ph_start[order], ph_end[order], [ph_label[i] for i in order]),
        syllable_onsets_s=plan.syl_start, syllable_ends_s=plan.syl_end,
        syllable_loudness=plan.syl_loud, syllable_stressed=plan.syl_stressed,
        rms_100hz=_rms(audio, SAMPLE_RATE // 100), motion_120fps=motion, skeleton=skel,
        semantic=_semantic_rows(plan, take.duration_s, label_rng),
        emotion=_emotion_rows(plan, take.duration_s, emotion),
    )


def _contiguous_tier(name: str, iv: Intervals, xmax: float) -> IntervalTier:
    """An IntervalTier covering [0, xmax] with empty marks in the gaps between `iv`."""
    # Snap to microseconds so boundaries written and re-read compare equal.
    s, e = np.round(iv.starts, 6), np.round(iv.ends, 6)
    edges = np.concatenate([[0.0], np.ravel(np.column_stack([s, e])), [xmax]])
    labels = [lab for pair in zip([""] * len(iv.labels), iv.labels) for lab in pair] + [""]
    keep = np.diff(edges) > 1e-9  # drop zero-length gaps between abutting intervals
    return IntervalTier(name, edges[:-1][keep], edges[1:][keep], [lab for lab, k in zip(labels, keep) if k])


def _write_wav(path: Path, pcm: np.ndarray) -> None:
    """16 kHz mono 16-bit PCM WAV with the plain 44-byte header."""
    with wave.open(str(path), "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(SAMPLE_RATE)
        w.writeframes(pcm.astype("<i2").tobytes())


def write_take(root: str | Path, synth: SynthTake) -> Path:
    """Write one synthesized take as <root>/<speaker_id>/<take_id>.{bvh,wav,TextGrid[,txt,csv]}."""
    base = Path(root) / str(synth.take.speaker_id) / synth.take_id
    base.parent.mkdir(parents=True, exist_ok=True)
    skel = synth.skeleton
    write_bvh(base.with_suffix(".bvh"), Bvh(
        names=list(skel.names), parents=skel.parents, offsets=skel.offsets, channels=list(skel.channels),
        end_site_parents=skel.end_site_parents, end_site_offsets=skel.end_site_offsets,
        frame_time=1.0 / BEAT_FPS, header_frames=synth.motion_120fps.shape[0], motion=synth.motion_120fps))
    _write_wav(base.with_suffix(".wav"), np.round(synth.audio * 32768.0).astype(np.int16))
    xmax = synth.duration_s
    write_textgrid(base.with_suffix(".TextGrid"), TextGrid(0.0, xmax, {
        "words": _contiguous_tier("words", synth.words, xmax),
        "phones": _contiguous_tier("phones", synth.phones, xmax)}))
    if synth.take.annotated:
        # Rows without keywords (beats, habits) end after the score, with no trailing TAB.
        sem = "".join("\t".join([k, _num(s), _num(e), _num(d), _num(sc)] + ([kw] if kw else [])) + "\n"
                      for k, s, e, d, sc, kw in synth.semantic)
        base.with_suffix(".txt").write_text(sem, encoding="utf-8")
        emo = "".join(",".join([n, _num(s), _num(e), _num(d), str(sc)]) + "\n" for n, s, e, d, sc in synth.emotion)
        base.with_suffix(".csv").write_text(emo, encoding="utf-8")
    return base


def write_demo_corpus(root: str | Path, takes: tuple[DemoTake, ...] = DEMO_TAKES) -> list[Path]:
    """Synthesize and write every take under `root`; returns the take base paths (no extension)."""
    return [write_take(Path(root), synthesize_take(take)) for take in takes]
