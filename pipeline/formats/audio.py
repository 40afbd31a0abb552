"""Decode speech audio of any container/bit depth to mono float32 at a target rate."""
from __future__ import annotations

from dataclasses import dataclass
from math import gcd
from pathlib import Path

import numpy as np
import soundfile as sf

from pipeline.contract import SAMPLE_RATE
from pipeline.errors import AudioError

# libsndfile names the same RIFF/WAVE container 'WAVEX' when the fmt chunk is
# WAVE_FORMAT_EXTENSIBLE, so each sniffed container maps to the names it may report.
_LIBSNDFILE_NAMES: dict[str, frozenset[str]] = {
    "WAV": frozenset({"WAV", "WAVEX"}),
    "RF64": frozenset({"RF64"}),
    "MP3": frozenset({"MP3"}),
    "FLAC": frozenset({"FLAC"}),
    "OGG": frozenset({"OGG"}),
    "AIFF": frozenset({"AIFF"}),
    "CAF": frozenset({"CAF"}),
    "AU": frozenset({"AU"}),
}

_FLOAT_SUBTYPES = frozenset({"FLOAT", "DOUBLE"})
# Float files may legitimately peak slightly above full scale; a peak this far above it
# means integer sample values were stored as floats, and clipping them would be garbage.
_MAX_FLOAT_PEAK = 4.0
_INTEGER_WRITE_SUBTYPES = frozenset({"PCM_S8", "PCM_U8", "PCM_16", "PCM_24", "PCM_32"})


@dataclass
class DecodedAudio:
    """Mono float32 samples in [-1, 1] plus what the source file really held."""

    samples: np.ndarray
    sample_rate: int
    source_format: str
    source_subtype: str
    source_sample_rate: int
    source_channels: int

    @property
    def duration_s(self) -> float:
        """Length of the decoded signal in seconds."""
        return self.samples.shape[0] / self.sample_rate


def _id3_end(head: bytes) -> int:
    """Byte offset just past an ID3v2 tag whose 10-byte header is `head`."""
    # ID3v2 sizes are "synchsafe": 7 useful bits per byte so the tag never fakes a frame sync.
    b = head[6:10]
    size = (b[0] & 0x7F) << 21 | (b[1] & 0x7F) << 14 | (b[2] & 0x7F) << 7 | (b[3] & 0x7F)
    footer = 10 if head[5] & 0x10 else 0
    return 10 + size + footer


def _is_mpeg_frame_sync(b: bytes) -> bool:
    """True when `b` starts with a plausible MPEG audio frame header."""
    if len(b) < 3 or b[0] != 0xFF or (b[1] & 0xE0) != 0xE0:
        return False
    version = (b[1] >> 3) & 0x3
    layer = (b[1] >> 1) & 0x3
    bitrate = b[2] >> 4
    rate = (b[2] >> 2) & 0x3
    # layer 0 is AAC/ADTS (same 0xFFF sync), version 1 and the all-ones indices are reserved
    return version != 1 and layer != 0 and bitrate != 0xF and rate != 0x3


def sniff_audio_format(path: str | Path) -> str:
    """Name the real container of `path` from its magic bytes, ignoring the extension."""
    path = Path(path)
    try:
        with path.open("rb") as fh:
            head = fh.read(12)
            if head[:3] == b"ID3" and len(head) >= 10:
                fh.seek(_id3_end(head))
                after = fh.read(4)
                # FLAC files occasionally carry a leading ID3 tag too
                return "FLAC" if after == b"fLaC" else "MP3"
    except FileNotFoundError:
        raise AudioError(path, "file not found") from None
    except IsADirectoryError:
        raise AudioError(path, "is a directory, not an audio file") from None
    except OSError as exc:
        raise AudioError(path, f"cannot be read: {exc.strerror or exc}") from None

    if not head:
        raise AudioError(path, "file is empty (0 bytes)")
    if head[:4] in (b"RIFF", b"RF64") and len(head) < 12:
        raise AudioError(path, f"{head[:4].decode()} header truncated: file has {len(head)} bytes")
    if head[:4] == b"RIFF":
        if head[8:12] == b"WAVE":
            return "WAV"
        raise AudioError(path, f"RIFF container of form {head[8:12]!r}, not WAVE audio")
    if head[:4] in (b"RF64", b"BW64") and head[8:12] == b"WAVE":
        return "RF64"
    if head[:4] == b"fLaC":
        return "FLAC"
    if head[:4] == b"OggS":
        return "OGG"
    if head[:4] == b"FORM" and head[8:12] in (b"AIFF", b"AIFC"):
        return "AIFF"
    if head[:4] == b"caff":
        return "CAF"
    if head[:4] == b".snd":
        return "AU"
    if _is_mpeg_frame_sync(head):
        return "MP3"
    looks_text = all(32 <= c < 127 or c in (9, 10, 13) for c in head)
    hint = " (looks like text)" if looks_text else ""
    raise AudioError(
        path,
        f"unrecognised audio format{hint}; first bytes {head[:8].hex(' ')} match no known "
        "container (RIFF/WAVE, RF64, ID3/MPEG, fLaC, OggS, AIFF, CAF, AU)",
    )


