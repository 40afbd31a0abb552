"""`gesturedb preview` of every source: a stored take (audio from the lake), a BEAT2 SMPL-X .npz with its body
model, and refusals of what it cannot draw; the upper-body camera and the captions, against hand numbers.

The framing skeleton stands 180 cm tall, arms out: Hips at y = 100 on legs of 2 x 50 cm (feet at y = 0), Spine
10 cm above the hips, Neck 50 cm above that (y = 160), Head 10 cm higher with its End Site at y = 180; each arm
hangs from the Neck, 20 + 25 + 25 cm to the hand at x = +-70. In frame 1 both forearms turn 90 degrees down, so
the hands reach (+-45, 135). The whole body's box is 140 x 180 cm; the upper body's (Spine and all it carries)
is x in [-70, 70], y in [110, 180]. In a 96 px panel without a caption (95 * 0.9 = 85.5 px usable) the whole
body gives 85.5 / 180 = 0.475 px/cm, so the arms span 66.5 px (69 % of the width); framed to the upper body the
width limits, 85.5 / 140 = 0.611 px/cm, and the arms span 85.5 px (89 %), centred on y = 145.
"""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from gesturedb.cli import main
from pipeline.formats.bvh import Bvh, write_bvh
from tests.preview.test_preview import chain_bvh, check_lengths, dark, decode, sine_wav

ROT = ("Zrotation", "Xrotation", "Yrotation")
ROOT_CHANNELS = ("Xposition", "Yposition", "Zposition", *ROT)
JOINTS = [  # name, parent, offset
    ("Hips", -1, (0, 100, 0)), ("RightUpLeg", 0, (-10, 0, 0)), ("RightLeg", 1, (0, -50, 0)),
    ("RightFoot", 2, (0, -50, 0)), ("LeftUpLeg", 0, (10, 0, 0)), ("LeftLeg", 4, (0, -50, 0)),
    ("LeftFoot", 5, (0, -50, 0)), ("Spine", 0, (0, 10, 0)), ("Neck", 7, (0, 50, 0)), ("Head", 8, (0, 10, 0)),
    ("RightArm", 8, (-20, 0, 0)), ("RightForeArm", 10, (-25, 0, 0)), ("RightHand", 11, (-25, 0, 0)),
    ("LeftArm", 8, (20, 0, 0)), ("LeftForeArm", 13, (25, 0, 0)), ("LeftHand", 14, (25, 0, 0)),
]
USABLE = 95 * 0.9  # pixels of a 96 px panel inside the 5 % margins


def standing(names: list[str] | None = None):
    """The framing skeleton's 2-frame clip (module docstring), BEAT's names or the given ones."""
    from pipeline.preview.clip import StickClip

    motion = np.zeros((2, 6 + 3 * (len(JOINTS) - 1)), np.float32)
    motion[1, 6 + 3 * 10] = 90.0  # RightForeArm (joint 11) Z: its hand turns down
    motion[1, 6 + 3 * 13] = -90.0  # LeftForeArm (joint 14)
    bvh = Bvh(names or [j[0] for j in JOINTS], np.array([j[1] for j in JOINTS]),
              np.array([j[2] for j in JOINTS], float), [ROOT_CHANNELS] + [ROT] * (len(JOINTS) - 1),
              np.array([9]), np.array([[0.0, 10.0, 0.0]]), 1 / 30, 2, motion)
    return StickClip.from_bvh(bvh)


def test_the_camera_frames_the_upper_body_so_the_arms_fill_the_panel():
    from pipeline.preview.clip import layout
    from pipeline.preview.stick_figure import fit_camera, render_frames

    clip = standing()
    hands = clip.positions(np.array([0, 1]))[:, [12, 15]]
    np.testing.assert_allclose(hands[0, :, :2], [[-70, 160], [70, 160]], atol=1e-9)
    np.testing.assert_allclose(hands[1, :, :2], [[-45, 135], [45, 135]], atol=1e-9)
    before = fit_camera(*clip.bounds(), 96, 96)  # the whole body, as previews were framed
    assert before.scale == pytest.approx(USABLE / 180)
    lay = layout(clip, size=96)
    cam = lay.figures[0].camera
    assert cam.scale == pytest.approx(USABLE / 140) and cam.centre == pytest.approx((0.0, 145.0))
    span = np.ptp(cam.project(hands[0])[:, 1])
    assert span / 96 == pytest.approx(USABLE / 96) and np.ptp(before.project(hands[0])[:, 1]) / 96 < 0.7
    drawn = (render_frames(lay.figures, [clip.positions(np.array([0]))], 96, 96, lay.radius)[0] != 255).any(-1)
    cols = np.flatnonzero(drawn.any(axis=0))
    assert cols.min() == round(47.5 - 42.75) - 1 and cols.max() == round(47.5 + 42.75) + 1  # hand to hand
    thighs = [round(47.5 + x * USABLE / 140) for x in (-10, 10)]
    assert drawn[94, thighs].all()  # the static legs run out of the panel's bottom, cut at its edge


