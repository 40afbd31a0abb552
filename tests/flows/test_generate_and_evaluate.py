"""Generation from the warehouse: search layer, query features, BVH output, generations and evaluations."""
from __future__ import annotations

from datetime import datetime, timezone

import bvh as peer
import numpy as np
import pytest

from flows.generate import GenerateRequest, generate
from pipeline.formats.bvh import read_bvh
from tests.encoded_warehouse import copy_lake
from warehouse.catalog import query
from warehouse.search_db import choose_encoders, load_matching_database
from warehouse.store import Warehouse


def _q(wh, sql):
    return query(wh, sql).to_pylist()


@pytest.fixture(scope="module")
def held_out(encoded_warehouse, tmp_path_factory):
    """A copy of the encoded warehouse (generate and evaluate record their runs), its encoder ids, a test take."""
    root, _, ids, _ = encoded_warehouse
    wh = Warehouse(copy_lake(root / "wh", tmp_path_factory.mktemp("generate") / "wh"))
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


@pytest.mark.slow
def test_a_database_without_the_encoders_output_is_refused(held_out, tmp_path):
    from flows.train import run_train

    other = Warehouse(copy_lake(held_out[0].root, tmp_path / "wh"))
    new_id = run_train(other.root, kinds=["gesture"], steps=1, seed=3, quiet=True)["gesture"]  # any new encoder
    with pytest.raises(ValueError, match=f"{new_id}.*gesturedb encode"):
        load_matching_database(other, [2], "train", choose_encoders(other, {"gesture": new_id}))


def test_one_seed_gave_equal_length_queries_the_same_random_windows(held_out):
    # The cause of `random`'s "± 0.00": the random baseline draws from the seed alone, so two different queries
    # of the same length got the same windows, hence identical motion. Per-query seeds draw different windows.
    from flows.generate import QueryEncoders, query_from_speech
    from pipeline.evaluation.naming import query_seed
    from pipeline.formats.audio import load_audio
    from pipeline.search.qpgesture import SearchOptions, search

    wh, _, take = held_out
    loaded = load_matching_database(wh, [2], "train", choose_encoders(wh))
    models = QueryEncoders.for_database(wh, loaded.encoders)
    audio = load_audio(take.with_suffix(".wav")).samples
    half = len(audio) // 2
    queries = [query_from_speech(models, part, None) for part in (audio[:half], audio[half: 2 * half])]
    same = [search(loaded.db, q, SearchOptions(mode="random", seed=0)) for q in queries]
    assert same[0].codes.tolist() == same[1].codes.tolist()
    own = [search(loaded.db, q, SearchOptions(mode="random", seed=query_seed(0, take.stem, a, a + half, "random")))
           for q, a in zip(queries, (0, half))]
    assert own[0].codes.tolist() != own[1].codes.tolist()


def _latest_evaluation(wh) -> list[dict]:
    return _q(wh, "SELECT * FROM evaluations WHERE evaluation_id = (SELECT evaluation_id FROM evaluations "
                  "ORDER BY created_at DESC LIMIT 1) ORDER BY protocol, method")


@pytest.mark.slow
def test_evaluate_scores_every_protocol_and_stores_its_parameters(held_out, capsys):
    import json

    from flows.evaluate import METHODS, run_evaluate
    from pipeline.evaluation.naming import method_label
    from pipeline.motion.positions import POSITION_JOINTS

    wh, ids, _ = held_out
    audio_kind = choose_encoders(wh).audio.kind
    profiles = {"gesture": "small", "phase": "small", "audio": "small", "text": "loaded", "fgd": "small"}
    names = ["ground_truth", *(method_label(m, audio_kind, profiles) for m in METHODS)]
    # the fixture trains the small profiles: the full method's row says so
    assert names[1] == "qpgesture[small]" and names[2:] == list(METHODS[1:])
    # the 9 s held-out take as two 4.5 s queries: equal lengths, the case that gave `random` a std of 0.00
    rows = run_evaluate(wh.root, split="test", speakers=[2], max_seconds=9.0, segment_seconds=4.5)
    assert [(r.protocol.name, r.method) for r in rows] == [(p, n) for p in ("genea", "repr", "beat") for n in names]
    stored = {(r["protocol"], r["method"]): r for r in _latest_evaluation(wh)}
    assert set(stored) == {(r.protocol.name, r.method) for r in rows}
    for row in rows:  # each returned row is the one written, metric for metric
        s = stored[(row.protocol.name, row.method)]
        assert s["speaker_id"] == 2 and s["n_sequences"] == 2 and s["n_frames"] == 540
        assert (s["jerk_mean"], s["cca_mean"], s["hellinger"], s["fgd"], s["beat_align"], s["srgr"]) == pytest.approx(
            tuple(row.value(k) if k in row.values else None
                  for k in ("jerk", "cca", "hellinger", "fgd", "beat_align", "srgr")), nan_ok=True)
        assert (s["gesture_encoder_id"], s["phase_encoder_id"], s["audio_encoder_id"], s["text_encoder_id"],
                s["fgd_encoder_id"]) == (ids["gesture"], ids["phase"], ids["audio"], ids["text"], ids["fgd"])
        assert s["audio_encoder_kind"] == audio_kind and json.loads(s["encoder_profiles_json"]) == profiles
        assert json.loads(s["run_json"])["segment_seconds"] == 4.5
        assert s["search_mode"] == (None if row.method == "ground_truth" else
                                    {"qpgesture": "full"}.get(row.method.split("[")[0], row.method))
    genea = json.loads(stored[("genea", "random")]["protocol_json"])
    assert (genea["protocol"], genea["fps"], genea["hist_joints"], genea["hist_bin_width"], genea["cca_max_iter"]) == (
        "genea", 60, list(POSITION_JOINTS), 1.0, 1500)
    assert (genea["fgd_window"], genea["fgd_stride"]) == (60, 30)  # the small FGD autoencoder's 1 s windows
    beat = json.loads(stored[("beat", "random")]["protocol_json"])
    assert (beat["sigma_s"], beat["order"], beat["order_fps"], beat["order_frames"], beat["trim_s"]) == (
        0.3, 7, 30.0, 14, 2.0) and "fgd_window" not in beat
    assert (beat["l1div_joints"], beat["l1div_unit"]) == (list(POSITION_JOINTS), "m")
    repr_ = json.loads(stored[("repr", "random")]["protocol_json"])
    assert (repr_["derivative_fps"], repr_["hist_joints"], repr_["cca_max_iter"]) == (20.0, ["RightHand", "LeftHand"], 500)
    # a protocol leaves the others' metrics empty
    assert stored[("genea", "random")]["l1div"] is None and stored[("beat", "random")]["jerk_mean"] is None
    # every query has its own seed: the random baseline's two equal-length queries differ
    random_jerk = next(r for r in rows if r.protocol.name == "genea" and r.method == "random").values["jerk"]
    assert random_jerk.std > 0.0
    truth = {r.protocol.name: r for r in rows if r.method == "ground_truth"}
    assert truth["genea"].value("fgd") == 0.0 and truth["genea"].value("hellinger") == 0.0
    generated = [r for r in rows if r.method != "ground_truth"]
    assert all(r.value("hellinger") > 0.0 for r in generated if r.protocol.name != "beat")
    assert all(0.0 < r.value("fgd") < float("inf") for r in generated if r.protocol.name == "genea")
    assert 0.0 <= truth["beat"].value("srgr") and 0.0 < truth["beat"].value("l1div") < 10.0  # metres
    out = capsys.readouterr().out
    assert f"encoders: gesture {ids['gesture']} (gesture_vqvae, small)" in out
    assert f"fgd {ids['fgd']} (fgd_autoencoder, small)" in out
    assert "protocol genea (genea-workshop/genea_numerical_evaluations): fps 60" in out and "protocol beat (" in out
    # every table is headed by the profiles that ran
    caption = "encoder profiles (not the paper's encoders): gesture small, phase small, audio small ("
    lines = out.splitlines()
    headers = [i for i, line in enumerate(lines) if line.startswith("Name ")]
    assert len(headers) == 3 and all(lines[i - 1].startswith(caption) for i in headers)
    assert "L1div (m)" in out and "qpgesture[small] " in out


