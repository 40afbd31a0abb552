"""MP4 writing with the ffmpeg that imageio-ffmpeg ships: raw RGB frames on stdin, H.264, and AAC audio muxed in.

Frames arrive in chunks and go straight to ffmpeg, so a long clip never sits in memory whole. The audio is
cut or zero-padded to the video's length (frames / fps) before it is encoded, so both streams last as long
as the motion. The file appears only when ffmpeg succeeded: ffmpeg writes a temporary MP4 beside the target,
which replaces it at the end (pipeline/formats/atomic.py); a failure or Ctrl-C leaves the target as it was.
"""
from __future__ import annotations

import subprocess
import tempfile
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import numpy as np

from pipeline.formats.atomic import atomic_output

# AAC codes 1024 samples a frame: at 48 kHz that is 21 ms, so the audio stream ends within one AAC frame
# of the motion (speech at 16 kHz would leave up to 64 ms). Audio of any rate is encoded at this one.
AUDIO_RATE = 48000
STDERR_TAIL_LINES = 12
CRF = 23  # x264's default quality; flat-coloured stick figures stay sharp at it
PRESET = "veryfast"  # encoding speed over a few percent of file size


class VideoError(RuntimeError):
    """ffmpeg could not write the video; the message ends with the last lines ffmpeg printed."""


@dataclass(frozen=True)
class VideoInfo:
    """What write_mp4 wrote."""

    path: Path
    n_frames: int
    fps: float
    width: int
    height: int
    audio_samples: int  # 0 without audio

    @property
    def duration_s(self) -> float:
        """Length of the video (and of its audio) in seconds."""
        return self.n_frames / self.fps


def ffmpeg_exe() -> str:
    """Path of the ffmpeg binary that the imageio-ffmpeg wheel carries."""
    try:
        import imageio_ffmpeg
    except ImportError as exc:
        raise VideoError("writing MP4 needs the imageio-ffmpeg package (pip install imageio-ffmpeg)") from exc
    return imageio_ffmpeg.get_ffmpeg_exe()


def fit_audio(samples: np.ndarray, sample_rate: int, seconds: float) -> np.ndarray:
    """Mono samples cut or zero-padded to round(seconds * sample_rate), float32."""
    samples = np.asarray(samples, dtype=np.float32).reshape(-1)
    n = round(seconds * sample_rate)
    if len(samples) >= n:
        return samples[:n]
    return np.concatenate([samples, np.zeros(n - len(samples), dtype=np.float32)])


def rate_text(fps: float) -> str:
    """A frame rate as ffmpeg takes it: '120', or a fraction like '30000/1001'."""
    rate = Fraction(float(fps)).limit_denominator(1001)
    return str(rate.numerator) if rate.denominator == 1 else f"{rate.numerator}/{rate.denominator}"


def _command(exe: str, width: int, height: int, fps: float, wav: Path | None, out: Path) -> list[str]:
    video_in = ["-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{width}x{height}", "-r", rate_text(fps),
                "-i", "pipe:0"]
    audio_in = ["-i", str(wav)] if wav else []
    maps = ["-map", "0:v:0"] + (["-map", "1:a:0"] if wav else [])
    video_out = ["-c:v", "libx264", "-preset", PRESET, "-crf", str(CRF), "-pix_fmt", "yuv420p"]
    audio_out = ["-c:a", "aac", "-b:a", "128k", "-ar", str(AUDIO_RATE)] if wav else []
    return [exe, "-hide_banner", "-loglevel", "error", "-y", *video_in, *audio_in, *maps, *video_out, *audio_out,
            "-movflags", "+faststart", "-f", "mp4", str(out)]


def _check_chunk(chunk: np.ndarray, width: int, height: int) -> np.ndarray:
    if chunk.dtype != np.uint8 or chunk.ndim != 4 or chunk.shape[1:] != (height, width, 3):
        raise ValueError(f"frames must be (n, {height}, {width}, 3) uint8, got {chunk.dtype} {chunk.shape}")
    return np.ascontiguousarray(chunk)


def _tail(stderr_path: Path) -> str:
    lines = deque(stderr_path.read_text(errors="replace").splitlines(), maxlen=STDERR_TAIL_LINES)
    return " | ".join(line.strip() for line in lines if line.strip()) or "(ffmpeg printed nothing)"


def write_mp4(path: str | Path, chunks: Iterable[np.ndarray], n_frames: int, width: int, height: int, fps: float,
              audio: np.ndarray | None = None, sample_rate: int = AUDIO_RATE) -> VideoInfo:
    """Encode n_frames RGB frames, given as (n, H, W, 3) uint8 chunks, to an H.264 MP4 at `fps`, with `audio`
    (mono samples at sample_rate) as AAC, cut or padded to n_frames / fps."""
    path = Path(path)
    if width % 2 or height % 2 or width <= 0 or height <= 0:
        raise ValueError(f"H.264 in yuv420p needs positive even frame sizes, got {width}x{height}")
    if not fps > 0:
        raise ValueError(f"fps must be greater than 0, not {fps}")
    if n_frames <= 0:
        raise ValueError(f"{path}: a video needs at least one frame")
    exe = ffmpeg_exe()
    with atomic_output(path) as out, tempfile.TemporaryDirectory(prefix=".preview-", dir=path.parent) as tmp:
        tmp_dir = Path(tmp)
        wav, n_audio = None, 0
        if audio is not None:
            import soundfile as sf

            fitted = fit_audio(audio, sample_rate, n_frames / fps)
            n_audio = len(fitted)
            wav = tmp_dir / "audio.wav"
            sf.write(str(wav), fitted, int(sample_rate), subtype="FLOAT", format="WAV")
        err = tmp_dir / "ffmpeg.log"
        with err.open("wb") as err_fh:
            proc = subprocess.Popen(_command(exe, width, height, fps, wav, out), stdin=subprocess.PIPE,
                                    stdout=subprocess.DEVNULL, stderr=err_fh)
            written, broken = 0, False
            try:
                for chunk in chunks:
                    chunk = _check_chunk(chunk, width, height)
                    if written + len(chunk) > n_frames:
                        raise ValueError(f"{path}: more than the {n_frames} frames announced were given")
                    proc.stdin.write(memoryview(chunk).cast("B"))
                    written += len(chunk)
            except BrokenPipeError:  # ffmpeg stopped reading: its log says why
                broken = True
            except BaseException:
                proc.kill()
                proc.wait()
                raise
            finally:
                try:
                    proc.stdin.close()
                except BrokenPipeError:
                    broken = True
            rc = proc.wait()
        if rc != 0 or broken:
            raise VideoError(f"{path}: ffmpeg failed (exit code {rc}): {_tail(err)}")
        if written != n_frames:
            raise ValueError(f"{path}: {written} frames were given, {n_frames} announced")
    return VideoInfo(path, n_frames, float(fps), width, height, n_audio)
