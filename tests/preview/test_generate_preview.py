"""`gesturedb generate --preview clip.mp4`: the generated motion as a stick-figure MP4 with the query speech, and
`gesturedb preview --take ID --compare-generation GEN_ID`: a stored take beside the stored generation.

Runs on a copy of the session's small encoded warehouse (tests/conftest.py), which generate writes a row to.
"""
from __future__ import annotations

import numpy as np
import pytest
import soundfile as sf

from gesturedb.cli import main
from pipeline.contract import FPS
from tests.encoded_warehouse import copy_lake
from tests.preview.test_preview import check_lengths, dark, decode


@pytest.mark.slow
def test_generate_writes_an_mp4_preview_of_its_bvh_with_the_query_speech(encoded_warehouse, tmp_path, capsys):
    from pipeline.formats.bvh import read_bvh

    root = encoded_warehouse[0]
    wh = tmp_path / "wh"
    copy_lake(root / "wh", wh)
    take = root / "src" / "2" / "2_scott_0_1_1"
    wav = take.with_suffix(".wav")
    out, mp4 = tmp_path / "talk.bvh", tmp_path / "talk.mp4"
    capsys.readouterr()
    assert main(["generate", "--warehouse", str(wh), "--audio", str(wav), "--speaker", "2", "--out", str(out),
                 "--preview", str(mp4)]) == 0
    generation_id = capsys.readouterr().out.split("generation ")[1].split(":")[0]
    bvh = read_bvh(out)
    d = decode(mp4)
    check_lengths(d, bvh.n_frames, FPS)  # the BVH's frames at 60 fps, and the speech as long as they are
    info = sf.info(str(wav))
    assert bvh.n_frames / FPS == pytest.approx(info.frames / info.samplerate, abs=1 / FPS)
    assert d.frames.shape[1:] == (480, 480, 3)
    assert dark(d.frames[0]).sum() > 200 and (d.frames[0] != d.frames[len(d.frames) // 2]).any()
    assert dark(d.frames[0][:23]).sum() > 100  # the caption band of a 480 px panel: the generation, its speaker, mode

    # the same generation, read back from the lake (its codes decoded again), beside the take it was asked for
    both = tmp_path / "both.mp4"
    assert main(["preview", "--warehouse", str(wh), "--take", "2_scott_0_1_1", "--compare-generation", generation_id,
                 "--out", str(both), "--size", "64"]) == 0
    d2 = decode(both)
    check_lengths(d2, bvh.n_frames, FPS)  # the take's frames and its speech from the lake
    assert d2.frames.shape[1:] == (64, 128, 3)
    band = 11
    for frame in (d2.frames[0], d2.frames[-1]):
        left, right = frame[band:, :64].astype(int), frame[band:, 64:].astype(int)
        lp, rp = left[dark(left)], right[dark(right)]
        assert len(lp) > 30 and len(rp) > 30
        assert (lp[:, 2] > lp[:, 0]).mean() > 0.9 and (rp[:, 0] > rp[:, 2]).mean() > 0.9  # take blue, generation red
    from warehouse.motions import stored_generation
    from warehouse.store import Warehouse

    stored = stored_generation(Warehouse(wh), generation_id)  # what preview drew: the BVH generate wrote
    np.testing.assert_allclose(stored.motion, bvh.motion, atol=1e-3)
    assert (stored.speaker_id, stored.method) == (2, "full")
