"""The data contract every stage shares: rates, unit sizes and widths, each named once.

QPGesture's gesture units are 8 frames of 60 fps motion; the search works on 4 s windows of 30 codes,
each carrying 398 vq-wav2vec steps (100 Hz, two groups of 320 units), a 384-value text context per code
and 8 phase channels per frame. Every module that needs one of these numbers imports it from here.
"""
from __future__ import annotations

import numpy as np

# Bumped whenever a stage changes what it writes; takes ingested by another version are re-ingested.
PIPELINE_VERSION = "3"

# Motion
FPS = 60  # frames per second of every stored pose sequence (BEAT's 120 fps BVH is resampled)
FRAMES_PER_CODE = 8  # frames of one gesture unit: the VQ-VAE's three stride-2 stages
UPPER_BODY_JOINT_COUNT = 15
POSE_DIM = 9 * UPPER_BODY_JOINT_COUNT  # 135: a 3x3 rotation matrix per upper-body joint, joint-major

# Audio
SAMPLE_RATE = 16000  # Hz of every decoded waveform
AUDIO_HOP = 160  # samples between vq-wav2vec steps: 100 Hz
AUDIO_RECEPTIVE_FIELD = 465  # samples seen by one vq-wav2vec step
AUDIO_GROUPS = 2  # quantiser groups per step
UNITS_PER_GROUP = 320  # vocabulary of each group
AUDIO_CHUNK_SAMPLES = 4 * SAMPLE_RATE  # samples per stored row of a take's audio (audio_pcm): one 4 s window
PCM_SCALE = 32768  # int16 PCM <-> float: soundfile's scale, so 16-bit sources round-trip exactly

# The 4 s search window
WINDOW_SECONDS = 4
CODES_PER_WINDOW = WINDOW_SECONDS * FPS // FRAMES_PER_CODE  # 30
FRAMES_PER_WINDOW = CODES_PER_WINDOW * FRAMES_PER_CODE  # 240
WINDOW_SAMPLES = WINDOW_SECONDS * SAMPLE_RATE  # 64,000
STEPS_PER_WINDOW = (WINDOW_SAMPLES - AUDIO_RECEPTIVE_FIELD) // AUDIO_HOP + 1  # 398

# Text and phase
TEXT_DIM = 384  # all-MiniLM-L6-v2 / paraphrase-MiniLM-L6-v2 sentence embeddings
TEXT_RADIUS_CODES = 3  # a code's context: the words of codes j-3 .. j+3
PHASE_CHANNELS = 8  # DeepPhase latent channels

# Audio taps of the search: unit offsets int(i * 398 / 30), i = -5..5, truncated toward zero.
TAP_REACH = 5
_TAP_I = np.arange(-TAP_REACH, TAP_REACH + 1)
TAP_OFFSETS = np.sign(_TAP_I) * ((np.abs(_TAP_I) * STEPS_PER_WINDOW) // CODES_PER_WINDOW)
N_TAPS = len(TAP_OFFSETS)  # 11: [-66, -53, -39, -26, -13, 0, 13, 26, 39, 53, 66]

# Paper-profile codebook size (the small profile uses fewer codes).
PAPER_CODES = 512


def frames_for_seconds(seconds: float) -> int:
    """60 fps frames covering `seconds`, rounding up (a partial frame still needs a pose)."""
    return int(np.ceil(seconds * FPS - 1e-9))


def codes_for_seconds(seconds: float) -> int:
    """Gesture codes covering `seconds`, rounding up."""
    return int(np.ceil(seconds * FPS / FRAMES_PER_CODE - 1e-9))


def frame_to_sample(frame: int) -> int:
    """The audio sample at which a 60 fps frame starts."""
    return int(frame * SAMPLE_RATE // FPS)
