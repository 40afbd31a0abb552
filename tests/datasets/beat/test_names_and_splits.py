"""BEAT take names, emotions and split rules."""
import pytest

from pipeline.datasets.beat.names import parse_take_name
from pipeline.datasets.beat.splits import take_splits


def test_parse_take_name_fields():
    t = parse_take_name("2_scott_0_1_1")
    assert (t.speaker_id, t.speaker_name, t.recording_type, t.start_id, t.end_id) == (2, "scott", 0, 1, 1)
    assert t.language == "english" and not t.is_conversation
    packed = parse_take_name("1_wayne_0_1_8")
    assert (packed.start_id, packed.end_id) == (1, 8)
    assert parse_take_name("12_zhao_3_5_5").language == "chinese"
    assert parse_take_name("5_stewart_5_2_2").language == "spanish"
    assert parse_take_name("17_itoi_6_1_1").language == "japanese"
    assert parse_take_name("17_itoi_7_1_1").is_conversation


@pytest.mark.parametrize("bad", ["scott_0_1_1", "2_scott_9_1_1", "2_scott_0_5_1", "2_scott_0_1", "x"])
def test_bad_take_names_are_refused_with_the_name(bad):
    with pytest.raises(ValueError, match=bad):
        parse_take_name(bad)


@pytest.mark.parametrize("take,emotion", [
    ("2_scott_0_1_1", "neutral"), ("2_scott_0_64_64", "neutral"), ("2_scott_0_65_65", "happiness"),
    ("2_scott_0_73_73", "anger"), ("2_scott_0_86_86", "sadness"), ("2_scott_0_87_87", "contempt"),
    ("2_scott_0_102_102", "surprise"), ("2_scott_0_103_103", "fear"), ("2_scott_0_118_118", "disgust"),
    ("2_scott_1_103_103", "neutral"),
])
def test_emotion_follows_speech_take_id(take, emotion):
    assert parse_take_name(take).emotion == emotion


def _split(take, duration=60.0, rule="beat"):
    return [(r.split, r.start_s, r.end_s) for r in take_splits(parse_take_name(take), duration, rule)]


@pytest.mark.parametrize("take,split", [
    ("2_scott_0_1_1", "test"), ("2_scott_0_8_8", "test"), ("2_scott_0_9_9", "train"),
    ("2_scott_0_56_56", "train"), ("2_scott_0_57_57", "val"), ("2_scott_0_64_64", "val"),
    ("2_scott_0_65_65", "test"), ("2_scott_0_111_111", "test"), ("2_scott_0_72_72", "val"),
    ("2_scott_0_118_118", "val"), ("2_scott_0_66_66", "train"), ("2_scott_1_1_1", "test"),
    ("2_scott_1_12_12", "val"), ("2_scott_1_5_5", "train"), ("21_ayana_0_3_3", "test"),
    ("10_kieks_0_4_4", "test"), ("10_kieks_0_5_5", "val"), ("10_kieks_0_9_9", "train"),
    ("10_kieks_0_16_16", "train"), ("10_kieks_0_118_118", "train"), ("10_kieks_1_2_2", "train"),
])
def test_whole_take_splits(take, split):
    assert _split(take) == [(split, 0.0, 60.0)]


def test_one_hour_speakers_cut_emotion_and_conversation_takes_in_halves():
    assert _split("10_kieks_0_65_65", 61.5) == [("test", 0.0, 30.0), ("val", 30.0, 61.5)]
    assert _split("10_kieks_0_111_111", 40.0) == [("test", 0.0, 30.0), ("val", 30.0, 40.0)]
    assert _split("10_kieks_1_1_1", 610.0) == [("test", 0.0, 300.0), ("val", 300.0, 610.0)]
    assert _split("10_kieks_0_65_65", 20.0) == [("test", 0.0, 20.0)]
    # 4-hour speakers never cut
    assert _split("2_scott_0_65_65", 61.5) == [("test", 0.0, 61.5)]


@pytest.mark.parametrize("take,split", [
    ("2_scott_0_81_86", "excluded"), ("2_scott_0_103_103", "test"), ("2_scott_0_111_111", "val"),
    ("2_scott_0_1_1", "train"), ("10_kieks_0_65_65", "train"),
])
def test_qpgesture_rule(take, split):
    assert _split(take, 50.0, "qpgesture") == [(split, 0.0, 50.0)]


def test_unknown_rule_is_refused():
    with pytest.raises(ValueError, match="split rule"):
        take_splits(parse_take_name("2_scott_0_1_1"), 10.0, "random")
