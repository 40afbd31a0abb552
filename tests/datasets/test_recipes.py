"""The beat2, genea2023 and zeggs recipes: small fixtures in each real layout, ingested through the CLI.

Expected values come from the fixtures' own files read another way (scipy on the archives' axis-angle, the
csv module on the splits and tsv files, the synthetic model's known joints) or from the layouts' stated facts.
"""
from __future__ import annotations

import csv
import shutil

import numpy as np
import pytest
import soundfile as sf
from scipy.spatial.transform import Rotation, Slerp

from gesturedb.cli import main
from tests.datasets.layouts import (
    SMPLX_JOINT_NAMES,
    SMPLX_PARENTS,
    SMPLX_REST_JOINTS,
    corrupt_beat2_npz,
    corrupt_genea_tsv,
    overstate_bvh_frames,
    truncate_file,
    write_beat2,
    write_genea2023,
    write_smplx_model,
    write_zeggs,
    zeggs_info_row,
)
from warehouse.catalog import query
from warehouse.store import Warehouse

# BEAT2's upper body in SMPL-X names, in the joint map's order (Spine .. LeftHand without Spine3 and Neck1)
# a small corpus of each layout ingested through the command, one per dataset: the slow tier
pytestmark = pytest.mark.slow

SMPLX_UPPER = ("spine1", "spine2", "spine3", "neck", "head", "right_collar", "right_shoulder", "right_elbow",
               "right_wrist", "left_collar", "left_shoulder", "left_elbow", "left_wrist")
GENEA_PREFIXES = (("trn", "trn_2023_v0_000", 5.0), ("val", "val_2023_v0_000", 4.0), ("tst", "tst_2023_v0_000", 3.0))


def _rows(wh, sql):
    return query(wh, sql).to_pylist()


@pytest.fixture(scope="module")
def beat2(tmp_path_factory, prefect_harness):
    root = tmp_path_factory.mktemp("beat2")
    base = write_beat2(root / "src")
    bad = base / "smplxflame_30" / "2_scott_0_5_5.npz"
    shutil.copy(base / "smplxflame_30" / "2_scott_0_4_4.npz", bad)
    corrupt_beat2_npz(bad)
    for sub, ext in (("wave16k", "wav"), ("textgrid", "TextGrid")):
        shutil.copy(base / sub / f"2_scott_0_4_4.{ext}", base / sub / f"2_scott_0_5_5.{ext}")
    with open(base / "train_test_split.csv", "a") as f:
        f.write("2_scott_0_5_5,train\n")
    code = main(["ingest", str(root / "src"), "--dataset", "beat2", "--warehouse", str(root / "wh"), "--quiet"])
    return root, base, Warehouse(root / "wh"), code


def test_beat2_takes_land_with_the_smplx_joint_map_and_the_csv_splits(beat2):
    _, base, wh, code = beat2
    assert code == 1  # one bad archive: the run says so, the others land
    takes = {r["take_id"]: r for r in _rows(wh, "SELECT * FROM takes")}
    assert sorted(takes) == ["2_scott_0_1_1", "2_scott_0_2_2", "2_scott_0_3_3", "2_scott_0_4_4"]
    assert {(r["dataset"], r["joint_map"], r["has_positions"], r["source_fps"]) for r in takes.values()} == {
        ("beat2", "smplx", False, 30)}
    with open(base / "train_test_split.csv") as f:
        expected = {r["id"]: r["type"] for r in csv.DictReader(f) if r["id"] in takes}
    assert {r["take_id"]: r["split"] for r in _rows(wh, "SELECT take_id, split FROM splits")} == expected
    assert _rows(wh, "SELECT DISTINCT len(rotmat) AS w FROM poses") == [{"w": 9 * 13}]
    assert [r["source_joint"] for r in _rows(wh, "SELECT source_joint FROM joint_maps WHERE joint_map = 'smplx' "
                                                 "ORDER BY joint_index")] == list(SMPLX_UPPER)
    error = _rows(wh, "SELECT file, stage, message FROM ingest_errors WHERE take_id = '2_scott_0_5_5'")
    assert error == [{"file": str(base / "smplxflame_30" / "2_scott_0_5_5.npz"), "stage": "motion",
                      "message": error[0]["message"]}]
    with np.load(base / "smplxflame_30" / "2_scott_0_5_5.npz") as z:
        shape = z["poses"].shape
    assert "(frames, 165)" in error[0]["message"] and f"{shape}" in error[0]["message"] and shape[1] == 160


