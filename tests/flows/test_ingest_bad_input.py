"""Bad input never stops the batch and never loses data: each bad take gets an ingest_errors row."""
from __future__ import annotations

import re
import shutil
from pathlib import Path

import pytest

from flows.ingest import run_ingest
from pipeline.demo.corpus import DemoTake, write_demo_corpus
from warehouse.catalog import query
from warehouse.store import Warehouse

# one corpus of a dozen takes ingested twice (and a 28 s MP3) for every test here: the slow tier
pytestmark = pytest.mark.slow

SHARED_MP3 = "fixtures/beat/quirks/2_scott_0_103_103_28s.wav"

GOOD = ("2_scott_0_9_9", "10_kieks_0_9_9")
# The BEAT-layout header is 431 lines (MOTION on 429), so data line k (0-based) is file line 432 + k.
BAD = {  # take -> (stage, file extension at fault, line or None, what is wrong: a regex of the whole message tail)
    "2_scott_0_2_2": ("bvh", ".bvh", 72,  # cut 2000 characters in, inside RightHandMiddle3's block
                      r"joint 'RightHandMiddle3' opened at line 70 is not closed "
                      r"\(file truncated inside the hierarchy\)"),
    "2_scott_0_3_3": ("bvh", ".bvh", 437, r"non-numeric value 'abc' in column 8"),
    "2_scott_0_4_4": ("bvh", ".bvh", 435, r"line has 224 values, expected 228"),
    "2_scott_0_5_5": ("bvh", ".bvh", 441, r"non-finite or out-of-range value in column 8"),
    "2_scott_0_6_6": ("audio", ".wav", None, r"missing WAV file for this take"),
    "2_scott_0_7_7": ("textgrid", ".TextGrid", None, r"missing TextGrid file for this take"),
    "2_scott_0_8_8": ("audio", ".wav", None, r"WAV data cannot be decoded \(libsndfile: .+\)"),
}


def _motion_lines(text: str) -> tuple[list[str], int]:
    lines = text.split("\n")
    first = next(i for i, l in enumerate(lines) if l.startswith("Frame Time")) + 1
    return lines, first


def _edit_bvh(path: Path, edit) -> None:
    lines, first = _motion_lines(path.read_text())
    path.write_text("\n".join(edit(lines, first)))


def _replace_value(lines, first, line_no, token):
    values = lines[first + line_no].split(" ")
    values[7] = token
    lines[first + line_no] = " ".join(values)
    return lines


@pytest.fixture(scope="module")
def corpus(tmp_path_factory, prefect_harness, shared_file):
    root = tmp_path_factory.mktemp("bad")
    src = root / "src"
    takes = [DemoTake(t, int(t.split("_")[0]), 4.0, i) for i, t in enumerate((*GOOD, *BAD, "2_scott_0_11_11",
                                                                             "2_scott_0_12_12", "2_scott_0_10_10"))]
    write_demo_corpus(src, tuple(takes))
    s2 = src / "2"
    # A committed take whose source later turns bad must keep its rows.
    first = run_ingest(src, root / "wh", workers=2, quiet=True)
    assert first.count("ok") == len(takes), first.line

    bvh = s2 / "2_scott_0_2_2.bvh"
    bvh.write_text(bvh.read_text()[:2000])  # cut inside the hierarchy
    _edit_bvh(s2 / "2_scott_0_3_3.bvh", lambda l, f: _replace_value(l, f, 5, "abc"))
    _edit_bvh(s2 / "2_scott_0_4_4.bvh", lambda l, f: l[:f + 3] + [" ".join(l[f + 3].split(" ")[:-4])] + l[f + 4:])
    _edit_bvh(s2 / "2_scott_0_5_5.bvh", lambda l, f: _replace_value(l, f, 9, "nan"))
    (s2 / "2_scott_0_6_6.wav").unlink()
    (s2 / "2_scott_0_7_7.TextGrid").unlink()
    wav = s2 / "2_scott_0_8_8.wav"
    wav.write_bytes(wav.read_bytes()[:12] + b"\x13\x37" * 500)  # RIFF/WAVE, then garbage chunks
    # Cut mid-way through the last data line: the complete lines are kept, the take lands with a warning.
    tail = s2 / "2_scott_0_11_11.bvh"
    tail.write_bytes(tail.read_bytes().rstrip(b"\n")[:-40])
    # Audio 3 s longer than the motion: committed, flagged.
    long = DemoTake("2_scott_0_12_12", 2, 7.0, 5)
    write_demo_corpus(root / "long", (long,))
    shutil.copy(root / "long" / "2" / "2_scott_0_12_12.wav", s2 / "2_scott_0_12_12.wav")
    # A committed take whose BVH turns bad.
    _edit_bvh(s2 / "2_scott_0_10_10.bvh", lambda l, f: _replace_value(l, f, 2, "inf"))
    (s2 / "notatake.bvh").write_text("HIERARCHY\n")
    mp3 = shared_file(SHARED_MP3, required=False)  # test_mp3_named_wav_is_decoded_as_mp3 skips (or fails) without it
    if mp3 is not None:
        write_demo_corpus(src, (DemoTake("2_scott_0_103_103", 2, 28.675, 7),))
        shutil.copy(mp3, s2 / "2_scott_0_103_103.wav")
    second = run_ingest(src, root / "wh", workers=2, quiet=True)
    return root, Warehouse(root / "wh"), second


