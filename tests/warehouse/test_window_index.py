"""warehouse/window_index.py: the windows of a split's ranges at a snapshot, counted by hand, its vocabulary,
its shards, and the errors of bad names and missing encoders."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.contract import FPS
from tests.conftest import ENCODED_TAKES
from warehouse.vocabulary import Vocabulary
from warehouse.window_index import build_index, shard_segments


def _frames(take_id: str) -> int:
    return int(next(t.duration_s for t in ENCODED_TAKES if t.take_id == take_id) * FPS)


def test_window_count_is_the_hand_count_of_the_split_ranges(lake):
    wh, con, index, _ = lake
    # BEAT's rule puts speaker 2's takes 1-8 in test: train holds the 20 s, 20 s and 12 s takes, whole
    train = sorted(t.take_id for t in ENCODED_TAKES if t.take_id != "2_scott_0_1_1")
    assert [t.take_id for t in index.takes] == train
    assert [_frames(t) for t in train] == [720, 1200, 1200]
    assert len(index) == 3 + 5 + 5  # floor((frames - 240) / 240) + 1 per take
    assert index.start[index.take == 1].tolist() == [0, 240, 480, 720, 960]
    assert len(build_index(wh, "train", stride=120, con=con)) == 5 + 9 + 9
    assert len(build_index(wh, "train", speakers=[10], con=con)) == 3
    test = build_index(wh, "test", window=200, stride=64, con=con)  # the 9 s take: 540 frames
    assert test.start.tolist() == [0, 64, 128, 192, 256, 320]  # 320 + 200 <= 540 < 384 + 200
    assert index.snapshot == con.execute("SELECT max(snapshot_id) FROM ducklake_snapshots('lake')").fetchone()[0]


def test_vocabulary_round_trips_and_is_reused(lake, tmp_path):
    wh, con, index, _ = lake
    path = index.vocabulary.save(tmp_path / "vocab.json")
    assert Vocabulary.load(path) == index.vocabulary
    test = build_index(wh, "test", fields=("words",), vocabulary=path, con=con)
    assert test.vocabulary == index.vocabulary
    (tmp_path / "bad.json").write_text('{"words": []}')
    with pytest.raises(ValueError, match="bad.json is not a gesturedb vocabulary"):
        Vocabulary.load(tmp_path / "bad.json")


def test_shards_cover_each_segment_once(lake):
    _, _, index, _ = lake
    shards = shard_segments(index, 2)
    assert sorted(np.concatenate(shards).tolist()) == [0, 1, 2]
    assert sorted(len(np.concatenate([index.segment_windows(s) for s in part])) for part in shards) == [5, 8]


def test_bad_names_and_missing_encoders_give_clear_errors(lake):
    wh, con, _, _ = lake
    with pytest.raises(ValueError, match=r"no split 'trian' in .* it has test, train"):
        build_index(wh, "trian", con=con)
    with pytest.raises(ValueError, match="unknown field 'pose'; fields are poses, audio"):
        build_index(wh, "train", fields=("pose",), con=con)
    with pytest.raises(ValueError, match=r"no takes of speakers \[99\]; its speakers are 2, 10"):
        build_index(wh, "train", speakers=[99], con=con)
    with pytest.raises(ValueError, match="window .* and stride .* must be multiples of 8"):
        build_index(wh, "train", fields=("codes",), window=100, con=con)
    ingested = con.execute("SELECT max(snapshot_id) FROM ducklake_snapshots('lake') "
                           "WHERE commit_message LIKE 'ingest %'").fetchone()[0]
    with pytest.raises(ValueError, match=r"field 'codes' reads gesture_codes, made by a gesture encoder, and there is "
                                         r"none at snapshot \d+: .*`gesturedb train.*`gesturedb encode"):
        build_index(wh, "train", snapshot=ingested, fields=("codes",), con=con)
    with pytest.raises(ValueError, match="snapshot 99999 is not in the warehouse"):
        build_index(wh, "train", snapshot=99999, con=con)
