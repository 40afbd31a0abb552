"""`gesturedb preview`: the MP4 is decoded with PyAV (a second library) and checked against hand-computed numbers.

The test skeleton is a 3-joint chain: Root at the origin, Mid 10 cm above it, Tip 10 cm above Mid. Mid's Z
rotation turns from 0 to 90 degrees over the clip, so Tip swings from (0, 20) to (-10, 10). The chain's names
are no joint map's, so the camera frames the joints that move (Tip) and the joints that carry them (Mid, Root):
the whole chain, x in [-10, 0], y in [0, 20]. A 96 px panel's caption takes its top 11 rows (a 7 px font's 9 px
line and a pixel above and below it), which leaves 85 rows x 96 columns for the figure; with a 5 % margin the
scale is min(95 * 0.9 / 10, 84 * 0.9 / 20) = 3.78 px/cm, centred on (-5, 10): col = 47.5 + (x + 5) * 3.78 and
row = 11 + 42 - (y - 10) * 3.78.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import av  # the dev extra's decoder: a second library reads back what ffmpeg wrote
import numpy as np
import pytest
import soundfile as sf

from gesturedb.cli import main
from pipeline.formats.bvh import Bvh, write_bvh

FPS = 30
N_FRAMES = 60  # 2 s
SIZE = 96
BAND = 11  # caption rows at the top of a 96 px panel
SCALE = 84 * 0.9 / 20
CHANNELS = [("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"),
            ("Zrotation", "Xrotation", "Yrotation"), ("Zrotation", "Xrotation", "Yrotation")]
AUDIO_RATE = 16000
AAC_FRAME_S = 0.025  # one AAC frame at 48 kHz is 21.3 ms
BEAT_SYNTHETIC = "fixtures/beat/synthetic/beat_skeleton_spk2_synthetic_120fps.bvh"


def pixel(x: float, y: float) -> tuple[float, float]:
    """Hand projection of the module docstring: world (x, y) -> (row, col) in the 96 px panel."""
    return BAND + 42 - (y - 10) * SCALE, 47.5 + (x + 5) * SCALE


def stick_pixel(x: float, y: float) -> tuple[float, float]:
    """The same clip drawn without a caption (stick_figure_frames): 96 x 96 for the figure, 4.275 px/cm."""
    scale = 95 * 0.9 / 20
    return 47.5 - (y - 10) * scale, 47.5 + (x + 5) * scale


def chain_bvh(path: Path, n_frames: int = N_FRAMES, fps: int = FPS) -> Path:
    """The 3-joint chain, Mid's Z rotation going 0 -> 90 degrees."""
    motion = np.zeros((n_frames, 12), np.float32)
    motion[:, 6] = np.linspace(0.0, 90.0, n_frames)
    write_bvh(path, Bvh(["Root", "Mid", "Tip"], [-1, 0, 1], [[0, 0, 0], [0, 10, 0], [0, 10, 0]], CHANNELS, [],
                        np.zeros((0, 3)), 1.0 / fps, n_frames, motion))
    return path


def sine_wav(path: Path, seconds: float) -> Path:
    """A 440 Hz tone of `seconds` at 16 kHz, 16-bit PCM."""
    t = np.arange(round(seconds * AUDIO_RATE)) / AUDIO_RATE
    sf.write(str(path), 0.5 * np.sin(2 * np.pi * 440 * t), AUDIO_RATE, subtype="PCM_16")
    return path


@dataclass
class Decoded:
    frames: np.ndarray  # (F, H, W, 3) uint8
    fps: float
    video_s: float  # stream duration
    last_frame_end_s: float  # last frame's time + one frame
    audio: np.ndarray | None  # mono float samples
    audio_rate: int
    audio_stream_s: float


