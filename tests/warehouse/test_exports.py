"""`gesturedb export`: npz and HDF5 files read back with numpy and h5py against the warehouse's rows (plain SQL)
and soundfile's read of the source audio; ranges cut codes, phase, units and words; BEAT2 exports re-ingest to
the same poses and words."""
from __future__ import annotations

import argparse
import csv

import h5py
import numpy as np
import pytest
import soundfile as sf
from scipy.spatial.transform import Rotation

from gesturedb.cli import export as export_cli
from gesturedb.cli import main
from pipeline.formats.export_formats import EXPORT_FORMATS
from tests.datasets.layouts import SMPLX_JOINT_NAMES
from warehouse.catalog import query
from warehouse.exports import ExportRange, current_encoders, export_ranges, iter_sequences
from warehouse.store import Warehouse

# The encoded demo (tests/conftest.py): 2_scott_0_1_1 (9 s) is speaker 2's held-out take, BEAT's 4-hour rule.
TEST_TAKE, TEST_FRAMES = "2_scott_0_1_1", 9 * 60
SMPLX_UPPER = ("spine1", "spine2", "spine3", "neck", "head", "right_collar", "right_shoulder", "right_elbow",
               "right_wrist", "left_collar", "left_shoulder", "left_elbow", "left_wrist")
NEWEST = {"gesture": "gesture_vqvae", "phase": "phase_pae", "audio": "audio_units_%", "text": "text_minilm"}


def _rows(wh, sql):
    return query(wh, sql).to_pylist()


def _array(wh, sql, column):
    return np.array([r[column] for r in _rows(wh, sql)])


def _newest(wh):
    """group -> encoder id, the newest of its kind(s) by created_at, read from the encoders table."""
    return {g: _rows(wh, f"SELECT encoder_id FROM encoders WHERE kind LIKE '{k}' ORDER BY created_at DESC "
                         "LIMIT 1")[0]["encoder_id"] for g, k in NEWEST.items()}


