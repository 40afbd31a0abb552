"""Takes are validated where the recipes meet: assemble_take gives a take its recipe's splits and refuses one whose
splits, words or poses contradict its length or its joint map, naming the take and what is wrong."""
from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest

from pipeline.contract import SAMPLE_RATE
from pipeline.datasets.assemble import TakeParts, assemble_take, whole_take
from pipeline.datasets.beat.layout import discover_takes
from pipeline.datasets.beat.process import process_take
from pipeline.datasets.beat.skeleton import BEAT_CHANNEL_NAMES, beat_skeleton
from pipeline.datasets.options import IngestOptions
from pipeline.datasets.processed import TAKE_TOLERANCE_S, ProcessedTake, SplitRange, TakeIdentity
from pipeline.errors import InputError, TakeError
from pipeline.formats.audio import DecodedAudio
from pipeline.formats.bvh import Bvh
from pipeline.formats.sources import TakeSource
from pipeline.motion.joint_maps import BEAT

TAKE = "2_scott_0_1_1"
SECONDS = 2.0


def _parts(words: list[tuple[str, float, float]] = (("hello", 0.1, 0.5), ("world", 1.8, 2.3))) -> TakeParts:
    """A 2 s take of BEAT speaker 2 at rest, 120 fps, with silence and words; the last word runs past the end,
    as real BEAT TextGrids' do."""
    sk = beat_skeleton(2)
    frames = int(SECONDS * 120)
    bvh = Bvh(list(sk.names), sk.parents, sk.offsets, list(sk.channels), sk.end_site_parents, sk.end_site_offsets,
              1 / 120, frames, np.zeros((frames, len(BEAT_CHANNEL_NAMES)), np.float32))
    audio = DecodedAudio(np.zeros(int(SECONDS * SAMPLE_RATE), np.float32), SAMPLE_RATE, "WAV", "PCM_16",
                         SAMPLE_RATE, 1)
    source = TakeSource(TAKE, "2", {"bvh": None, "wav": None, "textgrid": None}, meta={"speaker_id": 2})
    return TakeParts(TakeIdentity(TAKE, "beat", 2, "scott"), source, bvh, f"2/{TAKE}.bvh", BEAT, audio,
                     f"2/{TAKE}.wav", np.array([w[1] for w in words]), np.array([w[2] for w in words]),
                     [w[0] for w in words], f"2/{TAKE}.TextGrid")


def _take() -> ProcessedTake:
    return assemble_take(_parts(), IngestOptions(), whole_take("train"))


def test_the_recipe_gives_its_splits_of_the_cut_length_and_words_past_the_end_are_trimmed():
    take = _take()
    assert take.splits == [SplitRange("train", 0.0, SECONDS)]
    assert take.words == ["hello", "world"] and take.word_ends.tolist() == [0.5, SECONDS]  # cut, not refused
    cut = assemble_take(_parts(), IngestOptions(), lambda d: [SplitRange("test", 0.0, 0.5), SplitRange("val", 0.5, d)])
    assert [(r.split, r.start_s, r.end_s) for r in cut.splits] == [("test", 0.0, 0.5), ("val", 0.5, SECONDS)]


@pytest.mark.parametrize("splits,message", [
    (lambda d: [SplitRange("test", 0.0, 1.0), SplitRange("val", 1.5, d)], "splits leave a gap from 1.000 s to 1.500 s"),
    (lambda d: [SplitRange("test", 0.0, 1.2), SplitRange("val", 1.0, d)],
     "split range val starts at 1.000 s, over the range that ends at 1.200 s"),
    (lambda d: [SplitRange("train", 0.0, 1.5)], "splits end at 1.500 s, before the take ends at 2.000 s"),
    (lambda d: [SplitRange("train", 0.0, d + 1.0)], "splits run to 3.000 s, past the take's end at 2.000 s"),
    (lambda d: [SplitRange("train", -0.5, d)], "split range train starts at -0.500 s, before the take's start"),
    (lambda d: [SplitRange("train", 0.0, d), SplitRange("val", 1.0, 0.5)], "split range val ends (0.500 s) before"),
    (lambda d: [], "no split ranges (they must cover 0 to 2.000 s)"),
])
def test_splits_that_do_not_cover_the_take_once_are_refused(splits, message):
    with pytest.raises(TakeError, match=rf"take {TAKE} \(beat\): .*{re.escape(message)}"):
        assemble_take(_parts(), IngestOptions(), splits)