@pytest.mark.slow
def test_an_older_evaluations_table_gets_the_new_columns(held_out, tmp_path):
    from flows.evaluate import write_evaluations
    from schemas.tables import EVALUATIONS

    old = Warehouse(copy_lake(held_out[0].root, tmp_path / "wh"))
    con = old.connection()
    v1 = [n for n, _, _ in EVALUATIONS.columns[:17]]  # the v1 table ended at hellinger
    con.execute("BEGIN")
    for name, _, _ in EVALUATIONS.columns[17:]:
        con.execute(f'ALTER TABLE evaluations DROP COLUMN "{name}"')
    con.execute("DELETE FROM evaluations")
    con.execute(f"INSERT INTO evaluations ({', '.join(v1)}) VALUES ('v1run', now(), 'test', 2, 'qpgesture', 1, "
                "'vq-x', 1.0, 0.0, 2.0, 0.0, 0.9, 0.9, 0.0, 3.0, 0.5, 0.1)")
    con.execute("UPDATE catalog_digest SET digest = 'before-v2'")
    con.execute("COMMIT")
    record = {n: None for n in (c for c, _, _ in EVALUATIONS.columns)}
    record.update(evaluation_id="v2run", created_at=datetime.now(timezone.utc), split="test", speaker_id=2,
                  method="random", n_sequences=1, protocol="beat", protocol_json="{}", l1div=12.5)
    write_evaluations(old, "v2run", [record])
    got = {r["evaluation_id"]: r for r in _q(old, "SELECT * FROM evaluations")}
    assert got["v1run"]["protocol"] is None and got["v1run"]["jerk_mean"] == 1.0
    assert got["v2run"]["protocol"] == "beat" and got["v2run"]["l1div"] == 12.5
    assert got["v1run"]["encoder_profiles_json"] is None  # v3's column, added to the older table
    versions = {r["table_name"]: r["version"] for r in _q(old, "SELECT table_name, version FROM schema_versions")}
    assert versions["evaluations"] == 3


@pytest.mark.slow
def test_fast_search_equals_the_reference_on_the_demo_database(held_out):
    from flows.generate import QueryEncoders, query_from_speech
    from pipeline.formats.audio import load_audio
    from pipeline.formats.textgrid import read_textgrid, word_intervals
    from pipeline.search.qpgesture import SearchOptions, search
    from pipeline.search.reference import reference_search

    wh, _, take = held_out
    loaded = load_matching_database(wh, [2], "train", choose_encoders(wh))
    models = QueryEncoders.for_database(wh, loaded.encoders)
    words = word_intervals(read_textgrid(take.with_suffix(".TextGrid")))
    q = query_from_speech(models, load_audio(take.with_suffix(".wav")).samples, words)
    for mode in ("full", "audio_only", "no_phase"):
        fast, ref = search(loaded.db, q, SearchOptions(mode=mode)), reference_search(loaded.db, q, SearchOptions(mode=mode))
        assert fast.codes.tolist() == ref.codes.tolist(), mode
        assert fast.window.tolist() == ref.window.tolist() and fast.position.tolist() == ref.position.tolist()
