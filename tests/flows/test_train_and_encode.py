"""Train and encode flows on a small demo warehouse: tables, encoder ids, incrementality, SQL statistics."""
from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from flows.encode import run_encode
from flows.ingest import run_ingest
from flows.train import run_train
from pipeline.contract import STEPS_PER_WINDOW
from pipeline.demo.corpus import DemoTake, write_demo_corpus
from pipeline.encoders.audio_windows import step_count
from schemas.tables import DERIVED_TABLES
from warehouse.catalog import query
from warehouse.models import find_encoder, list_encoders
from tests.conftest import ENCODED_TAKES as TAKES
from tests.encoded_warehouse import copy_lake
from warehouse.store import Warehouse


def _q(wh, sql):
    return query(wh, sql).to_pylist()


@pytest.fixture(scope="module")
def encoded(encoded_warehouse):
    return encoded_warehouse


def test_every_encoder_is_registered_with_its_data(encoded):
    _, wh, ids, summary = encoded
    assert set(ids) == {"gesture", "phase", "audio", "text", "fgd"}
    # four kinds write per-take tables; the FGD autoencoder writes none, so encode has nothing to do for it
    assert summary.count("failed") == 0 and summary.count("ok") == 4 * len(TAKES)
    rows = {r["kind"]: r for r in _q(wh, "SELECT * FROM encoders")}
    assert set(rows) == {"gesture_vqvae", "phase_pae", "audio_units_vqwav2vec", "text_minilm", "fgd_autoencoder"}
    vq = rows["gesture_vqvae"]
    assert vq["encoder_id"] == ids["gesture"] and vq["encoder_id"].startswith("vq-")
    assert vq["train_split"] == "train" and vq["train_takes"] == 3  # 2_scott_0_1_1 is a test take
    assert vq["train_fingerprint"] and (wh.root / vq["checkpoint"]).is_file()
    metrics = json.loads(vq["metrics_json"])
    assert metrics["last_loss"] < metrics["first_loss"]
    text = rows["text_minilm"]
    assert "all-MiniLM-L6-v2" in text["model_id"] and len(text["weights_sha256"]) == 64


def test_gesture_codes_one_per_8_frames(encoded):
    _, wh, ids, _ = encoded
    n_codes = find_encoder(wh, "gesture").n_codes
    for r in _q(wh, "SELECT t.take_id, t.n_frames, count(c.code) AS n, min(c.code) AS lo, max(c.code) AS hi, "
                    "max(c.start_frame) AS last_start, count(DISTINCT c.encoder_id) AS e "
                    "FROM takes t JOIN gesture_codes c USING (take_id) GROUP BY ALL"):
        assert r["n"] == r["n_frames"] // 8 and r["last_start"] == 8 * (r["n"] - 1)
        assert 0 <= r["lo"] <= r["hi"] < n_codes and r["e"] == 1
    sig = _q(wh, f"SELECT count(*) AS n, min(len(signature)) AS d FROM code_signatures WHERE encoder_id = '{ids['gesture']}'")
    assert sig == [{"n": n_codes, "d": 135}]


def test_codes_decode_to_poses_with_bounded_error(encoded):
    from warehouse.models import load_encoder
    from pipeline.encoders.gesture_vqvae import decode_codes
    from warehouse.features import list_takes, take_poses

    _, wh, ids, _ = encoded
    take = next(t for t in list_takes(wh) if t.take_id == "2_scott_0_9_9")
    poses = take_poses(wh, take)
    codes = np.array([r["code"] for r in _q(wh, "SELECT code FROM gesture_codes WHERE take_id = '2_scott_0_9_9' "
                                                 "ORDER BY code_index")])
    enc = load_encoder(wh, "gesture")
    decoded = decode_codes(enc.model, codes)
    assert decoded.shape == (8 * len(codes), 135)
    err = np.abs(decoded - poses[: len(decoded)]).mean()
    # Rotation-matrix entries lie in [-1, 1]; a 30-step model must already beat predicting the mean pose.
    baseline = np.abs(poses - poses.mean(0)).mean()
    assert err < 1.5 * baseline and err < 0.5