def _errors(wh, severity="error"):
    return {r["take_id"]: r for r in query(wh, f"SELECT * FROM ingest_errors WHERE severity = '{severity}'").to_pylist()}


def test_bad_takes_fail_alone_with_a_clear_error_row(corpus):
    root, wh, summary = corpus
    status = {o.take_id: o.status for o in summary.outcomes}
    for take in BAD:
        assert status[take] == "failed", (take, status[take])
    assert status["notatake"] == "failed" and status["2_scott_0_10_10"] == "failed"
    errors = _errors(wh)
    commits = set(query(wh, "SELECT commit_message FROM ducklake_snapshots('lake') "
                            "WHERE commit_message LIKE 'ingest %'").column(0).to_pylist())
    for take, (stage, ext, line, what) in BAD.items():
        row = errors[take]
        assert row["stage"] == stage, row
        assert row["file"].endswith(f"/{take}{ext}"), row
        # The whole message: the file's path, the line where one applies, then what is wrong.
        where = re.escape(f"/{take}{ext}") + ("" if line is None else f":{line}")
        assert re.fullmatch(rf".+{where}: {what}", row["message"]), row["message"]
        # The failed attempt committed nothing: no snapshot ever held it, and no row of it is stored; the
        # take's first commit (from the first run, before its source turned bad) is still there.
        attempt = row["attempt_commit_id"]
        assert attempt and not any(f"{take} {attempt}" in m for m in commits), row
        of_attempt = " + ".join(f"(SELECT count(*) FROM {t} WHERE take_id = '{take}' AND commit_id = '{attempt}')"
                                for t in ("takes", "poses", "words", "splits", "audio"))
        assert _scalar(wh, f"SELECT {of_attempt}") == 0, take
        kept = query(wh, f"SELECT commit_id FROM takes WHERE take_id = '{take}'").column(0).to_pylist()
        # a snapshot names each take it holds with its commit id (one take, or a group: "ingest 3 takes: ...")
        assert len(kept) == 1 and any(f"{take} {kept[0]}" in m for m in commits), (take, kept)
    assert errors["notatake"]["stage"] == "name" and "BEAT name" in errors["notatake"]["message"]


def _scalar(wh, sql):
    return query(wh, sql).column(0)[0].as_py()


def test_good_takes_still_land_and_old_data_survives(corpus):
    _, wh, summary = corpus
    status = {o.take_id: o.status for o in summary.outcomes}
    assert all(status[t] == "skipped" for t in GOOD)
    # 2_scott_0_10_10 and the takes broken after the first run keep their first commit, whole.
    for take in ("2_scott_0_10_10", "2_scott_0_3_3", "2_scott_0_6_6"):
        n_frames = _scalar(wh, f"SELECT n_frames FROM takes WHERE take_id = '{take}'")
        assert _scalar(wh, f"SELECT count(*) FROM poses WHERE take_id = '{take}'") == n_frames


def test_incomplete_last_line_and_audio_mismatch_are_committed_with_warnings(corpus):
    _, wh, summary = corpus
    status = {o.take_id: o.status for o in summary.outcomes}
    assert status["2_scott_0_11_11"] == "ok" and status["2_scott_0_12_12"] == "ok"
    tail = query(wh, "SELECT source_frames, header_frames FROM takes WHERE take_id = '2_scott_0_11_11'").to_pylist()[0]
    assert tail["source_frames"] == tail["header_frames"] - 1
    mismatch = query(wh, "SELECT audio_mismatch, audio_motion_diff_s FROM takes WHERE take_id = '2_scott_0_12_12'")
    assert mismatch.to_pylist() == [{"audio_mismatch": True, "audio_motion_diff_s": pytest.approx(3.0, abs=0.02)}]
    warnings = query(wh, "SELECT take_id, stage FROM ingest_errors WHERE severity = 'warning'").to_pylist()
    assert {"take_id": "2_scott_0_11_11", "stage": "bvh"} in warnings
    assert {"take_id": "2_scott_0_12_12", "stage": "audio"} in warnings


def test_mp3_named_wav_is_decoded_as_mp3(corpus, shared_file):
    shared_file(SHARED_MP3)
    _, wh, summary = corpus
    assert {o.take_id: o.status for o in summary.outcomes}["2_scott_0_103_103"] == "ok"
    row = query(wh, "SELECT * FROM audio WHERE take_id = '2_scott_0_103_103'").to_pylist()[0]
    assert (row["source_format"], row["source_sample_rate"], row["source_channels"]) == ("MP3", 44100, 2)
    assert row["sample_rate"] == 16000 and abs(row["duration_s"] - 28.68) < 0.05
    assert not _scalar(wh, "SELECT audio_mismatch FROM takes WHERE take_id = '2_scott_0_103_103'")


def test_unchanged_failures_are_not_retried_unless_asked(corpus):
    root, wh, _ = corpus
    n_errors = _scalar(wh, "SELECT count(*) FROM ingest_errors")
    third = run_ingest(root / "src", root / "wh", workers=2, quiet=True)
    assert third.count("failed") == 0 and third.count("ok") == 0
    assert _scalar(wh, "SELECT count(*) FROM ingest_errors") == n_errors
    retried = run_ingest(root / "src", root / "wh", workers=2, quiet=True, retry_failed=True)
    assert retried.count("failed") == len(BAD) + 2
    assert _scalar(wh, "SELECT count(*) FROM ingest_errors") == n_errors + len(BAD) + 2
    assert _scalar(wh, "SELECT count(DISTINCT take_id) FROM open_errors") == len(BAD) + 2
