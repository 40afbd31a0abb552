"""End to end: demo-format corpus -> Prefect ingest flow -> DuckLake warehouse -> DuckDB queries."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from flows.ingest import run_ingest
from pipeline.demo.corpus import DemoTake, write_demo_corpus
from pipeline.demo.take import synthesize_take
from pipeline.motion.upper_body import UPPER_BODY_JOINTS
from tests.peers import bvh_package_parse
from warehouse.catalog import connect, query
from warehouse.store import PER_TAKE_TABLES, Warehouse

TAKES = (DemoTake("2_scott_0_1_1", 2, 6.0, 1), DemoTake("2_scott_0_9_9", 2, 5.0, 2),
         DemoTake("10_kieks_0_9_9", 10, 5.5, 3, annotated=False), DemoTake("10_kieks_0_65_65", 10, 40.0, 4))


def _scalar(wh, sql):
    return query(wh, sql).column(0)[0].as_py()


@pytest.fixture(scope="module")
def ingested(tmp_path_factory, prefect_harness):
    root = tmp_path_factory.mktemp("e2e")
    write_demo_corpus(root / "src", TAKES)
    summary = run_ingest(root / "src", root / "wh", workers=2, quiet=True)
    return root, Warehouse(root / "wh"), summary


def test_every_take_lands(ingested):
    _, wh, summary = ingested
    assert (summary.count("ok"), summary.count("failed")) == (4, 0), summary.line
    assert _scalar(wh, "SELECT count(*) FROM takes") == 4
    assert query(wh, "SELECT DISTINCT speaker_id FROM takes ORDER BY 1").column(0).to_pylist() == [2, 10]


def test_poses_are_60fps_decimations_of_the_bvh(ingested):
    root, wh, _ = ingested
    con = connect(wh)
    rows = con.sql("SELECT take_id, source_fps, source_frames, fps, n_frames, duration_s FROM takes").fetchall()
    for take_id, source_fps, source_frames, fps, n_frames, duration_s in rows:
        assert (source_fps, fps) == (120, 60)
        assert n_frames == (source_frames - 1) // 2 + 1
        assert duration_s == pytest.approx(n_frames / 60)
        frames = con.sql(f"SELECT count(*), min(frame), max(frame) FROM poses WHERE take_id = '{take_id}'").fetchall()
        assert frames == [(n_frames, 0, n_frames - 1)]
    # Joint order and values: the stored matrices are the BVH's 15 upper-body joints, in order, at frames
    # 0, 2, 4..., each the intrinsic Euler rotation in its channel order ("physical"). Expected values from
    # the `bvh` package's parse and scipy's rotations, not from our reader or rotation code.
    peer = bvh_package_parse((root / "src" / "2" / "2_scott_0_1_1.bvh").read_text())
    motion = peer["motion"][::2]
    stored = con.sql("SELECT rotmat FROM poses WHERE take_id = '2_scott_0_1_1' ORDER BY frame").fetchnumpy()["rotmat"]
    stored = np.stack(stored).astype(np.float64)
    assert stored.shape == (len(motion), 135)
    for k, joint in enumerate(UPPER_BODY_JOINTS):
        j = peer["names"].index(joint)
        start = sum(len(c) for c in peer["channels"][:j])
        rot = [(start + i, c[0]) for i, c in enumerate(peer["channels"][j]) if c.lower().endswith("rotation")]
        angles = motion[:, [col for col, _ in rot]]
        expected = Rotation.from_euler("".join(axis for _, axis in rot), angles, degrees=True).as_matrix()
        np.testing.assert_allclose(stored[:, 9 * k: 9 * k + 9], expected.reshape(-1, 9), atol=1e-5, err_msg=joint)
    assert np.abs(np.diff(stored, axis=0)).max() > 0.01  # the take moves: not a rest pose compared with itself
    con.close()


def test_rotation_matrices_are_orthonormal(ingested):
    _, wh, _ = ingested
    con = connect(wh)
    rot = np.stack(con.sql("SELECT rotmat FROM poses").fetchnumpy()["rotmat"]).reshape(-1, 3, 3).astype(np.float64)
    con.close()
    np.testing.assert_allclose(rot @ rot.transpose(0, 2, 1), np.broadcast_to(np.eye(3), rot.shape), atol=1e-5)
    np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-5)


def test_words_lie_inside_their_take(ingested):
    _, wh, _ = ingested
    assert _scalar(wh, "SELECT count(*) FROM words") > 20
    outside = _scalar(wh, """SELECT count(*) FROM words w JOIN takes t USING (take_id)
                             WHERE w.start_s < 0 OR w.end_s > t.duration_s + 1e-6 OR w.end_s <= w.start_s""")
    assert outside == 0
    assert _scalar(wh, "SELECT count(*) FROM words WHERE trim(word) = ''") == 0


def test_audio_rows_point_at_the_sources(ingested):
    _, wh, _ = ingested
    rows = query(wh, "SELECT a.sample_rate, a.n_samples, a.source_format, t.duration_s, a.source_path "
                     "FROM audio a JOIN takes t USING (take_id)").to_pylist()
    assert len(rows) == 4
    for r in rows:
        assert r["sample_rate"] == 16000 and r["source_format"] == "WAV"
        assert abs(r["n_samples"] / 16000 - r["duration_s"]) < 0.05
        assert Path(r["source_path"]).is_file()


def test_splits_are_time_ranges(ingested):
    _, wh, _ = ingested
    splits = query(wh, "SELECT take_id, split, start_s, end_s FROM splits ORDER BY take_id, start_s").to_pylist()
    by_take = {}
    for r in splits:
        by_take.setdefault(r["take_id"], []).append((r["split"], r["start_s"], round(r["end_s"], 3)))
    dur = {r["take_id"]: round(r["duration_s"], 3) for r in query(wh, "SELECT take_id, duration_s FROM takes").to_pylist()}
    assert by_take["2_scott_0_1_1"] == [("test", 0.0, dur["2_scott_0_1_1"])]
    assert by_take["2_scott_0_9_9"] == [("train", 0.0, dur["2_scott_0_9_9"])]
    assert by_take["10_kieks_0_65_65"] == [("test", 0.0, 30.0), ("val", 30.0, dur["10_kieks_0_65_65"])]
    minutes = query(wh, "SELECT split, sum(minutes) AS m FROM split_minutes GROUP BY split").to_pylist()
    assert sum(r["m"] for r in minutes) == pytest.approx(sum(dur.values()) / 60, abs=0.01)


def test_skeletons_and_annotations(ingested):
    _, wh, _ = ingested
    assert query(wh, "SELECT speaker_id, count(*) AS n FROM skeletons GROUP BY 1 ORDER BY 1").to_pylist() == [
        {"speaker_id": 2, "n": 75}, {"speaker_id": 10, "n": 75}]
    assert _scalar(wh, "SELECT sum(len(channels)) FROM skeletons WHERE speaker_id = 2") == 228
    assert _scalar(wh, "SELECT count(*) FROM skeletons WHERE end_site_offset IS NOT NULL AND speaker_id = 2") == 13
    assert _scalar(wh, "SELECT count(*) FROM skeletons WHERE len(reference_values) <> len(channels)") == 0
    kinds = query(wh, "SELECT DISTINCT take_id, kind FROM annotations ORDER BY 1, 2").to_pylist()
    assert {r["take_id"] for r in kinds} == {"2_scott_0_1_1", "2_scott_0_9_9", "10_kieks_0_65_65"}
    assert {r["kind"] for r in kinds} == {"semantic", "emotion"}


def _rows_by_take(wh, tables, snapshot=None) -> dict[str, dict[str, list[dict]]]:
    """table -> take_id -> that take's rows (every column, timestamps too), at the newest or a given snapshot."""
    at = "" if snapshot is None else f" AT (VERSION => {snapshot})"
    out = {}
    for table in tables:
        rows = query(wh, f'SELECT * FROM "{table}"{at} ORDER BY ALL').to_pylist()
        key = "source_take_id" if table == "skeletons" else "take_id"
        out[table] = {}
        for r in rows:
            out[table].setdefault(r[key], []).append(r)
    return out