def decode(path: Path) -> Decoded:
    with av.open(str(path)) as c:
        v = c.streams.video[0]
        frames, times = zip(*[(f.to_ndarray(format="rgb24"), f.time) for f in c.decode(v)])
        fps, video_s = float(v.average_rate), float(v.duration * v.time_base)
    audio, rate, audio_s = None, 0, 0.0
    with av.open(str(path)) as c:
        if c.streams.audio:
            a = c.streams.audio[0]
            rate, audio_s = a.sample_rate, float(a.duration * a.time_base)
            audio = np.concatenate([f.to_ndarray().mean(axis=0) for f in c.decode(a)])
    return Decoded(np.stack(frames), fps, video_s, max(times) + 1 / fps, audio, rate, audio_s)


def dark(frame: np.ndarray) -> np.ndarray:
    """Pixels of the figure: far from the white background after H.264."""
    return frame.astype(int).mean(axis=-1) < 170


def near_dark(frame: np.ndarray, row: float, col: float, reach: int = 1) -> bool:
    r, c = round(row), round(col)
    return bool(dark(frame)[r - reach:r + reach + 1, c - reach:c + reach + 1].any())


def check_lengths(d: Decoded, n_frames: int, fps: float, with_audio: bool = True) -> None:
    assert len(d.frames) == n_frames
    assert d.fps == pytest.approx(fps)
    assert d.video_s == pytest.approx(n_frames / fps, abs=1 / fps)
    assert d.last_frame_end_s == pytest.approx(n_frames / fps, abs=1e-6)
    if with_audio:
        assert d.audio is not None
        assert d.audio_stream_s == pytest.approx(n_frames / fps, abs=AAC_FRAME_S)
        assert len(d.audio) / d.audio_rate == pytest.approx(n_frames / fps, abs=AAC_FRAME_S)


def test_preview_has_the_motions_frames_and_the_speech_cut_to_its_length(tmp_path, capsys):
    bvh, wav, out = chain_bvh(tmp_path / "chain.bvh"), sine_wav(tmp_path / "talk.wav", 3.0), tmp_path / "clip.mp4"
    assert main(["preview", str(bvh), "--audio", str(wav), "--out", str(out), "--size", str(SIZE)]) == 0
    assert f"{N_FRAMES} frames at {FPS} fps" in capsys.readouterr().out
    d = decode(out)
    check_lengths(d, N_FRAMES, FPS)  # 3 s of speech, cut to the motion's 2 s
    assert d.frames.shape[1:] == (SIZE, SIZE, 3)
    assert np.sqrt(np.mean(d.audio[: d.audio_rate] ** 2)) == pytest.approx(0.5 / math.sqrt(2), rel=0.1)
    first, last = d.frames[0], d.frames[-1]
    for x, y in [(0, 0), (0, 10), (0, 20), (0, 5), (0, 15)]:  # joints and bone middles of the first pose
        assert near_dark(first, *pixel(x, y)), (x, y)
    for x, y in [(0, 0), (0, 10), (-10, 10), (-5, 10)]:  # the last pose: Tip swung out to the left
        assert near_dark(last, *pixel(x, y)), (x, y)
    assert not near_dark(last, *pixel(0, 20), reach=2)  # Tip has left its first place
    figure = dark(first)[BAND:]  # below the caption: nothing beside the figure
    assert not figure[:, :25].any() and not figure[:, 72:].any()
    assert (first != last).any(axis=-1).sum() > 100


