"""Generation from the warehouse: search layer, query features, BVH output, generations and evaluations."""
from __future__ import annotations

import bvh as peer
import numpy as np
import pytest

from flows.generate import GenerateRequest, generate
from pipeline.formats.bvh import read_bvh
from warehouse.catalog import query
from warehouse.search_db import choose_encoders, load_matching_database


def _q(wh, sql):
    return query(wh, sql).to_pylist()


@pytest.fixture(scope="module")
def held_out(encoded_warehouse):
    root, wh, ids, _ = encoded_warehouse
    return wh, ids, root / "src" / "2" / "2_scott_0_1_1"


def test_database_windows_come_from_the_train_split(held_out):
    wh, ids, _ = held_out
    loaded = load_matching_database(wh, [2], "train", choose_encoders(wh))
    db = loaded.db
    # 2_scott_0_9_9 and 2_scott_0_10_10 are 20 s each: 5 complete 4 s windows apiece; 2_scott_0_1_1 is test.
    assert db.n_windows == 10 and set(loaded.window_take) == {"2_scott_0_9_9", "2_scott_0_10_10"}
    assert db.codes.shape == (10, 30) and db.audio_units.shape == (10, 398, 2)
    assert db.text.shape == (10, 30, 384) and db.phase.shape == (10, 240, 16)
    first = _q(wh, f"SELECT code FROM gesture_codes WHERE take_id = '2_scott_0_10_10' AND encoder_id = "
                   f"'{ids['gesture']}' ORDER BY code_index LIMIT 60")
    assert db.codes[:2].ravel().tolist() == [r["code"] for r in first]
    assert db.signatures.shape[1] == 135 and db.code_frequency.sum() == pytest.approx(1.0)
    # Rarity counts the train windows' codes only (the released code counts training codes): the 20 s train
    # takes give 5 windows x 30 codes each (their last 0.x s is no window); the test take adds nothing.
    train = _q(wh, f"SELECT code, count(*) AS n FROM gesture_codes WHERE encoder_id = '{ids['gesture']}' "
                   "AND take_id IN ('2_scott_0_9_9', '2_scott_0_10_10') AND code_index < 150 GROUP BY code")
    expected = np.zeros_like(db.code_frequency)
    for r in train:
        expected[r["code"]] = r["n"] / 300
    assert db.code_frequency == pytest.approx(expected)


def test_generate_writes_a_full_skeleton_bvh_and_records_it(held_out, tmp_path):
    wh, ids, take = held_out
    gen = generate(wh.root, GenerateRequest(take.with_suffix(".wav"), 2, take.with_suffix(".TextGrid"),
                                            out=tmp_path / "g.bvh"), quiet=True)
    ours = read_bvh(tmp_path / "g.bvh")
    assert ours.fps == 60 and ours.n_channels == 228 and len(ours.names) == 75
    assert ours.n_frames == gen.n_frames == int(np.ceil(9.0 * 60))
    other = peer.Bvh((tmp_path / "g.bvh").read_text())
    assert other.nframes == ours.n_frames
    np.testing.assert_allclose(np.asarray(other.frames, float), ours.motion, atol=1e-4)
    # joints outside the upper body stay at the skeleton's reference values
    hips = ours.joint_index("LeftUpLeg")
    cols = ours.channel_slices[hips]
    assert np.ptp(ours.motion[:, cols], axis=0).max() == 0.0
    spine_arm = ours.channel_slices[ours.joint_index("RightArm")]
    assert np.ptp(ours.motion[:, spine_arm], axis=0).max() > 0.1
    row = _q(wh, f"SELECT * FROM generations WHERE generation_id = '{gen.generation_id}'")[0]
    assert row["codes"] == gen.result.codes.tolist() and len(row["codes"]) == int(np.ceil(9.0 * 60 / 8))
    assert set(row["source_take_ids"]) <= {"2_scott_0_9_9", "2_scott_0_10_10"}
    assert row["gesture_encoder_id"] == ids["gesture"] and row["text_encoder_id"] == ids["text"]


def test_short_query_silence_and_no_text(held_out, tmp_path):
    import soundfile as sf

    wh, _, take = held_out
    audio, sr = sf.read(take.with_suffix(".wav"), dtype="float32")
    sf.write(tmp_path / "short.wav", audio[: int(1.5 * sr)], sr)
    gen = generate(wh.root, GenerateRequest(tmp_path / "short.wav", 2), quiet=True)
    assert len(gen.result.codes) == int(np.ceil(1.5 * 60 / 8)) and gen.n_frames == 90
    assert "text" not in set(gen.result.step_choice)
    assert _q(wh, f"SELECT text_encoder_id FROM generations WHERE generation_id = '{gen.generation_id}'") == [
        {"text_encoder_id": None}]
    sf.write(tmp_path / "silence.wav", np.zeros(3 * sr, np.float32), sr)
    assert len(generate(wh.root, GenerateRequest(tmp_path / "silence.wav", 2), quiet=True).result.codes) == 23
    sf.write(tmp_path / "tiny.wav", audio[: int(0.3 * sr)], sr)
    with pytest.raises(ValueError, match="0.5 s"):
        generate(wh.root, GenerateRequest(tmp_path / "tiny.wav", 2), quiet=True)