def test_splits_within_the_tolerance_pass():
    half = TAKE_TOLERANCE_S / 2  # float seconds of a frame grid: rounding, not a gap
    take = assemble_take(_parts(), IngestOptions(),
                         lambda d: [SplitRange("test", 0.0, 1.0), SplitRange("val", 1.0 + half, d - half)])
    assert len(take.splits) == 2


def test_a_word_before_the_start_is_refused_with_the_word():
    with pytest.raises(TakeError) as err:
        assemble_take(_parts([("early", -0.25, 0.5), ("late", 1.0, 1.5)]), IngestOptions(), whole_take("train"))
    assert str(err.value).endswith(f"take {TAKE} (beat): word 'early' (-0.250-0.500 s) starts before 0")
    assert isinstance(err.value, InputError) and err.value.stage == "take"  # the take fails alone, with its row


def test_a_word_past_the_end_is_refused():
    take = _take()
    take.word_ends = take.word_ends + np.array([0.0, 0.5])  # a recipe that did not cut its words
    with pytest.raises(TakeError, match=r"word 'world' \(1\.800-2\.500 s\) ends past the take's end at 2\.000 s"):
        take.validate()


def test_a_word_that_ends_before_it_starts_and_unequal_word_arrays_are_refused():
    take = _take()
    take.word_ends = np.array([0.05, 2.0])
    with pytest.raises(TakeError, match=r"word 'hello' \(0\.100-0\.050 s\) ends before it starts"):
        take.validate()
    take.word_ends, take.words = np.array([0.5, 2.0]), ["hello"]
    with pytest.raises(TakeError, match="2 word starts, 2 word ends and 1 words"):
        take.validate()


def test_a_pose_array_one_column_short_is_refused():
    take = _take()
    take.rotmat_60fps = take.rotmat_60fps[:, :-1]
    with pytest.raises(TakeError, match=r"poses are 134 values wide, but joint map beat's 15 joints need 135"):
        take.validate()


def test_every_problem_is_named_in_one_error():
    take = dataclasses.replace(_take(), splits=[SplitRange("train", 0.0, 1.0)])
    take.rotmat_60fps = take.rotmat_60fps[:, :-9]
    with pytest.raises(TakeError) as err:
        take.validate()
    assert "poses are 126 values wide" in str(err.value) and "splits end at 1.000 s" in str(err.value)


@pytest.mark.parametrize("overlap", ["trim", "pad"])
def test_real_beat_textgrids_pass_with_words_past_the_motion(shared_file, tmp_path, overlap):
    bvh = shared_file("fixtures/beat/synthetic/beat_skeleton_spk2_synthetic_120fps.bvh")  # 2 s of motion
    folder = tmp_path / "2"
    folder.mkdir()
    for take in ("2_scott_0_1_1", "2_scott_0_2_2", "2_scott_0_3_3"):
        (folder / f"{take}.bvh").symlink_to(bvh)
        (folder / f"{take}.wav").symlink_to(shared_file(f"fixtures/beat/{take}.wav"))
        (folder / f"{take}.TextGrid").symlink_to(shared_file(f"fixtures/beat/{take}.TextGrid"))
    for source in discover_takes(tmp_path):
        take = process_take(source, IngestOptions(overlap=overlap))  # validated inside
        assert take.splits[-1].end_s == take.duration_s and take.word_ends.max() <= take.duration_s
