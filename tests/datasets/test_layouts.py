"""The dataset fixture writers themselves: real layouts, shapes, rates, skeletons and the damage helpers."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import soundfile as sf

from pipeline.formats.bvh import read_bvh
from pipeline.formats.textgrid import read_textgrid, word_intervals
from tests.datasets import layouts as L

_BEAT2_KEYS = {"betas", "poses", "expressions", "trans", "mocap_frame_rate", "gender", "model"}
_TST = ("tst", "tst_2023_v0_000", 3.0)


@pytest.fixture(scope="module")
def beat2(tmp_path_factory) -> Path:
    return L.write_beat2(tmp_path_factory.mktemp("beat2"))


@pytest.fixture(scope="module")
def genea(tmp_path_factory) -> Path:
    return L.write_genea2023(tmp_path_factory.mktemp("genea"), L.GENEA_PREFIXES + (_TST,))


@pytest.fixture(scope="module")
def zeggs(tmp_path_factory) -> Path:
    return L.write_zeggs(tmp_path_factory.mktemp("zeggs"))


def _npz(path: Path) -> dict[str, np.ndarray]:
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


def _wav_info(path: Path) -> tuple[int, int, str, int]:
    info = sf.info(str(path))
    return info.samplerate, info.channels, info.subtype, info.frames


def _rotation_order(bvh, j: int) -> str:
    return "".join(c[0] for c in bvh.channels[j] if c.endswith("rotation"))


# ---------------------------------------------------------------- BEAT2

def test_beat2_layout_and_split_file(beat2):
    assert beat2.name == "beat_english_v2.0.0"
    for take, _, _ in L.BEAT2_TAKES:
        for rel in (f"smplxflame_30/{take}.npz", f"wave16k/{take}.wav", f"textgrid/{take}.TextGrid"):
            assert (beat2 / rel).is_file(), rel
    lines = (beat2 / "train_test_split.csv").read_text().splitlines()
    assert lines == ["id,type", "2_scott_0_1_1,train", "2_scott_0_2_2,test", "2_scott_0_3_3,val",
                     "2_scott_0_4_4,additional"]


def test_beat2_npz_keys_shapes_and_smooth_moderate_rotations(beat2):
    z = _npz(beat2 / "smplxflame_30" / "2_scott_0_1_1.npz")  # 6 s at 30 fps
    assert set(z) == _BEAT2_KEYS
    assert z["poses"].shape == (180, 165) and z["poses"].dtype == np.float32
    assert z["trans"].shape == (180, 3) and z["trans"].dtype == np.float32
    assert z["expressions"].shape == (180, 100) and z["betas"].shape == (300,)
    assert int(z["mocap_frame_rate"]) == 30 and str(z["gender"]) == "neutral" and str(z["model"]) == "smplx2020"
    angles = np.linalg.norm(z["poses"].reshape(180, 55, 3), axis=2)
    assert angles.max() < np.deg2rad(60)
    assert (z["poses"].std(axis=0) > 1e-3).all()  # every component moves
    # Three sines of total amplitude <= 0.12 rad at <= 1.2 Hz change by at most 2*pi*1.2*0.12/30 rad a frame.
    assert np.abs(np.diff(z["poses"], axis=0)).max() <= 2 * np.pi * 1.2 * 0.12 / 30 + 1e-6
    assert np.abs(z["betas"]).max() < 3.0


def test_beat2_audio_and_words_line_up(beat2):
    take, seconds = "2_scott_0_2_2", 5.0
    assert _wav_info(beat2 / "wave16k" / f"{take}.wav") == (16000, 1, "PCM_16", 80000)
    tg = read_textgrid(beat2 / "textgrid" / f"{take}.TextGrid")
    assert tg.xmax == seconds
    starts, ends, words = word_intervals(tg)
    assert len(words) >= 5 and starts[0] >= 0.3 and ends[-1] <= seconds - 0.2
    audio, _ = sf.read(str(beat2 / "wave16k" / f"{take}.wav"))
    t = np.arange(audio.shape[0]) / 16000
    inside = ((t[:, None] >= starts) & (t[:, None] < ends)).any(axis=1)
    assert np.sqrt(np.mean(audio[inside] ** 2)) > 30 * np.sqrt(np.mean(audio[~inside] ** 2))


def test_beat2_takes_are_deterministic_and_independent_of_each_other(beat2, tmp_path):
    alone = L.write_beat2(tmp_path / "a", takes=(("2_scott_0_2_2", 5.0, "test"),))
    other_seed = L.write_beat2(tmp_path / "b", takes=(("2_scott_0_2_2", 5.0, "test"),), seed=1)
    rel = "smplxflame_30/2_scott_0_2_2.npz"
    np.testing.assert_array_equal(_npz(alone / rel)["poses"], _npz(beat2 / rel)["poses"])
    assert not np.allclose(_npz(other_seed / rel)["poses"], _npz(beat2 / rel)["poses"])


def test_smplx_tree_follows_the_standard_kinematic_tree():
    names, parents = L.SMPLX_JOINT_NAMES, L.SMPLX_PARENTS
    assert len(names) == len(parents) == 55 and parents[0] == -1
    assert all(0 <= p < j for j, p in enumerate(parents) if j)

    def parent(name: str) -> str:
        return names[parents[names.index(name)]]

    expected = {"left_hip": "pelvis", "spine3": "spine2", "neck": "spine3", "left_collar": "spine3",
                "head": "neck", "jaw": "head", "right_eye_smplhf": "head", "left_shoulder": "left_collar",
                "right_wrist": "right_elbow", "left_foot": "left_ankle", "left_index1": "left_wrist",
                "left_index3": "left_index2", "right_thumb1": "right_wrist", "right_ring2": "right_ring1"}
    assert {k: parent(k) for k in expected} == expected
    assert names[22:25] == ("jaw", "left_eye_smplhf", "right_eye_smplhf")
    assert names[25] == "left_index1" and names[39] == "left_thumb3" and names[40] == "right_index1"


# ---------------------------------------------------------------- synthetic SMPL-X model

def test_smplx_model_regresses_the_documented_rest_joints(tmp_path):
    m = _npz(L.write_smplx_model(tmp_path / "SMPLX_NEUTRAL_2020.npz"))
    v = L.SMPLX_MODEL_VERTICES
    assert m["v_template"].shape == (v, 3) and m["shapedirs"].shape == (v, 3, 400)
    assert m["J_regressor"].shape == (55, v) and m["weights"].shape == (v, 55)
    np.testing.assert_allclose(m["J_regressor"].sum(axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(m["weights"].sum(axis=1), 1.0, atol=1e-12)
    assert m["f"].shape[1] == 3 and m["f"].min() >= 0 and m["f"].max() < v
    assert m["kintree_table"].dtype == np.int64 and m["kintree_table"][0, 0] == 2**32 - 1
    assert m["kintree_table"][0, 1:].tolist() == list(L.SMPLX_PARENTS[1:])
    assert m["kintree_table"][1].tolist() == list(range(55))

    joints = m["J_regressor"] @ m["v_template"]
    np.testing.assert_allclose(joints, L.SMPLX_REST_JOINTS, atol=1e-12)
    y = {n: joints[L.SMPLX_JOINT_NAMES.index(n), 1] for n in ("pelvis", "neck", "head", "left_foot")}
    assert y["left_foot"] < -0.8 < y["pelvis"] < y["neck"] < y["head"] < 0.8
    assert joints[L.SMPLX_JOINT_NAMES.index("left_wrist"), 0] > 0.5
    assert joints[L.SMPLX_JOINT_NAMES.index("right_wrist"), 0] < -0.5
    # Documented: betas (1, 0, ...) scale every joint by 1.03.
    betas = np.zeros(300)
    betas[0] = 1.0
    np.testing.assert_allclose(m["J_regressor"] @ (m["v_template"] + m["shapedirs"][:, :, :300] @ betas),
                               1.03 * L.SMPLX_REST_JOINTS, atol=1e-12)


# ---------------------------------------------------------------- GENEA 2023

def test_genea_layout_metadata_and_test_split_without_main_agent_motion(genea):
    for split, prefix, _ in L.GENEA_PREFIXES + (_TST,):
        for role in ("main-agent", "interloctr"):
            for ext in ("wav", "tsv") + (("bvh",) if (split, role) != ("tst", "main-agent") else ()):
                assert (genea / split / role / ext / f"{prefix}_{role}.{ext}").is_file()
    assert not (genea / "tst" / "main-agent" / "bvh").exists()
    # the challenge's published header and column order (genea_challenge_2023 dataset/README.md, "Files")
    header = "prefix,main-agent_id,main-agent_has_fingers,interloctr_id,interloctr_has_fingers"
    trn = (genea / "trn" / "metadata.csv").read_text().splitlines()
    assert trn[0] == header and [r.split(",")[0] for r in trn[1:]] == ["trn_2023_v0_000", "trn_2023_v0_001"]
    for row in trn[1:]:
        _, main_id, main_fingers, inter_id, inter_fingers = row.split(",")
        assert {main_fingers, inter_fingers} <= {"finger_incl", "finger_excl"}
        assert main_id.isdigit() and inter_id.isdigit() and main_id != inter_id
    assert (genea / "val" / "metadata.csv").read_text().splitlines()[1].startswith("val_2023_v0_000,")


def test_genea_bvh_is_30fps_twh_skeleton_with_zxy_rotations(genea):
    main = read_bvh(genea / "trn" / "main-agent" / "bvh" / "trn_2023_v0_000_main-agent.bvh")
    inter = read_bvh(genea / "trn" / "interloctr" / "bvh" / "trn_2023_v0_000_interloctr.bvh")
    assert main.fps == 30 and main.n_frames == main.header_frames == 150
    assert tuple(main.names) == L.GENEA_JOINTS and main.names[0] == "body_world"
    assert main.channels[0] == ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")
    assert all(c == ("Zrotation", "Xrotation", "Yrotation") for c in main.channels[1:])
    assert main.names[main.parents[main.joint_index("b_r_wrist")]] == "b_r_wrist_twist"
    assert main.names[main.parents[main.joint_index("b_l_shoulder")]] == "b_spine3"

    def rest_height(bvh, name: str) -> float:  # cm above body_world at the rest pose
        j, y = bvh.joint_index(name), 0.0
        while j >= 0:
            y, j = y + bvh.offsets[j, 1], int(bvh.parents[j])
        return y

    assert 150 < rest_height(main, "b_head") < 180 and 95 < rest_height(main, "b_root") < 100
    # The interlocutor stands about 1.5 m in front of the main agent, turned to face it.
    assert abs(inter.motion[:, 2].mean() - 150) < 5 and abs(main.motion[:, 2].mean()) < 5
    assert abs(inter.motion[:, 5].mean() - 180) < 5
    assert np.abs(np.diff(main.motion, axis=0)).max() < 5.0  # degrees or cm per frame: smooth


def test_genea_audio_rate_and_tsv_words(genea):
    stem = genea / "val" / "interloctr"
    assert _wav_info(stem / "wav" / "val_2023_v0_000_interloctr.wav") == (44100, 1, "PCM_16", 4 * 44100)
    rows = [ln.split("\t") for ln in (stem / "tsv" / "val_2023_v0_000_interloctr.tsv").read_text().splitlines()]
    assert len(rows) >= 4 and all(len(r) == 3 and r[2] for r in rows)
    starts, ends = np.array([[float(r[0]), float(r[1])] for r in rows]).T
    assert (starts < ends).all() and (ends[:-1] <= starts[1:]).all() and ends[-1] <= 4.0


def test_genea_joint_positions_flag_adds_constant_offset_channels(tmp_path):
    root = L.write_genea2023(tmp_path, (("val", "val_2023_v0_001", 2.0),), joint_positions=True)
    bvh = read_bvh(root / "val" / "main-agent" / "bvh" / "val_2023_v0_001_main-agent.bvh")
    assert all(len(c) == 6 for c in bvh.channels)
    j = bvh.joint_index("b_r_forearm")
    cols = bvh.position_columns(j)
    np.testing.assert_allclose(bvh.motion[:, cols], np.broadcast_to(bvh.offsets[j], (bvh.n_frames, 3)), atol=1e-5)


# ---------------------------------------------------------------- ZEGGS

def test_zeggs_layout_rates_and_styles(zeggs):
    for take, seconds in L.ZEGGS_TAKES:
        assert (zeggs / "clean" / f"{take}.bvh").is_file()
        assert _wav_info(zeggs / "clean" / f"{take}.wav") == (48000, 1, "PCM_16", round(seconds * 48000))
    # ZEGGS' published data/info.csv: its 16 columns in order, a row per capture named as original/ names it
    lines = (zeggs / "info.csv").read_text().splitlines()
    assert lines[0].split(",") == [
        "audio_filename", "audio_start_time", "audio_end_time", "audio_duration", "audio_clap_time", "anim_fbx_file",
        "anim_start_time", "anim_end_time", "anim_duration", "anim_clap_time", "style", "capture_session",
        "acting_start_time", "acting_end_time", "anim_bvh", "validation"]
    rows = [line.split(",") for line in lines[1:]]
    assert all(len(r) == 16 for r in rows)
    assert [(r[0], r[10], r[14], r[15]) for r in rows] == [
        ("001_Neutral_0.wav", "Neutral", "001_Neutral_0.bvh", "FALSE"),
        ("002_Neutral_1.wav", "Neutral", "002_Neutral_1.bvh", "TRUE"),
        ("003_Neutral_2.wav", "Neutral", "003_Neutral_2.bvh", "FALSE"),
        ("006_Sad_0.wav", "Sad", "006_Sad_0.bvh", "FALSE")]
    assert rows[0][4] == "" and rows[0][5] == "20210604_001_Neutral_0_02.fbx" and rows[1][1].endswith("   ")


def test_zeggs_bvh_is_60fps_beat_named_skeleton_standing_on_the_floor(zeggs):
    bvh = read_bvh(zeggs / "clean" / "003_Neutral_2_x_1_0.bvh")
    assert bvh.fps == 60 and bvh.n_frames == 180
    assert tuple(bvh.names) == L.ZEGGS_JOINTS
    assert all(_rotation_order(bvh, j) == "ZYX" for j in range(bvh.n_joints))
    chain = ["Hips", "Spine", "Spine1", "Spine2", "Spine3", "Neck", "Neck1", "Head"]
    assert [bvh.names[bvh.parents[bvh.joint_index(n)]] for n in chain[1:]] == chain[:-1]
    assert bvh.names[bvh.parents[bvh.joint_index("LeftShoulder")]] == "Spine3"
    # Rest-pose toe height: hip height + leg offsets + the foot End Site, all in y (legs barely rotate).
    legs = sum(bvh.offsets[bvh.joint_index(n), 1] for n in ("RightLeg", "RightFoot"))
    toe = bvh.end_site_offsets[list(bvh.end_site_parents).index(bvh.joint_index("RightFoot")), 1]
    assert abs(bvh.motion[:, 1].mean() + bvh.offsets[bvh.joint_index("RightUpLeg"), 1] + legs + toe) < 2.0


# ---------------------------------------------------------------- damaged inputs

def test_damage_helpers(beat2, genea, zeggs, tmp_path):
    npz = tmp_path / "bad.npz"
    npz.write_bytes((beat2 / "smplxflame_30" / "2_scott_0_4_4.npz").read_bytes())
    L.corrupt_beat2_npz(npz)
    bad = _npz(npz)
    assert bad["poses"].shape == (90, 160) and set(bad) == _BEAT2_KEYS and bad["trans"].shape == (90, 3)

    wav = tmp_path / "cut.wav"
    wav.write_bytes((beat2 / "wave16k" / "2_scott_0_4_4.wav").read_bytes())
    assert L.truncate_file(wav, 30).stat().st_size == 30

    tsv = tmp_path / "bad.tsv"
    tsv.write_text((genea / "trn" / "main-agent" / "tsv" / "trn_2023_v0_000_main-agent.tsv").read_text())
    assert L.corrupt_genea_tsv(tsv, line=2) == 2
    starts = [ln.split("\t")[0] for ln in tsv.read_text().splitlines()]
    float(starts[0])
    with pytest.raises(ValueError):
        float(starts[1])

    bvh_path = tmp_path / "short.bvh"
    bvh_path.write_bytes((zeggs / "clean" / "003_Neutral_2_x_1_0.bvh").read_bytes())
    assert L.overstate_bvh_frames(bvh_path, extra=7) == (187, 180)
    bvh = read_bvh(bvh_path)
    assert bvh.header_frames == 187 and bvh.n_frames == 180
