"""Ingest at the speed of the work: takes committed a group per transaction, unchanged files never re-read."""
from __future__ import annotations

import os
import time

import pytest

from pipeline.datasets.beat.layout import discover_takes
from pipeline.datasets.options import IngestOptions
from pipeline.demo.corpus import DemoTake, write_demo_corpus

TAKES = (DemoTake("2_scott_0_9_9", 2, 3.0, 1), DemoTake("2_scott_0_10_10", 2, 2.5, 2),
         DemoTake("10_kieks_0_9_9", 10, 2.0, 3))


def _ingest_snapshots(wh) -> list[str]:
    rows = wh.connection().execute("SELECT commit_message FROM ducklake_snapshots('lake') "
                                   "WHERE commit_message LIKE 'ingest %' ORDER BY snapshot_id").fetchall()
    return [r[0] for r in rows]


def _prepared(root):
    from flows.ingest import PreparedTake, ingest_take
    from warehouse.store import Warehouse

    out = [ingest_take(s, Warehouse(root / "wh"), IngestOptions(), {}, {}, "beat") for s in discover_takes(root / "src")]
    assert all(isinstance(p, PreparedTake) for p in out)
    return out


@pytest.mark.slow
def test_a_group_of_takes_is_one_snapshot_holding_every_take(tmp_path):
    from flows.ingest import GroupCommit
    from warehouse.store import Warehouse

    write_demo_corpus(tmp_path / "src", TAKES)
    wh = Warehouse(tmp_path / "wh")
    group = GroupCommit(wh, quiet=True, total=3, max_takes=3, target=3)
    prepared = _prepared(tmp_path)
    assert group.add(prepared[0]) == [] and group.add(prepared[1]) == []
    assert not wh.exists()  # nothing committed while the group fills
    assert sorted(o.take_id for o in group.add(prepared[2])) == sorted(t.take_id for t in TAKES)
    commits = {p.rows.take_id: p.rows.commit_id for p in prepared}
    assert _ingest_snapshots(wh) == ["ingest 3 takes: " + ", ".join(f"{t} {commits[t]}" for t in sorted(commits))]
    con = wh.connection()
    frames = dict(con.execute("SELECT take_id, n_frames FROM takes").fetchall())
    assert dict(con.execute("SELECT take_id, count(*) FROM poses GROUP BY 1").fetchall()) == frames
    assert dict(con.execute("SELECT take_id, max(frame) + 1 FROM poses GROUP BY 1").fetchall()) == frames
    # the skeletons the takes share are stored once each, from the smallest take id using them
    skeletons = con.execute("SELECT skeleton_id, min(source_take_id), count(DISTINCT source_take_id) "
                            "FROM skeletons GROUP BY 1").fetchall()
    users = con.execute("SELECT skeleton_id, min(take_id) FROM takes GROUP BY 1").fetchall()
    assert sorted((s, t) for s, t, _ in skeletons) == sorted(users) and all(n == 1 for _, _, n in skeletons)

    # the same takes again: each replaces its own rows, nothing doubles
    again = _prepared(tmp_path)
    group = GroupCommit(wh, quiet=True, total=3, max_takes=8, target=8)
    for p in again:
        assert group.add(p) == []
    assert len(group.flush()) == 3
    assert dict(con.execute("SELECT take_id, count(*) FROM poses GROUP BY 1").fetchall()) == frames
    assert con.execute("SELECT count(*) FROM takes").fetchone()[0] == 3


