"""Every command that writes files writes them whole or not at all (issue 19).

`export` (npz, h5, beat2), `preview` and `generate` check what they can before the first byte, write into a
temporary beside --out and rename it into place at the end. A refusal or a failure half-way (an injected error or
KeyboardInterrupt in the writer, as Ctrl-C would raise it) leaves --out exactly as it was and nothing else in its
folder. The refusal and the retry that follows run as real `gesturedb` processes, as a user runs them; the failures
half-way are injected in-process with monkeypatch.
"""
from __future__ import annotations

import csv
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gesturedb.cli import main
from tests.conftest import ENCODED_TAKES
from tests.encoded_warehouse import copy_lake
from tests.preview.test_preview import chain_bvh, sine_wav

REPO = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "PREFECT_SERVER_ANALYTICS_ENABLED": "false", "DO_NOT_TRACK": "1",
       "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))}


def gesturedb(*argv: str) -> subprocess.CompletedProcess:
    """The real command in a fresh process."""
    return subprocess.run([sys.executable, "-m", "gesturedb.cli", *argv], capture_output=True, text=True,
                          check=False, timeout=120, env=ENV, cwd=REPO)


def listing(folder: Path) -> dict[str, bytes | dict]:
    """Every name under `folder` (hidden ones too, so temporaries show) with each file's bytes."""
    return {p.name: listing(p) if p.is_dir() else p.read_bytes() for p in sorted(folder.iterdir())}


def fail_on_call(monkeypatch, owner, name: str, n: int, exc: BaseException) -> list:
    """Make owner.name raise `exc` on its n-th call (the calls before run the real one); returns the call log."""
    real = getattr(owner, name)
    calls = []

    def wrapper(*args, **kwargs):
        calls.append(args)
        if len(calls) == n:
            raise exc
        return real(*args, **kwargs)

    monkeypatch.setattr(owner, name, wrapper)
    return calls