def test_phase_per_frame_and_continuous(encoded):
    _, wh, _, _ = encoded
    rows = _q(wh, "SELECT t.take_id, t.n_frames, count(*) AS n, max(p.frame) AS last FROM takes t JOIN phase p "
                  "USING (take_id) GROUP BY ALL")
    assert all(r["n"] == r["n_frames"] and r["last"] == r["n_frames"] - 1 for r in rows)
    from warehouse.catalog import connect

    con = connect(wh)
    ph = con.sql("SELECT phase, amplitude FROM phase WHERE take_id = '2_scott_0_9_9' ORDER BY frame").fetchnumpy()
    con.close()
    phase = np.stack(ph["phase"]).astype(np.float64)
    assert np.isfinite(phase).all()
    step = (np.diff(phase, axis=0) + 0.5) % 1.0 - 0.5
    # Windows centred on neighbouring frames overlap by 239 of 240 frames: phase moves little per frame.
    assert np.median(np.abs(step)) < 0.1


def test_audio_units_have_the_vqwav2vec_step_count(encoded):
    _, wh, _, _ = encoded
    rows = _q(wh, 'SELECT take_id, count(DISTINCT "window") AS w, count(*) AS n, max(step) AS s, '
                  "min(least(g0, g1)) AS lo, max(greatest(g0, g1)) AS hi FROM audio_units GROUP BY 1")
    dur = {r["take_id"]: r["duration_s"] for r in _q(wh, "SELECT take_id, duration_s FROM takes")}
    assert STEPS_PER_WINDOW == 398 == step_count(64000)
    for r in rows:
        assert r["w"] == int(np.ceil(dur[r["take_id"]] * 16000 / 64000))
        assert r["n"] == r["w"] * 398 and r["s"] == 397 and 0 <= r["lo"] and r["hi"] < 320