def _snapshot_messages(wh) -> dict[int, str | None]:
    rows = query(wh, "SELECT snapshot_id, commit_message FROM ducklake_snapshots('lake') ORDER BY 1").to_pylist()
    return {r["snapshot_id"]: r["commit_message"] for r in rows}


@pytest.mark.slow
def test_rerun_does_nothing_and_a_changed_source_replaces_its_take(ingested, tmp_path):
    root, _, _ = ingested
    src, whdir = tmp_path / "src", tmp_path / "wh"
    shutil.copytree(root / "src", src)
    shutil.copytree(root / "wh", whdir)
    wh = Warehouse(whdir)
    tables = (*PER_TAKE_TABLES, "skeletons", "ingest_errors")
    before = _rows_by_take(wh, tables)
    snapshots = _snapshot_messages(wh)
    last = max(snapshots)
    again = run_ingest(src, whdir, workers=2, quiet=True)
    assert again.count("skipped") == 4 and again.count("ok") == 0
    assert _snapshot_messages(wh) == snapshots  # nothing was committed: no snapshot at all
    assert _rows_by_take(wh, tables) == before  # and no row changed, not even a timestamp

    # New words and audio for one take (another seed): only that take is redone.
    changed = "2_scott_0_9_9"
    write_demo_corpus(tmp_path / "new", (DemoTake(changed, 2, 5.0, 99),))
    for ext in ("wav", "TextGrid"):
        shutil.copy(tmp_path / "new" / "2" / f"{changed}.{ext}", src / "2" / f"{changed}.{ext}")
    third = run_ingest(src, whdir, workers=2, quiet=True)
    assert [o.take_id for o in third.outcomes if o.status == "ok"] == [changed]
    assert _scalar(wh, "SELECT count(*) FROM takes") == 4
    old_commit = before["takes"][changed][0]["commit_id"]
    new_commit = _scalar(wh, f"SELECT commit_id FROM takes WHERE take_id = '{changed}'")
    assert new_commit != old_commit
    after = _rows_by_take(wh, tables)
    for table in PER_TAKE_TABLES:
        # The other takes' rows are exactly as they were; the changed take's rows are all of its new commit.
        assert {t: r for t, r in after[table].items() if t != changed} == \
               {t: r for t, r in before[table].items() if t != changed}, table
        assert {r["commit_id"] for r in after[table].get(changed, [])} <= {new_commit}, table
    assert len(after["poses"][changed]) == len(before["poses"][changed])  # same BVH, same frames
    assert after["skeletons"] == before["skeletons"]  # the skeleton is content-addressed: stored once
    assert {t: r for t, r in after["ingest_errors"].items() if t != changed} == \
           {t: r for t, r in before["ingest_errors"].items() if t != changed}
    # The run made snapshots of this take alone: its commit, any warnings it recorded, the compaction of
    # what it wrote; then its `runs` row, which names those snapshots and the run's parameters.
    made = {i: m for i, m in _snapshot_messages(wh).items() if i > last}
    *work, run_row = sorted(made)
    assert f"ingest {changed} {new_commit}" in made.values(), made
    assert all(changed in made[i] or made[i] == "compact" for i in work), made
    run = query(wh, "SELECT * FROM runs ORDER BY finished_at DESC LIMIT 1").to_pylist()[0]
    assert made[run_row] == f"runs {run['run_id']}" and run["flow"] == "ingest"
    assert (run["first_snapshot"], run["last_snapshot"], run["snapshots"]) == (work[0], work[-1], len(work))
    assert json.loads(run["parameters_json"])["source"] == str(src) and run["runner"] == "threads:2"
    by_run = query(wh, "SELECT snapshot_id FROM ducklake_snapshots('lake') "
                       f"WHERE commit_extra_info->>'run_id' = '{run['run_id']}' ORDER BY 1").column(0).to_pylist()
    assert by_run == [*work, run_row]
    # The words now stored are the ones the generator spoke with seed 99 (read from the generator, not the TextGrid).
    new_words = query(wh, f"SELECT word FROM words WHERE take_id = '{changed}' ORDER BY word_index").column(0)
    spoken = list(synthesize_take(DemoTake(changed, 2, 5.0, 99)).words.labels)
    old_spoken = list(synthesize_take(TAKES[1]).words.labels)
    assert new_words.to_pylist() == spoken and spoken != old_spoken
    # The warehouse as it was before the change still reads, whole, at the earlier snapshot.
    assert _rows_by_take(wh, tables, snapshot=last) == before
    old_words = query(wh, f"SELECT word FROM words AT (VERSION => {last}) WHERE take_id = '{changed}' "
                          "ORDER BY word_index").column(0).to_pylist()
    assert old_words == old_spoken


