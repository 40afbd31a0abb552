"""Turn one BEAT v0.2.1 take's source files (BVH, WAV, TextGrid, labels) into the arrays the warehouse stores."""
from __future__ import annotations

from pipeline.contract import SAMPLE_RATE
from pipeline.datasets.assemble import TakeParts, assemble_take
from pipeline.datasets.beat.names import TakeName, parse_take_name
from pipeline.datasets.beat.splits import SPLIT_RULES, take_splits
from pipeline.datasets.options import IngestOptions
from pipeline.datasets.processed import ProcessedTake, TakeIdentity, TakeWarning
from pipeline.errors import AudioError, BvhError, TakeNameError, TextGridError
from pipeline.formats.annotations import read_emotion_labels, read_semantic_labels
from pipeline.formats.audio import load_audio
from pipeline.formats.bvh import read_bvh
from pipeline.formats.sources import TakeSource
from pipeline.formats.textgrid import read_textgrid, word_intervals
from pipeline.motion.joint_maps import BEAT


def beat_identity(name: TakeName, dataset: str = "beat") -> TakeIdentity:
    """The takes-table identity of a BEAT-named take (BEAT2 names its takes the same way)."""
    return TakeIdentity(name.take_id, dataset, name.speaker_id, name.speaker_name, name.language,
                        name.is_conversation, name.emotion, name.recording_type, name.start_id, name.end_id)


def process_take(source: TakeSource, options: IngestOptions = IngestOptions()) -> ProcessedTake:
    """Parse, resample and convert one take; raises an InputError subclass naming the bad file."""
    if options.split_rule not in SPLIT_RULES:
        raise ValueError(f"unknown split rule {options.split_rule!r} for BEAT; choose {' or '.join(SPLIT_RULES)}")
    name = take_name(source)
    bvh_path, wav_path, tg_path = source.path("bvh"), source.path("wav"), source.path("textgrid")
    if bvh_path is None:
        raise BvhError(expected_path(source, ".bvh"), "missing BVH file for this take")
    if wav_path is None:
        raise AudioError(expected_path(source, ".wav"), "missing WAV file for this take")
    if tg_path is None:
        raise TextGridError(expected_path(source, ".TextGrid"), "missing TextGrid file for this take")

    warnings: list[TakeWarning] = []
    bvh = read_bvh(bvh_path)
    if bvh.incomplete_tail:
        warnings.append(TakeWarning(str(bvh_path), "bvh", "dropped an incomplete last data line"))
    audio = load_audio(wav_path, SAMPLE_RATE)
    starts, ends, words = word_intervals(read_textgrid(tg_path), "words")
    annotations = []
    if (p := source.path("semantic")) is not None:
        annotations.append(read_semantic_labels(p))
    if (p := source.path("emotion")) is not None:
        annotations.append(read_emotion_labels(p))
    return assemble_take(TakeParts(beat_identity(name), source, bvh, str(bvh_path), BEAT, audio, str(wav_path),
                                   starts, ends, words, str(tg_path), annotations, warnings), options,
                         lambda duration_s: take_splits(name, duration_s, options.split_rule))


def take_name(source: TakeSource) -> TakeName:
    """The BEAT name of a take, or a TakeNameError naming one of its files."""
    try:
        return parse_take_name(source.take_id)
    except ValueError as e:
        anyfile = next((p for p in source.files.values() if p is not None), source.take_id)
        raise TakeNameError(anyfile, str(e)) from None


def expected_path(source: TakeSource, ext: str) -> str:
    """Where a take's missing file of one extension would be: beside its other files."""
    folder = next((p.parent for p in source.files.values() if p is not None), None)
    return str(folder / f"{source.take_id}{ext}") if folder else f"{source.take_id}{ext}"
