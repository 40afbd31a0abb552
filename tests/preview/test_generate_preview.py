"""`gesturedb generate --preview clip.mp4`: the generated motion as a stick-figure MP4 with the query speech.

Runs on a copy of the session's small encoded warehouse (tests/conftest.py), which generate writes a row to.
"""
from __future__ import annotations

import shutil

import pytest
import soundfile as sf

from gesturedb.cli import main
from pipeline.contract import FPS
from tests.preview.test_preview import check_lengths, dark, decode


def test_generate_writes_an_mp4_preview_of_its_bvh_with_the_query_speech(encoded_warehouse, tmp_path, capsys):
    from pipeline.formats.bvh import read_bvh

    root = encoded_warehouse[0]
    wh = tmp_path / "wh"
    shutil.copytree(root / "wh", wh)
    take = root / "src" / "2" / "2_scott_0_1_1"
    wav = take.with_suffix(".wav")
    out, mp4 = tmp_path / "talk.bvh", tmp_path / "talk.mp4"
    assert main(["generate", "--warehouse", str(wh), "--audio", str(wav), "--speaker", "2", "--out", str(out),
                 "--preview", str(mp4)]) == 0
    bvh = read_bvh(out)
    d = decode(mp4)
    check_lengths(d, bvh.n_frames, FPS)  # the BVH's frames at 60 fps, and the speech as long as they are
    info = sf.info(str(wav))
    assert bvh.n_frames / FPS == pytest.approx(info.frames / info.samplerate, abs=1 / FPS)
    assert d.frames.shape[1:] == (480, 480, 3)
    assert dark(d.frames[0]).sum() > 200 and (d.frames[0] != d.frames[len(d.frames) // 2]).any()
