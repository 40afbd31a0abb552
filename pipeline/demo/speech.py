"""What a demo take says and when: a Zipf-like vocabulary of stressed words, coarse phones, and the plan of
phrases, words and syllables (on a 10 ms grid, as forced-aligner output is) that fills a take."""
from __future__ import annotations

import zlib
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from pipeline.demo.styles import Style


class Intervals(NamedTuple):
    """Labelled time intervals (seconds) as parallel arrays."""

    starts: np.ndarray
    ends: np.ndarray
    labels: list[str]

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
CONS_NONE, CONS_PLOSIVE, CONS_FRICATIVE, CONS_NASAL = 0, 1, 2, 3
_CONS_LABELS = {CONS_PLOSIVE: ("P", "T", "K", "B", "D", "G"),
                CONS_FRICATIVE: ("S", "F", "SH", "TH", "Z", "V", "HH"),
                CONS_NASAL: ("M", "N", "L")}
VOWELS = (("AA", (730, 1090, 2440)), ("IY", (270, 2290, 3010)), ("UW", (300, 870, 2240)),
           ("EH", (530, 1840, 2480)), ("AH", (640, 1190, 2390)), ("AE", (660, 1720, 2410)),
           ("ER", (490, 1350, 1690)), ("OW", (570, 840, 2410)))
NASAL_FORMANTS = (250, 1100, 2300)


def _word_phones(text: str, n_syl: int) -> list[tuple[int, str, int]]:
    """(consonant class, consonant label, vowel index) per syllable, fixed by the word's spelling."""
    # Seeding by the spelling makes every occurrence of a word sound alike, as in real speech.
    rng = np.random.default_rng(zlib.crc32(text.encode()))
    out = []
    for _ in range(n_syl):
        cls = int(rng.choice(4, p=[0.2, 0.35, 0.3, 0.15]))
        label = "" if cls == CONS_NONE else str(rng.choice(_CONS_LABELS[cls]))
        out.append((cls, label, int(rng.integers(len(VOWELS)))))
    return out


_PHONES = {w.text: _word_phones(w.text, w.n_syl) for w in _VOCAB}


@dataclass
class SpeechPlan:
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


def plan_speech(duration: float, style: Style, emo: tuple[float, float, float],
                rng: np.random.Generator) -> SpeechPlan:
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
                cdur = 0.0 if cls == CONS_NONE else max(round(dur * float(rng.uniform(0.25, 0.4)), 2), 0.02)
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

    return SpeechPlan(
        syl_start=grid(cols[0]), syl_vstart=grid(cols[1]), syl_end=grid(cols[2]),
        syl_cons=np.array(cols[3], dtype=np.int64), syl_vowel=np.array(cols[4], dtype=np.int64),
        syl_stressed=np.array(cols[5], dtype=bool), syl_loud=np.array(cols[6]), syl_f0=np.array(cols[7]),
        cons_labels=list(cols[8]),
        word_start=grid(wcols[0]), word_end=grid(wcols[1]), words=list(wcols[2]),
        word_stressed=np.array(wcols[3], dtype=bool),
        phrase_start=grid(pcols[0]), phrase_end=grid(pcols[1]), phrase_loud=np.array(pcols[2]),
    )


def word_intervals(plan: SpeechPlan) -> Intervals:
    """The plan's spoken words (no silences), in time order."""
    return Intervals(plan.word_start, plan.word_end, plan.words)


def phone_intervals(plan: SpeechPlan) -> Intervals:
    """The plan's phones in time order: each syllable's consonant when it has one, then its vowel (1: stressed)."""
    has_cons = plan.syl_vstart > plan.syl_start
    vowel_labels = [VOWELS[v][0] + ("1" if s else "0") for v, s in zip(plan.syl_vowel, plan.syl_stressed)]
    starts = np.concatenate([plan.syl_start[has_cons], plan.syl_vstart])
    ends = np.concatenate([plan.syl_vstart[has_cons], plan.syl_end])
    labels = [c for c, h in zip(plan.cons_labels, has_cons) if h] + vowel_labels
    order = np.argsort(starts, kind="stable")
    return Intervals(starts[order], ends[order], [labels[i] for i in order])