def test_beat2_poses_are_the_archives_rotations_at_60_fps(beat2):
    _, base, wh, _ = beat2
    with np.load(base / "smplxflame_30" / "2_scott_0_2_2.npz") as z:
        rotvec = z["poses"].reshape(-1, 55, 3)[:, [SMPLX_JOINT_NAMES.index(j) for j in SMPLX_UPPER]]
    got = np.array([r["rotmat"] for r in _rows(wh, "SELECT rotmat FROM poses WHERE take_id = '2_scott_0_2_2' "
                                                   "ORDER BY frame")]).reshape(-1, 13, 3, 3)
    n = len(rotvec)
    assert len(got) == 2 * n - 1  # 30 -> 60 fps: every source frame, and one between each two
    for j in range(13):
        truth = Rotation.from_rotvec(rotvec[:, j])
        np.testing.assert_allclose(got[0::2, j], truth.as_matrix(), atol=2e-5)
        half = Slerp(np.arange(n), truth)(np.arange(n - 1) + 0.5).as_matrix()
        np.testing.assert_allclose(got[1::2, j], half, atol=2e-5)


@pytest.mark.slow
def test_beat2_with_an_smplx_model_has_bone_lengths(tmp_path, prefect_harness):
    base = write_beat2(tmp_path / "src", takes=(("2_scott_0_1_1", 2.0, "train"),))
    archive = base / "smplxflame_30" / "2_scott_0_1_1.npz"
    with np.load(archive) as z:
        arrays = dict(z)
    arrays["betas"] = np.eye(300, dtype=np.float32)[0]  # the synthetic model makes every joint 1.03 x its rest
    np.savez(archive, **arrays)
    model = write_smplx_model(tmp_path / "SMPLX_NEUTRAL_2020.npz")
    assert main(["ingest", str(tmp_path / "src"), "--dataset", "beat2", "--warehouse", str(tmp_path / "wh"),
                 "--smplx-model", str(model), "--quiet"]) == 0
    wh = Warehouse(tmp_path / "wh")
    assert _rows(wh, "SELECT has_positions FROM takes") == [{"has_positions": True}]
    stored = {r["joint"]: r["offset"] for r in _rows(wh, "SELECT joint, \"offset\" FROM skeletons")}
    rest = 1.03 * SMPLX_REST_JOINTS * 100.0  # cm
    parents = np.array(SMPLX_PARENTS)
    expected = np.where((parents >= 0)[:, None], rest - rest[np.maximum(parents, 0)], rest)
    np.testing.assert_allclose([stored[j] for j in SMPLX_JOINT_NAMES], expected, atol=1e-4)


@pytest.fixture(scope="module")
def genea(tmp_path_factory, prefect_harness):
    root = tmp_path_factory.mktemp("genea")
    src = write_genea2023(root / "src", prefixes=GENEA_PREFIXES)
    bad_line = corrupt_genea_tsv(src / "val" / "interloctr" / "tsv" / "val_2023_v0_000_interloctr.tsv")
    code = main(["ingest", str(src), "--dataset", "genea2023", "--warehouse", str(root / "wh"), "--quiet"])
    return src, Warehouse(root / "wh"), code, bad_line


def _metadata(src):
    out = {}
    for split in ("trn", "val", "tst"):
        with open(src / split / "metadata.csv") as f:
            for r in csv.DictReader(f):
                out[f"{r['prefix']}_main-agent"] = int(r["main-agent_id"])
                out[f"{r['prefix']}_interloctr"] = int(r["interloctr_id"])
    return out