def test_drawn_pixels_lie_on_the_hand_projected_bones():
    from pipeline.preview.stick_figure import stick_figure_frames

    # the chain's first and last poses as hand-written world positions (the box is the same as the clip's)
    positions = np.array([[[0, 0, 0], [0, 10, 0], [0, 20, 0]], [[0, 0, 0], [0, 10, 0], [-10, 10, 0]]], float)
    frames = stick_figure_frames(positions, np.array([-1, 0, 1]), size=SIZE)
    assert frames.shape == (2, SIZE, SIZE, 3) and frames.dtype == np.uint8
    drawn = (frames != 255).any(axis=-1)
    rows, cols = np.nonzero(drawn[0])  # the first pose is one vertical line at x = 0
    c0 = stick_pixel(0, 0)[1]
    assert np.abs(cols - c0).max() <= 1.5 and rows.min() == round(stick_pixel(0, 20)[0]) - 1
    assert rows.max() == round(stick_pixel(0, 0)[0]) + 1  # 3 px lines: one pixel past each end
    rows, cols = np.nonzero(drawn[1])  # the last pose: the same lower bone, and a horizontal one at y = 10
    row10 = stick_pixel(0, 10)[0]
    on_vertical = (np.abs(cols - c0) <= 1.5) & (rows >= row10 - 1.5)
    on_horizontal = (np.abs(rows - row10) <= 1.5) & (cols >= stick_pixel(-10, 10)[1] - 1.5) & (cols <= c0 + 1.5)
    assert (on_vertical | on_horizontal).all()
    assert drawn[1][round(row10), round(stick_pixel(-10, 10)[1])] and drawn[1][round(row10), round(stick_pixel(-5, 10)[1])]


def test_a_bone_leaving_its_panel_is_cut_at_the_panel_edge():
    from pipeline.preview.stick_figure import Camera, blank_frames, draw_sticks

    frames = blank_frames(1, 20, 40)  # two 20 px panels side by side
    left = Camera(1.0, (0.0, 0.0), 20, 20)  # col = 9.5 + x, row = 9.5 - y
    # from (-4.5, 0.5), i.e. row 9, col 5, to x = 1e15: through the right panel and far out of the frame
    draw_sticks(frames, np.array([[[-4.5, 0.5, 0], [1e15, 0.5, 0]]]), np.array([-1, 0]), left, (0, 0, 0), radius=1)
    expected = np.zeros((20, 40), bool)
    # plus-shaped brush of radius 1 centred on row 9, cols 5..18 (the last centre whose brush stays in the panel)
    expected[8, 5:19] = expected[10, 5:19] = True
    expected[9, 4:20] = True
    assert np.array_equal((frames[0] != 255).any(axis=-1), expected)


def test_compare_puts_a_resampled_second_clip_to_the_right_and_pads_short_speech(tmp_path):
    bvh = chain_bvh(tmp_path / "chain.bvh")
    truth = chain_bvh(tmp_path / "truth.bvh", n_frames=2 * N_FRAMES, fps=2 * FPS)  # same clip at 60 fps
    wav, out = sine_wav(tmp_path / "talk.wav", 1.0), tmp_path / "both.mp4"
    assert main(["preview", str(bvh), "--compare", str(truth), "--audio", str(wav), "--out", str(out),
                 "--size", str(SIZE)]) == 0
    d = decode(out)
    check_lengths(d, N_FRAMES, FPS)  # 1 s of speech, padded with silence to 2 s
    assert d.frames.shape[1:] == (SIZE, 2 * SIZE, 3)
    rate = d.audio_rate
    assert np.sqrt(np.mean(d.audio[int(0.1 * rate):int(0.9 * rate)] ** 2)) > 0.3
    assert np.abs(d.audio[int(1.1 * rate):]).max() < 0.01
    for frame in (d.frames[0], d.frames[-1]):
        left, right = frame[BAND:, :SIZE], frame[BAND:, SIZE:]  # the figures, below the captions
        # the same motion at the same scale: the same figure in both panels, blue on the left, red on the right
        assert near_dark(frame[:, SIZE:], *pixel(0, 0)) and near_dark(frame[:, SIZE:], *pixel(0, 10))
        lp, rp = left[dark(left)].astype(int), right[dark(right)].astype(int)
        assert abs(len(lp) - len(rp)) < 0.2 * len(lp)
        assert (lp[:, 2] > lp[:, 0]).mean() > 0.9 and (rp[:, 0] > rp[:, 2]).mean() > 0.9
    assert near_dark(d.frames[-1][:, SIZE:], *pixel(-10, 10))  # resampled, it ends where the motion ends