@pytest.mark.slow
def test_real_beat_audio_and_textgrids_with_the_beat_layout_bvh(shared_file, tmp_path, prefect_harness):
    src = tmp_path / "src" / "2"
    src.mkdir(parents=True)
    bvh = shared_file("fixtures/beat/synthetic/beat_skeleton_spk2_synthetic_120fps.bvh")
    for take, wav in (("2_scott_0_2_2", "2_scott_0_2_2.wav"), ("2_scott_0_1_1", "2_scott_0_1_1.wav"),
                      ("2_scott_0_3_3", "diffsheg_24bit/2_scott_0_3_3.wav")):
        (src / f"{take}.bvh").symlink_to(bvh)
        (src / f"{take}.wav").symlink_to(shared_file(f"fixtures/beat/{wav}"))
        (src / f"{take}.TextGrid").symlink_to(shared_file(f"fixtures/beat/{take}.TextGrid"))
    # overlap pad: the 2 s of motion are held to the minute of speech, so every word of the TextGrid stays
    summary = run_ingest(tmp_path / "src", tmp_path / "wh", workers=2, quiet=True, overlap="pad")
    assert summary.count("ok") == 3, summary.line
    wh = Warehouse(tmp_path / "wh")
    rows = {r["take_id"]: r for r in query(wh, "SELECT * FROM takes JOIN audio USING (take_id)").to_pylist()}
    assert rows["2_scott_0_2_2"]["source_subtype"] == "PCM_16" and rows["2_scott_0_2_2"]["n_samples"] == 992000
    assert rows["2_scott_0_1_1"]["source_subtype"] == "FLOAT" and rows["2_scott_0_1_1"]["n_samples"] == 1025558
    assert rows["2_scott_0_3_3"]["source_subtype"] == "PCM_24" and rows["2_scott_0_3_3"]["n_samples"] == 1088000
    audio_frames = {"2_scott_0_2_2": 992000 * 60 // 16000, "2_scott_0_1_1": 1025558 * 60 // 16000,
                    "2_scott_0_3_3": 1088000 * 60 // 16000}
    for take_id, r in rows.items():  # 2 s of synthetic motion against a minute of real speech
        assert (r["source_frames"], r["n_frames"], r["audio_mismatch"]) == (240, audio_frames[take_id], True)
        assert (r["overlap"], r["motion_s"]) == ("pad", pytest.approx(2.0, abs=1e-4))
    words = {r["take_id"]: r["n"] for r in query(wh, "SELECT take_id, count(*) AS n FROM words GROUP BY 1").to_pylist()}
    assert words == {"2_scott_0_1_1": 220 - 21, "2_scott_0_2_2": 223 - 22, "2_scott_0_3_3": 213 - 26}
    stages = {(r["take_id"], r["stage"]) for r in
              query(wh, "SELECT take_id, stage FROM ingest_errors WHERE severity = 'warning'").to_pylist()}
    assert ("2_scott_0_2_2", "audio") in stages and ("2_scott_0_2_2", "textgrid") in stages
