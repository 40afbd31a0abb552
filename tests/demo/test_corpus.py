"""pipeline/demo/corpus.py: the demo takes' names and splits, and the BEAT layout written: files, bytes that
repeat, and audio, TextGrid and motion that agree with what was synthesized."""
from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf

from pipeline.contract import SAMPLE_RATE
from pipeline.datasets.beat.names import BEAT_FPS, parse_take_name
from pipeline.datasets.beat.skeleton import BEAT_SPEAKER_NAMES, speaker_name
from pipeline.datasets.beat.splits import take_splits
from pipeline.demo.corpus import DEMO_TAKES, DemoTake, write_demo_corpus
from pipeline.demo.take import synthesize_take
from pipeline.formats.textgrid import read_textgrid
from tests.demo.synth_cache import synth


@pytest.fixture(scope="module")
def written(tmp_path_factory) -> tuple[Path, list[Path]]:
    """One take per speaker (one annotated, one not) written to a temporary BEAT root."""
    root = tmp_path_factory.mktemp("demo")
    takes = tuple(t for t in DEMO_TAKES if t.take_id in ("2_scott_0_10_10", "10_kieks_0_65_65"))
    return root, write_demo_corpus(root, takes)


def _sha256_tree(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


# ---------------------------------------------------------------- speakers

def test_speaker_names():
    assert len(BEAT_SPEAKER_NAMES) == 30 and speaker_name(2) == "scott" and speaker_name(10) == "kieks"
    with pytest.raises(ValueError):
        speaker_name(31)


# ---------------------------------------------------------------- names and layout

def test_take_names_parse_and_cover_every_split():
    expected = {"2_scott_0_1_1": ["test"], "2_scott_0_9_9": ["train"], "2_scott_0_10_10": ["train"],
                "2_scott_0_57_57": ["val"], "10_kieks_0_1_1": ["test"], "10_kieks_0_5_5": ["val"],
                "10_kieks_0_9_9": ["train"], "10_kieks_0_10_10": ["train"], "10_kieks_0_65_65": ["test", "val"]}
    assert {t.take_id for t in DEMO_TAKES} == set(expected)
    for take in DEMO_TAKES:
        name = parse_take_name(take.take_id)
        assert name.speaker_id == take.speaker_id and name.speaker_name == speaker_name(take.speaker_id)
        assert name.recording_type == 0 and name.start_id == name.end_id
        assert 55.0 <= take.duration_s <= 65.0
        assert [r.split for r in take_splits(name, take.duration_s)] == expected[take.take_id]
    assert parse_take_name("10_kieks_0_65_65").emotion == "happiness"


def test_writer_layout_and_annotation_files(written):
    root, bases = written
    assert [b.relative_to(root).as_posix() for b in bases] == ["2/2_scott_0_10_10", "10/10_kieks_0_65_65"]
    for base in bases:
        for ext in (".bvh", ".wav", ".TextGrid"):
            assert base.with_suffix(ext).is_file()
    unannotated, annotated = bases
    assert not unannotated.with_suffix(".txt").exists() and not unannotated.with_suffix(".csv").exists()
    duration = 58.75
    sem = [line.split("\t") for line in annotated.with_suffix(".txt").read_text().splitlines()]
    assert len(sem) >= 3
    for row in sem:
        assert len(row) in (5, 6)
        start, end, dur, score = map(float, row[1:5])
        assert 0.0 <= start < end <= duration and dur == pytest.approx(end - start, abs=1e-3)
        assert 0.0 <= score <= 1.0
    emo = [line.split(",") for line in annotated.with_suffix(".csv").read_text().splitlines()]
    assert [r[0] for r in emo] == ["neutral", "happiness"] and [int(r[4]) for r in emo] == [0, 1]
    assert float(emo[0][1]) == 0.0 and float(emo[-1][2]) == duration


def test_deterministic_bytes(written, tmp_path):
    root, _ = written
    takes = tuple(t for t in DEMO_TAKES if t.take_id in ("2_scott_0_10_10", "10_kieks_0_65_65"))
    write_demo_corpus(tmp_path, takes)
    first, second = _sha256_tree(root), _sha256_tree(tmp_path)
    assert len(first) == 8 and first == second
    other = synthesize_take(DemoTake("2_scott_0_10_10", 2, 63.75, seed=7))
    assert not np.array_equal(other.audio, synth(takes[0]).audio)  # the seed, not the name, fixes content


# ---------------------------------------------------------------- audio, words and timing

def test_audio_textgrid_and_motion_agree_on_duration(written):
    _, bases = written
    for base, take in zip(bases, (t for t in DEMO_TAKES if t.take_id in ("2_scott_0_10_10", "10_kieks_0_65_65"))):
        info = sf.info(str(base.with_suffix(".wav")))
        assert (info.samplerate, info.channels, info.subtype, info.format) == (SAMPLE_RATE, 1, "PCM_16", "WAV")
        audio, _ = sf.read(str(base.with_suffix(".wav")), dtype="float32")
        np.testing.assert_array_equal(audio, synth(take).audio)  # the WAV holds exactly the synthesized samples
        audio_s = audio.shape[0] / SAMPLE_RATE
        tg = read_textgrid(base.with_suffix(".TextGrid"))
        assert tg.xmin == 0.0 and tg.xmax == pytest.approx(audio_s, abs=1e-6) == take.duration_s
        frames = synth(take).motion_120fps.shape[0]
        assert frames == round(take.duration_s * BEAT_FPS)
        assert abs(frames / BEAT_FPS - audio_s) < 0.05
        header = base.with_suffix(".bvh").read_text()[:20000]
        assert f"Frames: {frames}\nFrame Time: 0.008333\n" in header


def test_words_lie_inside_the_take_and_do_not_overlap(written):
    _, bases = written
    for take in DEMO_TAKES:
        s = synth(take)
        starts, ends, words = s.words
        assert len(words) > 100 and all(w and w == w.lower() and w.isalpha() for w in words)
        assert starts[0] > 0.0 and ends[-1] < take.duration_s
        assert (ends > starts).all() and (starts[1:] >= ends[:-1] - 1e-9).all()
        assert s.syllable_onsets_s.shape == s.syllable_loudness.shape and (np.diff(s.syllable_onsets_s) > 0).all()
    for base in bases:
        tg = read_textgrid(base.with_suffix(".TextGrid"))
        assert list(tg.tiers) == ["words", "phones"]
        for tier in tg.tiers.values():
            assert tier.starts[0] == 0.0 and tier.ends[-1] == tg.xmax
            np.testing.assert_array_equal(tier.starts[1:], tier.ends[:-1])  # contiguous, as MFA writes them
        words = tg.tiers["words"]
        spoken = [lab for lab in words.labels if lab]
        take = next(t for t in DEMO_TAKES if t.take_id == base.name)
        assert spoken == synth(take).words.labels and "" in words.labels