@pytest.mark.slow
def test_a_take_whose_rows_cannot_commit_fails_alone(tmp_path):
    from flows.ingest import GroupCommit
    from warehouse.store import Warehouse

    write_demo_corpus(tmp_path / "src", TAKES)
    wh = Warehouse(tmp_path / "wh")
    prepared = _prepared(tmp_path)
    bad = prepared[1]
    bad.rows.tables["words"] = bad.rows.tables["words"].drop_columns(["end_s"])  # not the schema: refused
    group = GroupCommit(wh, quiet=True, total=3, max_takes=3, target=3)
    for p in prepared:
        outcomes = group.add(p)
    status = {o.take_id: o.status for o in outcomes}
    assert status == {prepared[0].rows.take_id: "ok", bad.rows.take_id: "failed", prepared[2].rows.take_id: "ok"}
    con = wh.connection()
    assert sorted(r[0] for r in con.execute("SELECT take_id FROM takes").fetchall()) == \
        sorted([prepared[0].rows.take_id, prepared[2].rows.take_id])
    errors = con.execute("SELECT take_id, message FROM ingest_errors WHERE severity = 'error'").fetchall()
    assert [e[0] for e in errors] == [bad.rows.take_id] and "words" in errors[0][1]


@pytest.mark.slow
def test_a_rerun_trusts_unchanged_stat_and_rereads_a_touched_file(tmp_path, prefect_harness):
    from flows.ingest import run_ingest

    write_demo_corpus(tmp_path / "src", TAKES)
    old = time.time() - 3600  # well past the racy window: the first ingest records reusable stats
    files = sorted(p for p in (tmp_path / "src").rglob("*") if p.is_file())
    for p in files:
        os.utime(p, (old, old))
    assert run_ingest(tmp_path / "src", tmp_path / "wh", workers=2, quiet=True).count("ok") == 3

    # Same size, same mtime, other bytes: a stat match is trusted, so the file is not read (as git's index).
    wav = tmp_path / "src" / "2" / "2_scott_0_9_9.wav"
    st = os.stat(wav)
    data = bytearray(wav.read_bytes())
    data[-2:] = bytes([data[-2] ^ 0xFF, data[-1] ^ 0xFF])
    wav.write_bytes(bytes(data))
    os.utime(wav, ns=(st.st_atime_ns, st.st_mtime_ns))
    again = run_ingest(tmp_path / "src", tmp_path / "wh", workers=2, quiet=True)
    assert again.count("skipped") == 3, again.line

    # A new mtime: hashed, found changed, ingested again.
    os.utime(wav, (old + 60, old + 60))
    touched = run_ingest(tmp_path / "src", tmp_path / "wh", workers=2, quiet=True)
    assert [o.take_id for o in touched.outcomes if o.status == "ok"] == ["2_scott_0_9_9"], touched.line
    # a touch that changed nothing is hashed (new stat) and skipped (same hash)
    os.utime(wav, (old + 120, old + 120))
    assert run_ingest(tmp_path / "src", tmp_path / "wh", workers=2, quiet=True).count("skipped") == 3


@pytest.mark.parametrize("racy", [True, False])
def test_stat_records_hold_a_hash_only_for_files_older_than_the_racy_window(tmp_path, racy):
    from pipeline.formats.fingerprints import RACY_SECONDS, sha256_file, source_hashes

    write_demo_corpus(tmp_path / "src", TAKES[:1])
    source = discover_takes(tmp_path / "src")[0]
    now = time.time() + (0 if racy else RACY_SECONDS + 10)
    hashes, record = source_hashes(source, None, now=now)
    import json

    rec = json.loads(record)
    for role, path in source.files.items():
        if path is None:
            assert hashes[role] is None and role not in rec
            continue
        assert hashes[role] == sha256_file(path)
        assert rec[role][:2] == [os.path.abspath(path), path.stat().st_size]
        assert rec[role][3] == (None if racy else hashes[role])


@pytest.mark.slow
def test_groups_start_at_one_take_and_double(tmp_path):
    from flows.ingest import GroupCommit
    from warehouse.store import Warehouse

    takes = tuple(DemoTake(f"2_scott_0_{i}_{i}", 2, 3.0, i) for i in range(20, 25))
    write_demo_corpus(tmp_path / "src", takes)
    group = GroupCommit(Warehouse(tmp_path / "wh"), quiet=True, total=5, max_takes=2)
    sizes = [len(group.add(p)) for p in _prepared(tmp_path)]
    assert sizes == [1, 0, 2, 0, 2]  # a group of 1, then 2, and no more than max_takes