def _decode(path: Path, sniffed: str) -> tuple[np.ndarray, str, int, int]:
    """Read all frames as float32 (frames, channels) plus subtype, rate and channel count."""
    try:
        with sf.SoundFile(str(path)) as fh:
            fmt, subtype = fh.format, fh.subtype
            rate, channels = fh.samplerate, fh.channels
            data = fh.read(dtype="float32", always_2d=True)
    except sf.LibsndfileError as exc:
        reason = f"libsndfile: {exc.error_string}"
        raise AudioError(path, f"{sniffed} data cannot be decoded ({reason})") from None
    except (RuntimeError, ValueError) as exc:
        raise AudioError(path, f"{sniffed} data cannot be decoded ({exc})") from None
    # soundfile refuses an explicit format for existing files, so instead of forcing one we
    # insist that libsndfile's own probe agrees with the magic bytes.
    if fmt not in _LIBSNDFILE_NAMES.get(sniffed, frozenset({sniffed})):
        raise AudioError(path, f"bytes say {sniffed} but libsndfile decoded it as {fmt}")
    return data, subtype, rate, channels


def load_audio(path: str | Path, target_sr: int = SAMPLE_RATE) -> DecodedAudio:
    """Decode any supported audio file to mono float32 at `target_sr` Hz."""
    if int(target_sr) != target_sr or target_sr <= 0:
        raise ValueError(f"target_sr must be a positive integer, got {target_sr!r}")
    target_sr = int(target_sr)
    path = Path(path)
    sniffed = sniff_audio_format(path)
    data, subtype, src_rate, channels = _decode(path, sniffed)

    if data.shape[0] == 0:
        raise AudioError(path, f"{sniffed} file holds zero samples")
    finite = np.isfinite(data)
    if not finite.all():
        first = int(np.flatnonzero(~finite.all(axis=1))[0])
        raise AudioError(path, f"non-finite sample (NaN/Inf) at frame {first} of {data.shape[0]}")
    peak = float(np.abs(data).max())
    if subtype in _FLOAT_SUBTYPES and peak > _MAX_FLOAT_PEAK:
        raise AudioError(
            path, f"float samples peak at {peak:.4g}, far outside [-1, 1]: not normalised audio"
        )

    mono = data[:, 0] if channels == 1 else data.mean(axis=1, dtype=np.float64)
    if src_rate != target_sr:
        from scipy.signal import resample_poly  # here: scipy.signal takes a second to import

        g = gcd(src_rate, target_sr)
        mono = resample_poly(np.asarray(mono, dtype=np.float64), target_sr // g, src_rate // g)
    # the anti-alias filter overshoots a little near full-scale transients
    samples = np.clip(mono, -1.0, 1.0).astype(np.float32, copy=False)
    return DecodedAudio(
        samples=np.ascontiguousarray(samples),
        sample_rate=target_sr,
        source_format=sniffed,
        source_subtype=subtype,
        source_sample_rate=int(src_rate),
        source_channels=int(channels),
    )


def write_wav(
    path: str | Path, samples: np.ndarray, sample_rate: int = SAMPLE_RATE, subtype: str = "PCM_16"
) -> None:
    """Write (frames,) or (frames, channels) float samples as a RIFF/WAVE file."""
    path = Path(path)
    data = np.asarray(samples)
    if data.ndim not in (1, 2):
        raise AudioError(path, f"samples must be 1-D or 2-D (frames, channels), not {data.shape}")
    if not np.issubdtype(data.dtype, np.floating):
        raise AudioError(path, f"samples must be floating point in [-1, 1], not {data.dtype}")
    if not np.isfinite(data).all():
        raise AudioError(path, "refusing to write non-finite samples (NaN/Inf)")
    # libsndfile wraps rather than clips out-of-range floats written as integers
    if subtype in _INTEGER_WRITE_SUBTYPES and data.size and np.abs(data).max() > 1.0:
        peak = float(np.abs(data).max())
        raise AudioError(path, f"samples exceed [-1, 1] (peak {peak:.4g}); {subtype} would wrap")
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        sf.write(str(path), data, int(sample_rate), subtype=subtype, format="WAV")
    except (sf.LibsndfileError, ValueError, TypeError) as exc:
        raise AudioError(path, f"cannot write WAV ({subtype}, {sample_rate} Hz): {exc}") from None