def test_genea_takes_are_both_agents_split_by_folder_with_metadata_speakers(genea):
    src, wh, code, bad_line = genea
    assert code == 1
    takes = {r["take_id"]: r for r in _rows(wh, "SELECT t.take_id, t.speaker_id, t.joint_map, s.split, t.fps, "
                                                "t.n_frames FROM takes t JOIN splits s USING (take_id)")}
    # the test folder's main agent has speech but no motion (the challenge's inputs): not a take
    assert sorted(takes) == ["trn_2023_v0_000_interloctr", "trn_2023_v0_000_main-agent",
                             "tst_2023_v0_000_interloctr", "val_2023_v0_000_main-agent"]
    speakers = _metadata(src)
    assert {t: r["speaker_id"] for t, r in takes.items()} == {t: speakers[t] for t in takes}
    assert {t: r["split"] for t, r in takes.items()} == {t: {"trn": "train", "val": "val", "tst": "test"}[t[:3]]
                                                         for t in takes}
    assert takes["trn_2023_v0_000_main-agent"]["n_frames"] == 2 * 150 - 1  # 5 s at 30 fps, upsampled to 60
    assert _rows(wh, "SELECT DISTINCT len(rotmat) AS w FROM poses") == [{"w": 9 * 14}]
    tsv = src / "trn" / "main-agent" / "tsv" / "trn_2023_v0_000_main-agent.tsv"
    with open(tsv) as f:
        lines = [row for row in csv.reader(f, delimiter="\t") if row]
    words = _rows(wh, "SELECT word, start_s, end_s FROM words WHERE take_id = 'trn_2023_v0_000_main-agent' "
                      "ORDER BY word_index")
    assert [(w["word"], w["start_s"], w["end_s"]) for w in words] == [(r[2], float(r[0]), float(r[1])) for r in lines]
    error = _rows(wh, "SELECT file, stage, message FROM ingest_errors WHERE take_id = 'val_2023_v0_000_interloctr'")
    bad = src / "val" / "interloctr" / "tsv" / "val_2023_v0_000_interloctr.tsv"
    assert [(e["file"], e["stage"]) for e in error] == [(str(bad), "textgrid")]
    assert f"{bad}:{bad_line}:" in error[0]["message"] and "seconds" in error[0]["message"]


def test_genea_positions_hang_the_arms_through_scapula_and_twist_joints(genea):
    from pipeline.formats.bvh import read_bvh
    from pipeline.motion.joint_maps import GENEA2023
    from pipeline.motion.kinematics import forward_kinematics, joint_columns
    from pipeline.motion.positions import upper_body_chain, upper_body_positions
    from pipeline.motion.upper_body import upper_body_rotmat

    src = genea[0]
    bvh = read_bvh(src / "trn" / "main-agent" / "bvh" / "trn_2023_v0_000_main-agent.bvh")
    reference = bvh.motion[0].astype(np.float64)
    motion = np.repeat(reference[None], 5, axis=0)
    cols = joint_columns(bvh.channels)
    for j in GENEA2023.source_joints:  # the mapped joints move as in frames 0, 10, .., 40; the rest stay put
        c = list(cols[bvh.names.index(j)].rotation_columns)
        motion[:, c] = bvh.motion[0:50:10][:, c]
    world = forward_kinematics(bvh.parents, bvh.offsets, bvh.channels, motion)
    idx = [bvh.names.index(j) for j in GENEA2023.source_joints]
    expected = world[:, idx[1:]] - world[:, idx[:1]]
    chain = upper_body_chain(bvh.names, bvh.parents, bvh.offsets, bvh.channels, reference, joint_map=GENEA2023)
    got = upper_body_positions(upper_body_rotmat(bvh.names, bvh.channels, motion, joint_map=GENEA2023), chain)
    np.testing.assert_allclose(got, expected, atol=1e-3)