def test_text_context_per_code(encoded):
    _, wh, _, _ = encoded
    rows = _q(wh, "SELECT t.take_id, count(*) AS n, any_value(t.n_frames) AS f, min(len(embedding)) AS d "
                  "FROM takes t JOIN text_context x USING (take_id) GROUP BY 1")
    assert all(r["n"] == r["f"] // 8 and r["d"] == 384 for r in rows)
    assert _q(wh, "SELECT count(*) AS n FROM text_context WHERE text <> ''")[0]["n"] > 0


def _derived_rows(wh, take_id):
    """derived table -> (rows, take commits they were made from) of one take."""
    return {t: tuple(_q(wh, f"SELECT count(*) AS n, list(DISTINCT take_commit_id ORDER BY take_commit_id) AS c "
                            f"FROM {t} WHERE take_id = '{take_id}'")[0].values()) for t in DERIVED_TABLES}


@pytest.mark.slow
def test_encode_twice_does_nothing_and_follows_a_reingest(encoded, tmp_path):
    root, _, _, _ = encoded
    copy_lake(root / "wh", tmp_path / "wh")
    shutil.copytree(root / "src", tmp_path / "src")
    wh = Warehouse(tmp_path / "wh")
    snapshots = _q(wh, "SELECT snapshot_id, commit_message FROM ducklake_snapshots('lake') ORDER BY 1")
    again = run_encode(wh.root, workers=2, quiet=True)
    assert again.count("ok") == 0 and again.count("skipped") == 4 * len(TAKES)
    assert _q(wh, "SELECT snapshot_id, commit_message FROM ducklake_snapshots('lake') ORDER BY 1") == snapshots
    take = "10_kieks_0_9_9"
    old_commit = _q(wh, f"SELECT commit_id FROM takes WHERE take_id = '{take}'")[0]["commit_id"]
    old = _derived_rows(wh, take)
    assert all(n > 0 and c == [old_commit] for n, c in old.values()), old
    write_demo_corpus(tmp_path / "new", (DemoTake(take, 10, 12.0, 77),))
    for ext in ("bvh", "wav", "TextGrid"):
        shutil.copy(tmp_path / "new" / "10" / f"{take}.{ext}", tmp_path / "src" / "10")
    run_ingest(tmp_path / "src", wh.root, workers=2, quiet=True)
    new_commit = _q(wh, f"SELECT commit_id FROM takes WHERE take_id = '{take}'")[0]["commit_id"]
    assert new_commit != old_commit
    # The reingest removed the codes of the old sources in its own commit: none are left to go stale.
    assert all(n == 0 for n, _ in _derived_rows(wh, take).values()), _derived_rows(wh, take)
    reingested = _q(wh, f"SELECT max(snapshot_id) AS s FROM ducklake_snapshots('lake') "
                        f"WHERE commit_message = 'ingest {take} {new_commit}'")[0]["s"]
    third = run_encode(wh.root, workers=2, quiet=True)
    assert sorted({o.take_id for o in third.outcomes if o.status == "ok"}) == [take]
    assert third.count("ok") == 4
    new = _derived_rows(wh, take)
    assert all(n > 0 and c == [new_commit] for n, c in new.values()), new
    for table in DERIVED_TABLES:  # every stored code is of the commit its take holds now
        stale = _q(wh, f"SELECT count(*) AS n FROM {table} c JOIN takes t USING (take_id) "
                       "WHERE c.take_commit_id <> t.commit_id")
        assert stale == [{"n": 0}], table
    # and the old codes still read at the snapshot before the reingest
    assert _q(wh, f"SELECT count(*) AS n FROM gesture_codes AT (VERSION => {reingested - 1}) "
                  f"WHERE take_id = '{take}' AND take_commit_id = '{old_commit}'") == [{"n": old["gesture_codes"][0]}]


def test_code_statistics_in_sql(encoded):
    _, wh, ids, _ = encoded
    top = _q(wh, "SELECT * FROM top_codes(2, 5)")
    assert [r["rank"] for r in top] == list(range(1, len(top) + 1)) and 0 < len(top) <= 5
    assert all(a["n"] >= b["n"] for a, b in zip(top, top[1:]))
    total = _q(wh, "SELECT count(*) AS n FROM gesture_codes WHERE speaker_id = 2")[0]["n"]
    hist = _q(wh, f"SELECT sum(n) AS n, sum(frac) AS f FROM code_histogram WHERE speaker_id = 2 "
                  f"AND encoder_id = '{ids['gesture']}'")[0]
    assert hist["n"] == total and hist["f"] == pytest.approx(1.0)
    usage = _q(wh, "SELECT * FROM codebook_usage")[0]
    assert usage["used_codes"] + usage["dead_codes"] == usage["n_codes"]
    counts = np.array([r["n"] for r in _q(wh, f"SELECT count(*) AS n FROM gesture_codes "
                                              f"WHERE encoder_id = '{ids['gesture']}' GROUP BY code")], float)
    p = counts / counts.sum()
    assert usage["perplexity"] == pytest.approx(np.exp(-(p * np.log(p)).sum()), rel=1e-3)
    amp = _q(wh, "SELECT speaker_id, count(*) AS channels FROM phase_amplitude GROUP BY 1 ORDER BY 1")
    assert amp == [{"speaker_id": 2, "channels": 8}, {"speaker_id": 10, "channels": 8}]
    assert len(_q(wh, "SELECT * FROM audio_unit_histogram")) > 10


def test_stats_cli_prints_and_plots(encoded, tmp_path, capsys):
    from gesturedb.cli import main

    _, wh, ids, _ = encoded
    assert main(["stats", "codes", "--warehouse", str(wh.root), "--speaker", "2", "--top", "5",
                 "--plot", str(tmp_path / "codes.png")]) == 0
    out = capsys.readouterr().out
    assert ids["gesture"] in out and "percent" in out
    top_code = _q(wh, "SELECT code FROM top_codes(2, 1)")[0]["code"]
    assert main(["stats", "code", str(top_code), "--warehouse", str(wh.root), "--plot", str(tmp_path / "pose.png")]) == 0
    for png in ("codes.png", "pose.png"):
        data = (tmp_path / png).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000
    assert main(["stats", "usage", "--warehouse", str(wh.root)]) == 0


@pytest.mark.slow
def test_two_encoder_versions_live_side_by_side(encoded_copy):
    wh = encoded_copy
    ids = run_train(wh.root, kinds=["gesture"], profile="small", steps=3, seed=1, quiet=True)  # another version
    first = [e.encoder_id for e in list_encoders(wh) if e.kind == "gesture_vqvae"]
    assert len(first) == 2 and ids["gesture"] == first[-1]
    run_encode(wh.root, kinds=["gesture"], workers=2, quiet=True)
    per = _q(wh, "SELECT encoder_id, count(*) AS n FROM gesture_codes GROUP BY 1 ORDER BY 1")
    assert len(per) == 2 and per[0]["n"] == per[1]["n"]