def test_fps_resamples_and_no_audio_gives_no_audio_stream(tmp_path):
    bvh, out = chain_bvh(tmp_path / "chain.bvh"), tmp_path / "half.mp4"
    assert main(["preview", str(bvh), "--out", str(out), "--size", "63", "--fps", "15"]) == 0
    d = decode(out)
    check_lengths(d, 30, 15, with_audio=False)  # frames 0, 2, ..., 58 of the 30 fps clip
    assert d.audio is None
    assert d.frames.shape[1:] == (64, 64, 3)  # odd sizes round up to even


def test_the_real_beat_skeleton_at_120_fps(tmp_path, shared_file):
    from pipeline.formats.bvh import read_bvh

    bvh = shared_file(BEAT_SYNTHETIC)
    n = read_bvh(bvh).n_frames
    wav, out = sine_wav(tmp_path / "talk.wav", 1.0), tmp_path / "beat.mp4"
    assert main(["preview", str(bvh), "--audio", str(wav), "--out", str(out), "--size", "64"]) == 0
    d = decode(out)
    check_lengths(d, n, 120)
    assert dark(d.frames[0]).sum() > 50  # a 75-joint figure, not an empty frame


@pytest.mark.parametrize("case", ["missing audio", "audio is text", "not a BVH", "missing BVH", "missing compare",
                                  "zero frames"])
def test_bad_input_exits_2_and_names_the_file(case, tmp_path, capsys):
    bvh, wav = chain_bvh(tmp_path / "chain.bvh"), sine_wav(tmp_path / "talk.wav", 1.0)
    text = tmp_path / "notes.txt"
    text.write_text("HELLO there\n")
    empty = chain_bvh(tmp_path / "empty.bvh", n_frames=0)
    args, bad = {
        "missing audio": (["--audio", str(tmp_path / "nope.wav")], tmp_path / "nope.wav"),
        "audio is text": (["--audio", str(text)], text),
        "not a BVH": ([], text),
        "missing BVH": ([], tmp_path / "gone.bvh"),
        "missing compare": (["--audio", str(wav), "--compare", str(tmp_path / "gt.bvh")], tmp_path / "gt.bvh"),
        "zero frames": ([], empty),
    }[case]
    source = str(bad) if case in ("not a BVH", "missing BVH", "zero frames") else str(bvh)
    out = tmp_path / "clip.mp4"
    capsys.readouterr()
    assert main(["preview", source, *args, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("gesturedb preview: ") and str(bad) in err and len(err.splitlines()) == 1, err
    assert not out.exists()


def test_an_ffmpeg_failure_says_why_and_leaves_no_file(tmp_path):
    from pipeline.preview.video import VideoError, write_mp4

    frames = np.zeros((2, 16, 16, 3), np.uint8)
    out = tmp_path / "x.mp4"
    # 1e-9 fps is 0 at ffmpeg's 1/1001 resolution, a rate its rawvideo reader refuses
    with pytest.raises(VideoError, match=r"x\.mp4: ffmpeg failed \(exit code \d+\): .*framerate"):
        write_mp4(out, [frames], 2, 16, 16, 1e-9)
    assert list(tmp_path.iterdir()) == []  # neither the MP4 nor its temporary folder


def test_any_audio_rate_is_encoded_at_48_khz_and_fitted_to_the_video(tmp_path):
    from pipeline.preview.video import AUDIO_RATE, write_mp4

    frames = np.full((FPS, 16, 16, 3), 200, np.uint8)  # 1 s
    out = tmp_path / "x.mp4"
    write_mp4(out, [frames[:7], frames[7:]], FPS, 16, 16, FPS, audio=np.full(22050 * 3, 0.25, np.float32),
              sample_rate=22050)
    d = decode(out)
    check_lengths(d, FPS, FPS)
    assert d.audio_rate == AUDIO_RATE == 48000