@pytest.fixture(scope="module")
def zeggs(tmp_path_factory, prefect_harness):
    root = tmp_path_factory.mktemp("zeggs")
    src = write_zeggs(root / "src")
    claimed, held = overstate_bvh_frames(src / "clean" / "002_Neutral_1_x_1_0.bvh")
    for ext in ("bvh", "wav"):  # a take whose BVH was cut off in its hierarchy
        shutil.copy(src / "clean" / f"006_Sad_0_x_1_0.{ext}", src / "clean" / f"011_Happy_0_x_1_0.{ext}")
    truncate_file(src / "clean" / "011_Happy_0_x_1_0.bvh", 400)
    with open(src / "info.csv", "a") as f:
        f.write(",".join(zeggs_info_row("011_Happy_0", False, 4)) + "\n")
    code = main(["ingest", str(src), "--dataset", "zeggs", "--warehouse", str(root / "wh"), "--quiet"])
    return src, Warehouse(root / "wh"), code, claimed - held


def test_zeggs_styles_split_and_48k_audio_and_no_words(zeggs):
    src, wh, code, extra = zeggs
    assert code == 1  # the cut-off BVH fails alone
    error = _rows(wh, "SELECT file, stage FROM ingest_errors WHERE take_id = '011_Happy_0_x_1_0'")
    assert error == [{"file": str(src / "clean" / "011_Happy_0_x_1_0.bvh"), "stage": "bvh"}]
    rows = {r["take_id"]: r for r in _rows(wh, "SELECT t.take_id, t.speaker_id, t.emotion, s.split, "
                                               "a.source_sample_rate, a.sample_rate, a.n_samples, t.n_frames "
                                               "FROM takes t JOIN splits s USING (take_id) JOIN audio a USING (take_id)")}
    # the default split rule is ZEGGS' own: info.csv's validation column (TRUE for 002_Neutral_1 only)
    assert {t: (r["emotion"], r["split"]) for t, r in rows.items()} == {
        "001_Neutral_0_x_1_0": ("neutral", "train"), "002_Neutral_1_x_1_0": ("neutral", "val"),
        "003_Neutral_2_x_1_0": ("neutral", "train"), "006_Sad_0_x_1_0": ("sad", "train")}
    wav = sf.info(src / "clean" / "001_Neutral_0_x_1_0.wav")
    r = rows["001_Neutral_0_x_1_0"]
    assert (r["source_sample_rate"], r["sample_rate"], wav.samplerate) == (48000, 16000, 48000)
    assert r["n_samples"] == round(wav.frames * 16000 / 48000) and r["n_frames"] == 240
    assert _rows(wh, "SELECT count(*) AS n FROM words") == [{"n": 0}]
    assert {r["speaker_id"] for r in rows.values()} == {1}
    line = _rows(wh, "SELECT header_extra FROM alignment WHERE take_id = '002_Neutral_1_x_1_0'")
    assert line == [{"header_extra": extra}] and extra == 10


def test_report_alignment_prints_every_take_and_draws_the_plot(genea, tmp_path, capsys):
    _, wh, _, _ = genea
    png = tmp_path / "alignment.png"
    assert main(["report", "alignment", "--warehouse", str(wh.root), "--plot", str(png), "--format", "csv"]) == 0
    out = capsys.readouterr().out
    header, *lines = [x.replace('"', "") for x in out.splitlines() if x and not x.startswith("plot:")]
    assert header.startswith("take_id,speaker_id,dataset,source_fps,source_frame_time,source_frames,header_frames")
    assert len(lines) == 4 and all(",trim," in x for x in lines)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["report", "alignment", "--warehouse", str(wh.root), "--only-mismatched", "--no-plot",
                 "--format", "csv"]) == 0
    assert capsys.readouterr().out.strip().count("\n") == 0  # the header only: every fixture take is aligned


def test_a_second_dataset_is_refused_by_a_warehouse_of_another(zeggs, genea, capsys):
    genea_src, wh = genea[0], zeggs[1]
    assert main(["ingest", str(genea_src), "--dataset", "genea2023", "--warehouse", str(wh.root)]) == 2
    assert "holds zeggs takes; ingest genea2023 into a warehouse of its own" in capsys.readouterr().err


