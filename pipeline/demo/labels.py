"""A demo take's BEAT labels: semantic gestures on a few stressed words, and the take's emotion."""
from __future__ import annotations

import numpy as np

from pipeline.demo.speech import SpeechPlan
from pipeline.demo.styles import EMOTION_IDS
from pipeline.formats.annotations import LabelIntervals

_SEMANTIC_TYPES = ("beat_align", "deictic_l", "deictic_m", "deictic_h", "iconic_l", "iconic_m", "iconic_h",
                   "metaphoric_l", "metaphoric_m", "metaphoric_h", "habit")
_SEMANTIC_P = np.array([4, 2, 1.5, 1, 1, 1, 0.5, 2, 1.5, 1, 0.5])


def semantic_labels(plan: SpeechPlan, duration: float, rng: np.random.Generator) -> LabelIntervals:
    """Semantic gesture labels on a few stressed content words, 2-8 s apart (times to the millisecond)."""
    kinds, starts, ends, scores, keywords = [], [], [], [], []
    next_t = float(rng.uniform(1.0, 4.0))
    for i in np.flatnonzero(plan.word_stressed):
        if plan.word_start[i] < next_t:
            continue
        kind = str(rng.choice(_SEMANTIC_TYPES, p=_SEMANTIC_P / _SEMANTIC_P.sum()))
        start = round(max(plan.word_start[i] - float(rng.uniform(0.1, 0.4)), 0.0), 3)
        end = round(min(plan.word_end[i] + float(rng.uniform(0.2, 0.6)), duration), 3)
        kinds.append(kind)
        starts.append(start)
        ends.append(end)
        scores.append(round(float(rng.uniform(0.3, 1.0)), 2))
        keywords.append("" if kind in ("beat_align", "habit") else plan.words[i])
        next_t = end + float(rng.uniform(2.0, 8.0))
    return LabelIntervals("semantic", kinds, np.array(starts, np.float64), np.array(ends, np.float64),
                          np.array(scores, np.float64), keywords)


def emotion_labels(plan: SpeechPlan, duration: float, emotion: str) -> LabelIntervals:
    """Emotion labels: the whole take, or a neutral lead-in before the first word of an emotional take."""
    if emotion == "neutral":
        names, starts, ends, ids = ["neutral"], [0.0], [duration], [0]
    else:
        onset = round(float(plan.word_start[0]), 3)
        names, starts, ends, ids = ["neutral", emotion], [0.0, onset], [onset, duration], [0, EMOTION_IDS[emotion]]
    return LabelIntervals("emotion", names, np.array(starts, np.float64), np.array(ends, np.float64),
                          np.array(ids, np.float64), [""] * len(names))