def _manifest(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_cli_lists_the_registered_formats():
    sub = argparse.ArgumentParser().add_subparsers()
    export_cli.add_parser(sub)
    fmt, = [a for a in sub.choices["export"]._actions if a.dest == "format"]
    assert fmt.choices == list(EXPORT_FORMATS) == ["npz", "h5", "beat2"]


def test_npz_test_split_holds_the_warehouse_rows_and_the_source_audio(encoded_warehouse, tmp_path):
    _, wh, _, _ = encoded_warehouse
    out = tmp_path / "npz"
    assert main(["export", "--warehouse", str(wh.root), "--format", "npz", "--split", "test", "--out", str(out)]) == 0
    splits = _rows(wh, "SELECT take_id, start_s, end_s FROM splits WHERE split = 'test' ORDER BY take_id, start_s")
    assert [(r["take_id"], r["start_s"], r["end_s"]) for r in splits] == [(TEST_TAKE, 0.0, TEST_FRAMES / 60)]
    assert _manifest(out / "manifest.csv") == [{
        "file": f"{TEST_TAKE}_0.npz", "take_id": TEST_TAKE, "speaker_id": "2", "split": "test", "start_frame": "0",
        "n_frames": str(TEST_FRAMES), "start_s": "0.0", "end_s": "9.0"}]
    ids = _newest(wh)
    where = f"take_id = '{TEST_TAKE}'"
    with np.load(out / f"{TEST_TAKE}_0.npz", allow_pickle=False) as z:
        poses = _array(wh, f"SELECT rotmat FROM poses WHERE {where} ORDER BY frame", "rotmat")
        assert z["poses"].dtype == np.float32 and z["poses"].shape == (TEST_FRAMES, 135)
        np.testing.assert_array_equal(z["poses"], poses)
        joints = _rows(wh, "SELECT joint, source_joint FROM joint_maps WHERE joint_map = 'beat' ORDER BY joint_index")
        assert list(z["joints"]) == [r["joint"] for r in joints] and list(z["source_joints"]) == [
            r["source_joint"] for r in joints]
        source = _rows(wh, f"SELECT source_path FROM audio WHERE {where}")[0]["source_path"]
        wav, rate = sf.read(source, start=0, stop=TEST_FRAMES * 16000 // 60, dtype="float32")
        assert rate == 16000 and z["audio"].dtype == np.float32
        np.testing.assert_array_equal(z["audio"], wav)
        words = _rows(wh, f"SELECT word, start_s, end_s FROM words WHERE {where} ORDER BY word_index")
        assert list(z["words"]) == [w["word"] for w in words] and len(words) > 5
        np.testing.assert_array_equal(z["word_start"], [w["start_s"] for w in words])
        np.testing.assert_array_equal(z["word_end"], [w["end_s"] for w in words])
        codes = _array(wh, f"SELECT code FROM gesture_codes WHERE {where} AND encoder_id = '{ids['gesture']}' "
                           "ORDER BY code_index", "code")
        assert z["codes"].dtype == np.int16 and len(codes) == TEST_FRAMES // 8 and int(z["code_offset"]) == 0
        np.testing.assert_array_equal(z["codes"], codes)
        for key in ("phase", "frequency", "amplitude", "offset"):
            expected = _array(wh, f'SELECT "{key}" FROM phase WHERE {where} AND encoder_id = \'{ids["phase"]}\' '
                                  "ORDER BY frame", key)
            assert z[key].shape == (TEST_FRAMES, 8)
            np.testing.assert_array_equal(z[key], expected)
        # windows 0-4 s, 4-8 s and the zero-padded 8-12 s one, whose steps are kept while they start before 9 s
        units = _rows(wh, f"SELECT \"window\" AS w, step, g0, g1 FROM audio_units WHERE {where} AND encoder_id = "
                          f"'{ids['audio']}' AND \"window\" * 4 + step * 0.01 < 9 - 1e-6 ORDER BY w, step")
        assert len(units) == 2 * 398 + 100 and z["audio_units"].dtype == np.int16
        np.testing.assert_array_equal(z["audio_units"], [[u["g0"], u["g1"]] for u in units])
        np.testing.assert_allclose(z["audio_unit_start_s"], [4 * u["w"] + 0.01 * u["step"] for u in units],
                                   atol=1e-9)
        text = _array(wh, f"SELECT embedding FROM text_context WHERE {where} AND encoder_id = '{ids['text']}' "
                          "ORDER BY code_index", "embedding")
        assert z["text_embedding"].shape == (TEST_FRAMES // 8, 384)
        np.testing.assert_array_equal(z["text_embedding"], text)
        scalars = {k: z[k].item() for k in ("take_id", "speaker_id", "split", "fps", "sample_rate", "start_s",
                                             "end_s", "joint_map", "start_frame")}
        assert scalars == {"take_id": TEST_TAKE, "speaker_id": 2, "split": "test", "fps": 60, "sample_rate": 16000,
                           "start_s": 0.0, "end_s": 9.0, "joint_map": "beat", "start_frame": 0}
        assert {g: z[f"{g}_encoder_id"].item() for g in NEWEST} == ids


@pytest.mark.slow
def test_h5_holds_what_the_npz_files_hold_for_every_split_range_of_the_chosen_speaker(encoded_warehouse, tmp_path):
    _, wh, _, _ = encoded_warehouse
    h5, folder = tmp_path / "speaker2.h5", tmp_path / "npz"
    for fmt, out in (("h5", h5), ("npz", folder)):
        assert main(["export", "--warehouse", str(wh.root), "--format", fmt, "--speakers", "2",
                     "--out", str(out)]) == 0
    ranges = _rows(wh, "SELECT s.take_id, s.split, s.start_s FROM splits s JOIN takes t USING (take_id) "
                       "WHERE t.speaker_id = 2 ORDER BY s.take_id, s.start_s")
    names = [f"{r['take_id']}_{round(r['start_s'] * 60)}" for r in ranges]
    assert len(names) == 3 and [m["file"] for m in _manifest(tmp_path / "speaker2.h5.manifest.csv")] == names
    with h5py.File(h5, "r") as f:
        assert sorted(f) == sorted(names) and f.attrs["fps"] == 60 and f.attrs["sample_rate"] == 16000
        for name, r in zip(names, ranges):
            group = f[name]
            assert group.attrs["split"] == r["split"] and group.attrs["take_id"] == r["take_id"]
            with np.load(folder / f"{name}.npz", allow_pickle=False) as z:
                assert set(group) | set(group.attrs) == set(z.files)
                for key in group:
                    got = group[key].asstr()[()] if group[key].dtype.kind == "O" else group[key][()]
                    np.testing.assert_array_equal(got, z[key], err_msg=f"{name}/{key}")
                    assert got.dtype.kind in "OU" or got.dtype == z[key].dtype
                for key, value in group.attrs.items():
                    assert value == z[key].item(), f"{name}.{key}"


def test_ranges_cut_the_take_into_sequences_with_their_own_codes_units_and_words(encoded_warehouse):
    _, wh, _, _ = encoded_warehouse
    take = next(r.take for r in export_ranges(wh, "test"))
    # frames [0, 300) and [300, 540): 5 s and 4 s, the second starting inside code 37 (frames 296..303)
    first, second = iter_sequences(wh, [ExportRange(take, "test", 0, 300), ExportRange(take, "test", 300, 540)],
                                   current_encoders(wh))
    whole = next(iter_sequences(wh, export_ranges(wh, "test"), current_encoders(wh)))
    assert (first.name, second.name) == (f"{TEST_TAKE}_0", f"{TEST_TAKE}_300")
    np.testing.assert_array_equal(np.concatenate([first.poses, second.poses]), whole.poses)
    assert (len(first.audio), len(second.audio)) == (300 * 800 // 3, 240 * 800 // 3)
    np.testing.assert_array_equal(np.concatenate([first.audio, second.audio]), whole.audio)
    codes = whole.encoded["codes"]
    assert int(first.encoded["code_offset"]) == 0 and int(second.encoded["code_offset"]) == 4
    np.testing.assert_array_equal(first.encoded["codes"], codes[:37])  # code 37 straddles the cut: in neither
    np.testing.assert_array_equal(second.encoded["codes"], codes[38:67])
    np.testing.assert_array_equal(second.encoded["text_embedding"], whole.encoded["text_embedding"][38:67])
    np.testing.assert_array_equal(second.encoded["phase"], whole.encoded["phase"][300:])
    # units: window 0 (0-4 s) lies in the first range, window 1 (4-8 s) in neither, the padded 8-12 s one in the
    # second, its steps kept while they start before the take's end (9 s = 4 s into the range)
    units = whole.encoded["audio_units"]
    np.testing.assert_array_equal(first.encoded["audio_units"], units[:398])
    np.testing.assert_array_equal(second.encoded["audio_units"], units[2 * 398:])
    np.testing.assert_allclose(second.encoded["audio_unit_start_s"], 3.0 + 0.01 * np.arange(100), atol=1e-9)
    # words: each range's own, relative to its start; one that runs across the cut is in both, clipped
    starts, ends = whole.word_start, whole.word_end
    a = ends > 5.0
    b = starts < 5.0
    assert first.words == [w for w, k in zip(whole.words, b) if k]
    assert second.words == [w for w, k in zip(whole.words, a) if k]
    np.testing.assert_allclose(second.word_start, np.maximum(starts[a], 5.0) - 5.0)
    np.testing.assert_allclose(first.word_end, np.minimum(ends[b], 5.0))


def test_bad_split_and_beat2_of_a_bvh_warehouse_are_refused_in_one_line(encoded_warehouse, tmp_path, capsys):
    _, wh, _, _ = encoded_warehouse
    assert main(["export", "--warehouse", str(wh.root), "--format", "npz", "--split", "tset",
                 "--out", str(tmp_path / "a")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"gesturedb export: no split 'tset' in warehouse {wh.root}; its splits are test, train"
    assert main(["export", "--warehouse", str(wh.root), "--format", "beat2", "--split", "test",
                 "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"take {TEST_TAKE} has joint map 'beat'" in err and "--format npz or h5" in err
    assert not (tmp_path / "b").exists()  # refused before anything was written


@pytest.fixture(scope="module")
def beat2_round_trip(tmp_path_factory, beat2_warehouse):
    """The session's BEAT2 warehouse exported as BEAT2 (root/out) and that export ingested (root/again)."""
    root, wh = tmp_path_factory.mktemp("beat2_export"), beat2_warehouse[1]
    assert main(["export", "--warehouse", str(wh.root), "--format", "beat2", "--out", str(root / "out")]) == 0
    assert main(["ingest", str(root / "out"), "--dataset", "beat2", "--warehouse", str(root / "again"),
                 "--quiet"]) == 0
    return root, wh, Warehouse(root / "again")


@pytest.mark.slow
def test_beat2_export_ingests_back_to_the_same_poses_words_and_splits(beat2_round_trip):
    _, wh, again = beat2_round_trip
    for sql in ("SELECT take_id, split, start_s, end_s FROM splits ORDER BY 1",
                "SELECT take_id, word_index, word, start_s, end_s FROM words ORDER BY 1, 2",
                "SELECT take_id, speaker_id, n_frames, joint_map FROM takes ORDER BY 1"):
        assert _rows(again, sql) == _rows(wh, sql) != []
    poses = "SELECT take_id, frame, rotmat FROM poses ORDER BY take_id, frame"
    first, second = _rows(wh, poses), _rows(again, poses)
    assert [(r["take_id"], r["frame"]) for r in second] == [(r["take_id"], r["frame"]) for r in first]
    np.testing.assert_allclose([r["rotmat"] for r in second], [r["rotmat"] for r in first], atol=1e-5)


@pytest.mark.slow
def test_beat2_archives_hold_the_mapped_rotations_and_the_reference_pose(beat2_round_trip):
    root, wh, _ = beat2_round_trip
    with open(root / "out" / "train_test_split.csv", newline="") as f:
        assert list(csv.DictReader(f)) == [{"id": "2_scott_0_1_1", "type": "train"},
                                           {"id": "2_scott_0_2_2", "type": "test"}]
    take = "2_scott_0_2_2"
    with np.load(root / "out" / "smplxflame_30" / f"{take}.npz") as z:
        n = _rows(wh, f"SELECT n_frames FROM takes WHERE take_id = '{take}'")[0]["n_frames"]
        assert z["poses"].shape == (n, 165) and z["trans"].shape == (n, 3) and z["betas"].shape == (300,)
        assert z["expressions"].shape == (n, 100) and float(z["mocap_frame_rate"]) == 60.0
        rotvec = z["poses"].reshape(n, 55, 3)
        trans = z["trans"]
    stored = _array(wh, f"SELECT rotmat FROM poses WHERE take_id = '{take}' ORDER BY frame", "rotmat")
    mapped = [SMPLX_JOINT_NAMES.index(j) for j in SMPLX_UPPER]
    got = Rotation.from_rotvec(rotvec[:, mapped].reshape(-1, 3)).as_matrix().reshape(n, 13 * 9)
    np.testing.assert_allclose(got, stored, atol=1e-5)
    others = np.setdiff1d(np.arange(55), mapped)
    np.testing.assert_array_equal(rotvec[:, others], np.repeat(rotvec[:1, others], n, axis=0))  # reference frame
    np.testing.assert_array_equal(trans, np.repeat(trans[:1], n, axis=0))
    assert np.abs(rotvec[:, mapped]).max() > 0.1  # the mapped joints move
    info = sf.info(root / "out" / "wave16k" / f"{take}.wav")
    assert info.samplerate == 16000 and info.subtype == "PCM_16" and info.frames == -(-n * 16000 // 60)


@pytest.mark.slow
def test_beat2_at_30_fps_keeps_every_second_frame(beat2_round_trip, tmp_path):
    root, wh, _ = beat2_round_trip
    out = tmp_path / "b30"
    assert main(["export", "--warehouse", str(wh.root), "--format", "beat2", "--split", "test", "--fps", "30",
                 "--out", str(out)]) == 0
    with np.load(out / "smplxflame_30" / "2_scott_0_2_2.npz") as z30, \
            np.load(root / "out" / "smplxflame_30" / "2_scott_0_2_2.npz") as z60:
        assert float(z30["mocap_frame_rate"]) == 30.0 and len(z30["poses"]) == (len(z60["poses"]) - 1) // 2 + 1
        np.testing.assert_allclose(z30["poses"], z60["poses"][::2], atol=1e-6)
    with open(out / "train_test_split.csv", newline="") as f:
        assert list(csv.DictReader(f)) == [{"id": "2_scott_0_2_2", "type": "test"}]


@pytest.mark.slow
def test_an_export_at_a_snapshot_holds_the_takes_committed_by_then(beat2_round_trip, tmp_path, capsys):
    from warehouse.lake import snapshots

    _, wh, _ = beat2_round_trip
    first = next(r for r in snapshots(wh.connection()).to_pylist()
                 if (r["commit_message"] or "").startswith("ingest "))
    take = first["commit_message"].split()[1]  # "ingest <take> <commit>": the first take committed
    out = tmp_path / "then"
    args = ["export", "--warehouse", str(wh.root), "--format", "npz", "--no-encoded",
            "--snapshot", str(first["snapshot_id"]), "--out", str(out)]
    assert main(args) == 0
    assert [m["take_id"] for m in _manifest(out / "manifest.csv")] == [take]
    with np.load(out / f"{take}_0.npz", allow_pickle=False) as z:
        assert z["poses"].shape[1] == 13 * 9 and z["joint_map"].item() == "smplx"
        assert not {"codes", "phase", "audio_units", "text_embedding", "gesture_encoder_id"} & set(z.files)
    assert main(args) == 2  # the folder now holds files
    assert f"--out {out} is not empty" in capsys.readouterr().err