def test_the_overlap_rule_cuts_pads_or_refuses_a_take_whose_audio_runs_long(tmp_path):
    from pipeline.datasets import recipe
    from pipeline.datasets.options import IngestOptions
    from pipeline.errors import AlignmentError

    src = write_zeggs(tmp_path, takes=(("001_Neutral_0_x_1_0", 3.0),))
    wav = src / "clean" / "001_Neutral_0_x_1_0.wav"
    audio, rate = sf.read(wav)
    sf.write(wav, np.concatenate([audio, 0.1 * np.ones(2 * rate)]), rate)  # 2 s more speech than motion
    zeggs = recipe("zeggs")
    (source,) = zeggs.prepare(src, None)
    trimmed = zeggs.process(source, IngestOptions(split_rule="style", overlap="trim"))
    padded = zeggs.process(source, IngestOptions(split_rule="style", overlap="pad"))
    assert (trimmed.n_frames, padded.n_frames) == (180, 300)  # 3 s of motion at 60 fps; 5 s of audio
    np.testing.assert_array_equal(padded.rotmat_60fps[180:], np.repeat(padded.rotmat_60fps[179:180], 120, axis=0))
    np.testing.assert_array_equal(padded.rotmat_60fps[:180], trimmed.rotmat_60fps)
    assert trimmed.alignment.audio_s == pytest.approx(5.0) and trimmed.alignment.cut_s == pytest.approx(3.0)
    assert any("trim to 3.000 s" in w.message for w in trimmed.warnings)
    with pytest.raises(AlignmentError, match=r"audio is 5\.000 s but motion .* is 3\.000 s"):
        zeggs.process(source, IngestOptions(split_rule="style", overlap="refuse"))


def test_beat2_without_a_body_model_says_how_to_get_positions(beat2, tmp_path, capsys):
    _, base, wh, _ = beat2
    code = main(["generate", "--warehouse", str(wh.root), "--audio", str(base / "wave16k" / "2_scott_0_2_2.wav"),
                 "--speaker", "2", "--out", str(tmp_path / "g.bvh"), "--preview", str(tmp_path / "g.mp4")])
    err = capsys.readouterr().err
    assert code == 2 and "no bone lengths" in err and "--smplx-model" in err and "smpl-x.is.tue.mpg.de" in err
    assert not (tmp_path / "g.bvh").exists()


def test_the_fgd_autoencoder_of_another_joint_map_uses_its_speakers_bone_lengths(genea):
    from flows.train import run_train
    from pipeline.encoders.fgd_autoencoder import config_positions
    from pipeline.formats.bvh import read_bvh
    from pipeline.motion.joint_maps import GENEA2023
    from pipeline.motion.positions import upper_body_chain, upper_body_positions
    from warehouse.features import load_poses
    from warehouse.models import load_encoder

    src, wh, _, _ = genea
    run_train(wh.root, kinds=["fgd"], steps=3, quiet=True)
    fgd = load_encoder(wh, "fgd").model
    assert fgd.config.chain_joints == GENEA2023.joints
    # speaker 2 (the smallest training speaker) is trn_2023_v0_000's main agent: its BVH's bone lengths
    bvh = read_bvh(src / "trn" / "main-agent" / "bvh" / "trn_2023_v0_000_main-agent.bvh")
    chain = upper_body_chain(bvh.names, bvh.parents, bvh.offsets, joint_map=GENEA2023)
    poses = load_poses(wh, ["trn_2023_v0_000_main-agent"])["trn_2023_v0_000_main-agent"]
    np.testing.assert_allclose(config_positions(poses, fgd.config),
                               upper_body_positions(poses, chain).reshape(len(poses), -1), atol=1e-4)
    assert fgd.embed([poses])[0].shape[1] == 32  # GENEA's 32-d features, from 13 joints x 3 per frame