def _manifest(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def trained_not_encoded(encoded_warehouse):
    """The encoded warehouse and its last snapshot of the train flow: every encoder there, no take encoded."""
    from warehouse.lake import snapshots

    _, wh, ids, _ = encoded_warehouse
    rows = snapshots(wh.connection()).to_pylist()
    return wh, ids, max(r["snapshot_id"] for r in rows if r["flow"] == "train")


# ------------------------------------------------------------------------------------------------ export

@pytest.mark.slow
def test_an_export_refused_for_missing_codes_leaves_no_folder_and_the_retry_needs_no_force(trained_not_encoded,
                                                                                            tmp_path):
    wh, ids, snapshot = trained_not_encoded
    out = tmp_path / "exp_npz"
    args = ("export", "--warehouse", str(wh.root), "--format", "npz", "--snapshot", str(snapshot), "--out", str(out))
    proc = gesturedb(*args)
    assert proc.returncode == 2, proc.stderr
    # 10_kieks_0_9_9 is the first take by id: 12 s at 60 fps is 720 frames, 90 codes of 8 frames
    assert proc.stderr.strip() == (
        f"gesturedb export: take 10_kieks_0_9_9 (and 3 more takes): encoder {ids['gesture']} (gesture_codes) "
        "has 0 of its 90 codes: run `gesturedb encode`, or export with --no-encoded")
    assert listing(tmp_path) == {}  # no --out folder, no temporary beside it

    proc = gesturedb(*args, "--no-encoded")
    assert proc.returncode == 0, proc.stderr
    rows = _manifest(out / "manifest.csv")
    assert sorted(r["take_id"] for r in rows) == sorted(t.take_id for t in ENCODED_TAKES)
    assert sorted(listing(out)) == sorted([r["file"] for r in rows] + ["manifest.csv"])
    for r in rows:
        with np.load(out / r["file"], allow_pickle=False) as z:
            assert len(z["poses"]) == int(r["n_frames"]) and "codes" not in z.files
    assert sorted(listing(tmp_path)) == ["exp_npz"]


def test_a_refused_export_with_force_leaves_the_old_folder_and_a_whole_one_replaces_it(trained_not_encoded,
                                                                                       tmp_path, capsys):
    wh, _, snapshot = trained_not_encoded
    out = tmp_path / "old"
    (out / "sub").mkdir(parents=True)
    (out / "a.txt").write_text("earlier export\n")
    (out / "sub" / "b.npz").write_bytes(b"\x00\x01")
    before = listing(tmp_path)
    args = ["export", "--warehouse", str(wh.root), "--format", "npz", "--snapshot", str(snapshot), "--out", str(out),
            "--force"]
    assert main(args) == 2
    assert "has 0 of its 90 codes" in capsys.readouterr().err
    assert listing(tmp_path) == before
    assert main(args + ["--no-encoded"]) == 0  # --force replaces the folder: the old files are gone
    files = [r["file"] for r in _manifest(out / "manifest.csv")]
    assert sorted(listing(out)) == sorted(files + ["manifest.csv"]) and len(files) == len(ENCODED_TAKES)
    assert sorted(listing(tmp_path)) == ["old"]


def test_an_npz_export_interrupted_after_one_file_leaves_nothing(encoded_warehouse, tmp_path, monkeypatch):
    from pipeline.formats.exports import NpzWriter

    _, wh, _, _ = encoded_warehouse
    out = tmp_path / "deep" / "exp"  # missing parents are made, and removed again
    calls = fail_on_call(monkeypatch, NpzWriter, "add", 2, KeyboardInterrupt())
    with pytest.raises(KeyboardInterrupt):
        main(["export", "--warehouse", str(wh.root), "--format", "npz", "--no-encoded", "--out", str(out)])
    assert len(calls) == 2  # one file was written (into the temporary) before the interrupt
    assert listing(tmp_path) == {}


def test_an_h5_export_failing_half_way_with_force_leaves_the_old_file_and_manifest(encoded_warehouse, tmp_path,
                                                                                   monkeypatch, capsys):
    from pipeline.formats.exports import H5Writer

    _, wh, _, _ = encoded_warehouse
    out = tmp_path / "train.h5"
    out.write_bytes(b"an earlier HDF5 file")
    (tmp_path / "train.h5.manifest.csv").write_text("file\nearlier\n")
    before = listing(tmp_path)
    calls = fail_on_call(monkeypatch, H5Writer, "add", 2, OSError(28, "No space left on device"))
    args = ["export", "--warehouse", str(wh.root), "--format", "h5", "--out", str(out), "--force"]
    with pytest.raises(OSError, match="No space left"):
        main(args)
    assert len(calls) == 2 and listing(tmp_path) == before
    monkeypatch.undo()
    assert main(args + ["--split", "test"]) == 0  # and a whole export replaces both
    assert [r["take_id"] for r in _manifest(tmp_path / "train.h5.manifest.csv")] == ["2_scott_0_1_1"]
    assert sorted(listing(tmp_path)) == ["train.h5", "train.h5.manifest.csv"]
    capsys.readouterr()


@pytest.fixture(scope="module")
def beat2_lake(beat2_warehouse):
    """The session's BEAT2 warehouse (two takes), read only."""
    return beat2_warehouse[1].root


@pytest.mark.slow
def test_a_beat2_export_failing_after_one_take_leaves_the_old_folder(beat2_lake, tmp_path, monkeypatch):
    from pipeline.formats.exports import Beat2Writer

    out = tmp_path / "beat2"
    (out / "wave16k").mkdir(parents=True)
    (out / "wave16k" / "old.wav").write_bytes(b"RIFF")
    before = listing(tmp_path)
    calls = fail_on_call(monkeypatch, Beat2Writer, "add", 2, KeyboardInterrupt())
    args = ["export", "--warehouse", str(beat2_lake), "--format", "beat2", "--out", str(out), "--force"]
    with pytest.raises(KeyboardInterrupt):
        main(args)
    assert len(calls) == 2 and listing(tmp_path) == before
    monkeypatch.undo()
    assert main(args) == 0
    assert sorted(listing(out)) == ["smplxflame_30", "textgrid", "train_test_split.csv", "wave16k"]
    assert sorted(listing(out / "wave16k")) == ["2_scott_0_1_1.wav", "2_scott_0_2_2.wav"]  # old.wav is gone


@pytest.mark.slow
def test_export_refuses_an_out_that_holds_the_warehouse(beat2_lake, tmp_path, capsys):
    lake = tmp_path / "in" / "wh"  # a copy: --force on a folder that holds the lake must delete nothing
    shutil.copytree(beat2_lake, lake)
    before = sorted(listing(lake))
    assert main(["export", "--warehouse", str(lake), "--format", "beat2", "--out", str(lake.parent), "--force"]) == 2
    assert "holds the warehouse" in capsys.readouterr().err
    assert sorted(listing(lake)) == before


# ------------------------------------------------------------------------------------------------ preview

def test_a_preview_interrupted_mid_encoding_leaves_the_old_mp4_or_none(tmp_path, monkeypatch):
    from pipeline.preview import clip

    bvh, wav = chain_bvh(tmp_path / "chain.bvh"), sine_wav(tmp_path / "talk.wav", 2.0)
    old, new = tmp_path / "old.mp4", tmp_path / "new.mp4"
    old.write_bytes(b"an earlier video")
    before = listing(tmp_path)
    monkeypatch.setattr(clip, "CHUNK_BYTES", 96 * 96 * 3 * 10)  # 96 px frames, 10 per chunk: 6 chunks of 60
    for out in (old, new):
        seen = []

        def render(*args, out=out, real=clip.render_frames, seen=seen):
            seen.append(out.read_bytes() if out.exists() else None)  # what --out holds while frames are sent
            if len(seen) == 3:
                raise KeyboardInterrupt
            return real(*args)

        monkeypatch.setattr(clip, "render_frames", render)
        with pytest.raises(KeyboardInterrupt):
            main(["preview", str(bvh), "--audio", str(wav), "--out", str(out), "--size", "96"])
        assert seen == [before.get(out.name)] * 3  # two chunks went to ffmpeg; --out was never touched
        assert listing(tmp_path) == before  # no MP4, no temporary MP4 or folder


# ------------------------------------------------------------------------------------------------ generate

@pytest.fixture(scope="module")
def searchable(encoded_warehouse, tmp_path_factory):
    """A copy of the encoded warehouse (generate records its runs), and a 9 s query of speaker 2."""
    root = encoded_warehouse[0]
    dest = tmp_path_factory.mktemp("atomic_generate") / "wh"
    copy_lake(root / "wh", dest)
    return dest, root / "src" / "2" / "2_scott_0_1_1.wav"


def _generations(wh: Path) -> int:
    from warehouse.catalog import query
    from warehouse.store import Warehouse

    return query(Warehouse(wh), "SELECT count(*) AS n FROM generations").to_pylist()[0]["n"]


@pytest.mark.slow
def test_generate_with_a_preview_that_fails_leaves_the_whole_bvh_and_no_video(searchable, tmp_path, monkeypatch,
                                                                               capsys):
    from pipeline.formats.bvh import read_bvh
    from pipeline.preview import clip

    wh, wav = searchable
    out, mp4 = tmp_path / "talk.bvh", tmp_path / "talk.mp4"
    fail_on_call(monkeypatch, clip, "render_frames", 1, KeyboardInterrupt())
    with pytest.raises(KeyboardInterrupt):
        main(["generate", "--warehouse", str(wh), "--audio", str(wav), "--speaker", "2", "--out", str(out),
              "--preview", str(mp4)])
    assert sorted(listing(tmp_path)) == ["talk.bvh"]  # the BVH was whole before the preview began
    bvh = read_bvh(out)
    assert bvh.fps == 60 and bvh.n_frames == 9 * 60
    capsys.readouterr()


def test_generate_whose_bvh_writer_fails_half_way_leaves_the_old_bvh_and_records_nothing(searchable, tmp_path,
                                                                                        monkeypatch, capsys):
    import pipeline.formats.bvh as bvh_format

    wh, wav = searchable
    out = tmp_path / "talk.bvh"
    out.write_text("an earlier BVH\n")
    before, generations = listing(tmp_path), _generations(wh)
    monkeypatch.setattr(bvh_format, "WRITE_CHUNK_FRAMES", 100)  # 540 frames: 6 chunks
    calls = fail_on_call(monkeypatch, bvh_format, "_motion_text", 3, KeyboardInterrupt())
    with pytest.raises(KeyboardInterrupt):
        main(["generate", "--warehouse", str(wh), "--audio", str(wav), "--speaker", "2", "--out", str(out)])
    assert len(calls) == 3 and [len(c[0]) for c in calls] == [100] * 3
    assert listing(tmp_path) == before
    assert _generations(wh) == generations
    capsys.readouterr()


# ------------------------------------------------------------------------------------------------ the helper

def test_a_folder_whose_final_rename_fails_is_put_back(tmp_path, monkeypatch):
    from pipeline.formats.atomic import atomic_output

    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("old")
    before = listing(tmp_path)
    calls = fail_on_call(monkeypatch, os, "rename", 2, OSError(18, "Invalid cross-device link"))
    with pytest.raises(OSError, match="cross-device"), atomic_output(out, folder=True) as tmp:
        assert tmp.parent == tmp_path and tmp.name == f".out.tmp-{os.getpid()}" and tmp.is_dir()
        (tmp / "new.txt").write_text("new")
    # the old folder was moved aside, the new one failed to move in, and the old one came back
    assert [Path(c[0]).name for c in calls] == ["out", f".out.tmp-{os.getpid()}", f".out.old-{os.getpid()}"]
    assert listing(tmp_path) == before


def test_a_file_keeps_its_suffix_and_appears_only_at_the_end(tmp_path):
    from pipeline.formats.atomic import atomic_output

    out = tmp_path / "clip.gif"
    with atomic_output(out) as tmp:
        assert tmp == tmp_path / f".clip.tmp-{os.getpid()}.gif"
        tmp.write_bytes(b"GIF89a")
        assert not out.exists()
    assert listing(tmp_path) == {"clip.gif": b"GIF89a"}
