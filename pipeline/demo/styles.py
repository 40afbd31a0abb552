"""How each demo speaker sounds and gestures, and how each BEAT emotion changes it."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Style:
    """How a speaker sounds and gestures."""

    f0_hz: float  # mean pitch
    f0_swing: float  # relative intonation range over a phrase
    formant_scale: float  # shorter vocal tracts have higher formants
    syllable_s: float  # mean unstressed syllable length
    p_right: float  # share of strokes made by the right hand alone
    p_both: float  # share made by both hands (the rest: left alone)
    stroke_deg: float  # shoulder flexion of a full-loudness stroke
    sole_cm: float  # ankle-to-floor height added to the leg length for Hips Y


STYLES = {2: Style(118.0, 0.18, 1.0, 0.17, 0.55, 0.30, 34.0, 3.0),
          10: Style(182.0, 0.15, 1.16, 0.16, 0.45, 0.40, 28.0, 3.0)}

# emotion -> (loudness gain, pitch gain, gesture gain), in BEAT's emotion id order 0..7
EMOTION_STYLE = {"neutral": (1.0, 1.0, 1.0), "happiness": (1.2, 1.1, 1.3), "anger": (1.3, 1.05, 1.45),
                 "sadness": (0.7, 0.92, 0.6), "contempt": (0.9, 0.97, 0.8), "surprise": (1.2, 1.12, 1.3),
                 "fear": (0.9, 1.08, 0.9), "disgust": (1.0, 0.96, 1.0)}
EMOTION_IDS = {name: i for i, name in enumerate(EMOTION_STYLE)}