def test_masks_and_substitution(held_out):
    wh, _, take = held_out
    wav, tg = take.with_suffix(".wav"), take.with_suffix(".TextGrid")
    base = generate(wh.root, GenerateRequest(wav, 2, tg), quiet=True)
    masked = generate(wh.root, GenerateRequest(wav, 2, tg, exclude_takes=("2_scott_0_10_10",)), quiet=True)
    assert set(masked.source_take_ids) == {"2_scott_0_9_9"}
    code = int(base.result.codes[0])
    swapped = generate(wh.root, GenerateRequest(wav, 2, tg, substitutions={code: (code + 1) % 256}), quiet=True)
    changed = base.result.codes != swapped.result.codes
    assert changed.any() and (base.result.codes[changed] == code).all()
    assert (swapped.result.codes[changed] == (code + 1) % 256).all()


def test_a_database_without_the_encoders_output_is_refused(held_out, tmp_path):
    import shutil

    from flows.train import run_train
    from warehouse.store import Warehouse

    shutil.copytree(held_out[0].root, tmp_path / "wh")
    other = Warehouse(tmp_path / "wh")
    new_id = run_train(other.root, kinds=["gesture"], steps=5, seed=3, quiet=True)["gesture"]
    with pytest.raises(ValueError, match=f"{new_id}.*gesturedb encode"):
        load_matching_database(other, [2], "train", choose_encoders(other, {"gesture": new_id}))


def test_evaluate_writes_table3_rows(held_out, capsys):
    from flows.evaluate import METHODS, run_evaluate

    wh, ids, _ = held_out
    rows = run_evaluate(wh.root, split="test", speakers=[2], max_seconds=8.0)
    assert [r.name for r in rows] == ["Ground Truth", *METHODS]
    stored = {r["method"]: r for r in _q(wh, "SELECT * FROM evaluations")}
    assert sorted(stored) == sorted(["ground_truth", *METHODS])
    assert {r["speaker_id"] for r in stored.values()} == {2} and {r["n_sequences"] for r in stored.values()} == {1}
    # Each printed row is the one written to the table, column for column.
    for row in rows:
        s = stored["ground_truth" if row.name == "Ground Truth" else row.name]
        written = (s["jerk_mean"], s["jerk_std"], s["acceleration_mean"], s["global_cca"], s["cca_mean"],
                   s["diversity"], s["beat_align"], s["hellinger"])
        returned = (row.jerk.mean, row.jerk.std, row.acceleration.mean, row.global_cca, row.per_sequence_cca.mean,
                    row.diversity, row.beat_align, row.hellinger)
        assert written == pytest.approx(returned, nan_ok=True), row.name
    # Generated motion is not the held-out motion: every method's speeds differ from the truth's, and
    # the random baseline does not track it.
    assert all(row.hellinger > 0.0 for row in rows[1:])
    assert rows[1 + METHODS.index("random")].global_cca < 0.99
    assert "Global CCA" in capsys.readouterr().out


def test_fast_search_equals_the_reference_on_the_demo_database(held_out):
    from flows.generate import QueryEncoders, query_from_speech
    from pipeline.formats.audio import load_audio
    from pipeline.formats.textgrid import read_textgrid, word_intervals
    from pipeline.search.qpgesture import SearchOptions, search
    from tests.search.reference import reference_search

    wh, _, take = held_out
    loaded = load_matching_database(wh, [2], "train", choose_encoders(wh))
    models = QueryEncoders.for_database(wh, loaded.encoders)
    words = word_intervals(read_textgrid(take.with_suffix(".TextGrid")))
    q = query_from_speech(models, load_audio(take.with_suffix(".wav")).samples, words)
    for mode in ("full", "audio_only", "no_phase"):
        fast, ref = search(loaded.db, q, SearchOptions(mode=mode)), reference_search(loaded.db, q, SearchOptions(mode=mode))
        assert fast.codes.tolist() == ref.codes.tolist(), mode
        assert fast.window.tolist() == ref.window.tolist() and fast.position.tolist() == ref.position.tolist()
