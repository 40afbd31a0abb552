"""How a demo take sounds: glottal pulses through vowel formants, nasal murmur, fricative hiss and plosive
bursts, rendered from a speech plan at 16 kHz."""
from __future__ import annotations

import numpy as np
from scipy import signal

from pipeline.contract import SAMPLE_RATE
from pipeline.demo.speech import CONS_FRICATIVE, CONS_NASAL, CONS_PLOSIVE, NASAL_FORMANTS, VOWELS, SpeechPlan
from pipeline.demo.styles import Style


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


def render_audio(plan: SpeechPlan, n: int, style: Style, rng: np.random.Generator) -> np.ndarray:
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
    for v, (_, formants) in enumerate(VOWELS):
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
    sel = cons == CONS_NASAL
    if sel.any():
        murmur = _filtered(_glottal(plan.syl_f0[k[sel]]), NASAL_FORMANTS, style.formant_scale)
        sound[sel] = 0.3 * shape[sel] * murmur
    sel = cons == CONS_FRICATIVE
    if sel.any():
        hiss = signal.sosfilt(signal.butter(4, 2500, "high", fs=SAMPLE_RATE, output="sos"), white[sel])
        sound[sel] = 0.5 * hiss * np.sqrt(shape[sel])
    sel = (cons == CONS_PLOSIVE) & (tc >= cdur - 0.015)
    sound[sel] = 0.8 * white[sel] * np.exp(-(tc[sel] - (cdur[sel] - 0.015)) / 0.004)
    out[idx] += plan.syl_loud[k] * sound
    return out


def to_pcm16(x: np.ndarray) -> np.ndarray:
    """Peak-normalise to 0.8 of full scale and quantise to int16."""
    return np.round(x * (0.8 * 32767 / np.abs(x).max())).astype(np.int16)


def rms(audio: np.ndarray, hop: int) -> np.ndarray:
    """RMS of consecutive non-overlapping blocks of `hop` samples."""
    m = audio.shape[0] // hop
    return np.sqrt(np.mean(audio[: m * hop].astype(np.float64).reshape(m, hop) ** 2, axis=1))