def test_without_known_names_the_camera_frames_the_joints_that_move():
    from pipeline.preview.clip import layout

    clip = standing([f"J{k}" for k in range(len(JOINTS))])
    # only the hands move: they, what carries them (arms, neck, spine, hips) and all the neck holds (the head)
    framed = np.flatnonzero(clip.framing()).tolist()
    assert framed == [0, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16]  # 16: the head's End Site
    cam = layout(clip, size=96).figures[0].camera  # box x in [-70, 70], y in [100, 180]: the width limits
    assert cam.scale == pytest.approx(USABLE / 140) and cam.centre == pytest.approx((0.0, 140.0))


def test_each_frame_is_captioned_with_what_it_shows_and_its_time(tmp_path):
    from pipeline.formats.bvh import read_bvh
    from pipeline.preview.caption import Caption, band_height, text_alpha
    from pipeline.preview.clip import StickClip, frame_chunks, layout

    clip = StickClip.from_bvh(read_bvh(chain_bvh(tmp_path / "c.bvh", n_frames=90)))  # 3 s at 30 fps
    caption = Caption("2_scott_0_1_1", "speaker 2 (scott)", "ground truth")
    lay = layout(clip, size=160, captions=[caption])
    frames = np.concatenate(list(frame_chunks(lay)))
    band, time = band_height(160), lay.captions[0].time
    assert band == 11 and frames.shape == (90, 160, 160, 3)
    figure = lay.figures[0].camera
    assert figure.row0 == band and figure.height == 160 - band  # the figure is fitted below the caption
    left = 160 - 1 - time.width  # the time is right-aligned, a pixel from the edge
    a, b = frames[0, :band], frames[33, :band]  # 00:00.0 and 00:01.1
    changed = np.flatnonzero((a != b).any(axis=(0, 2)))
    assert changed.min() >= left and changed.size > 3  # only the time changes between the two
    label = (frames[0, 1:band - 1, :left - 26] < 128).any(-1)  # the label: text on the left
    assert label.sum() > 100
    for k, text in ((0, "00:00.0"), (33, "00:01.1"), (89, "00:02.9")):
        ink = 255 - frames[k, 1:band - 1, left:left + time.width, 0].astype(float)
        expected = text_alpha(text, 7)[:, :time.width] * (255 - 40)  # Pillow drawing the whole string
        np.testing.assert_allclose(ink, expected, atol=1.0)


def test_a_stored_take_with_its_speech_from_the_lake(encoded_warehouse, tmp_path, capsys):
    from warehouse.features import take_audio

    _, wh, _, _ = encoded_warehouse
    out = tmp_path / "take.mp4"
    assert main(["preview", "--warehouse", str(wh.root), "--take", "2_scott_0_1_1", "--out", str(out),
                 "--size", "96"]) == 0
    assert "540 frames at 60 fps (9.00 s), 96x96, with audio" in capsys.readouterr().out
    d = decode(out)
    check_lengths(d, 540, 60)  # the take's 9 s at 60 fps, and its speech as long
    lake = take_audio(wh, "2_scott_0_1_1")
    assert np.sqrt(np.mean(d.audio ** 2)) == pytest.approx(np.sqrt(np.mean(lake ** 2)), rel=0.1)
    band = 11
    assert dark(d.frames[0][band:]).sum() > 100  # the figure
    first, later = d.frames[0][:band].astype(int), d.frames[300][:band].astype(int)  # 00:00.0 and 00:05.0
    diff = np.abs(first - later).max(axis=(0, 2))
    assert diff[60:].max() > 100 and diff[:40].max() < 40  # the time changed, the label (take id) did not


@pytest.mark.parametrize("case", ["unknown take", "unknown generation", "file and take", "neither"])
def test_what_to_draw_is_one_motion_named_in_the_warehouse(case, encoded_warehouse, tmp_path, capsys):
    _, wh, _, _ = encoded_warehouse
    bvh, out = chain_bvh(tmp_path / "chain.bvh"), tmp_path / "x.mp4"
    args, expected = {
        "unknown take": (["--take", "9_nobody_0_1_1"], "take '9_nobody_0_1_1' is not in warehouse"),
        "unknown generation": (["--take", "2_scott_0_1_1", "--compare-generation", "feedc0ffee"],
                               "generation 'feedc0ffee' is not in warehouse"),
        "file and take": ([str(bvh), "--take", "2_scott_0_1_1"], "--warehouse WH --take ID, not both"),
        "neither": ([], "give the motion to draw: a FILE"),
    }[case]
    capsys.readouterr()
    assert main(["preview", *args, "--warehouse", str(wh.root), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("gesturedb preview: ") and expected in err and len(err.splitlines()) == 1, err
    if case.startswith("unknown"):
        assert f"gesturedb sql --warehouse {wh.root} \"SELECT" in err  # how to list what there is
    assert not out.exists()


def test_a_beat2_npz_is_drawn_with_the_bone_lengths_of_its_body_model(tmp_path):
    from pipeline.formats.smplx import SMPLX_JOINTS, SmplxMotion, write_smplx_motion
    from tests.datasets.layouts import write_smplx_model

    n = 30
    rotvecs = np.zeros((n, 55, 3))
    rotvecs[:, SMPLX_JOINTS.index("right_elbow"), 1] = np.linspace(0, 1.2, n)  # the right forearm swings
    npz = write_smplx_motion(tmp_path / "2_scott_0_1_1.npz", SmplxMotion(rotvecs, np.zeros((n, 3)), np.zeros(10), 30))
    model, out = write_smplx_model(tmp_path / "SMPLX_NEUTRAL_2020.npz"), tmp_path / "b2.mp4"
    assert main(["preview", str(npz), "--smplx-model", str(model), "--out", str(out), "--size", "96"]) == 0
    d = decode(out)
    check_lengths(d, n, 30, with_audio=False)
    assert dark(d.frames[0][11:]).sum() > 150  # a whole SMPL-X figure, not a dot


def _cli(*args: str):
    return subprocess.run([sys.executable, "-m", "gesturedb.cli", "preview", *args], capture_output=True, text=True,
                          timeout=120, check=False)


@pytest.mark.slow
def test_what_preview_cannot_draw_is_refused_in_one_line_that_says_what_it_reads(tmp_path):
    """Real processes: the exit code and the one line are what a shell sees."""
    from pipeline.datasets.beat2 import smplx_to_bvh
    from pipeline.formats.smplx import SmplxMotion, write_smplx_motion

    n = 60
    trans = np.zeros((n, 3))
    trans[:, 0] = np.linspace(0, 0.3, n)  # the root walks; every bone has length 0
    motion = SmplxMotion(np.zeros((n, 55, 3)), trans, np.zeros(10), 30)
    dot = tmp_path / "2_scott_0_1_1.bvh"
    write_bvh(dot, smplx_to_bvh(motion, None))  # a BEAT2 motion written as BVH without bone lengths
    npz = write_smplx_motion(tmp_path / "2_scott_0_1_1.npz", motion)
    wav = sine_wav(tmp_path / "talk.wav", 1.0)
    for source, expected in [
        (dot, (f"{dot}: its skeleton has no bone lengths (every OFFSET is 0), so its figure would be one dot; "
               "a BEAT2 motion gets them from the SMPL-X body model: preview its .npz with --smplx-model PATH")),
        (npz, (f"{npz} is a BEAT2 SMPL-X motion, whose bone lengths come from the SMPL-X body model: give "
               "--smplx-model PATH")),
        (wav, f"{wav} is a WAV audio file; preview reads BVH (.bvh) or BEAT2 SMPL-X .npz (with --smplx-model)"),
    ]:
        out = tmp_path / "clip.mp4"
        r = _cli(str(source), "--out", str(out))
        err = r.stderr.strip()
        assert r.returncode == 2 and len(err.splitlines()) == 1 and r.stdout == "", (r.returncode, err, r.stdout)
        assert err.startswith(f"gesturedb preview: {expected}"), err
        assert not out.exists()


def test_a_stored_motion_without_bone_lengths_names_the_body_model():
    from gesturedb.cli.preview import stored_drawn
    from warehouse.motions import StoredMotion

    stored = StoredMotion("take", "2_scott_0_2_2", 2, "scott", "ground truth", None, np.zeros((4, 6)), False)
    with pytest.raises(ValueError, match=r"take 2_scott_0_2_2: speaker 2's skeleton has no bone lengths .* "
                                         r"re-ingest with --smplx-model PATH"):
        stored_drawn(stored)
