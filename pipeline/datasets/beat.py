"""BEAT v0.2.1: `<root>/<speaker>/<take>.{bvh,wav,TextGrid,txt,csv}`, 120 fps BVH on BEAT's own skeleton."""
from __future__ import annotations

import os
from pathlib import Path

from pipeline.beat.names import is_take_name, speaker_id_of, take_type_of
from pipeline.beat.take import BEAT_SPLIT_RULES, process_take
from pipeline.datasets.recipe import Recipe, register
from pipeline.formats.sources import scan_beat
from pipeline.motion.joint_maps import BEAT as BEAT_JOINTS

_MEDIA = (".bvh", ".wav", ".textgrid")


def _beat_names(folder: Path) -> list[str]:
    """Stems of the BEAT-named media files directly in a folder."""
    try:
        with os.scandir(folder) as entries:
            return [Path(e.name).stem for e in entries if e.is_file() and Path(e.name).suffix.lower() in _MEDIA
                    and is_take_name(Path(e.name).stem)]
    except OSError:
        return []


def detect_beat(root: Path) -> int:
    """2: speaker folders named by id holding that speaker's BEAT-named takes (`2/2_scott_0_1_1.bvh`);
    1: BEAT-named BVH/WAV/TextGrid files in the folder or one folder down; 0: none."""
    score = 1 if _beat_names(root) else 0
    try:
        with os.scandir(root) as entries:
            folders = sorted(Path(e.path) for e in entries if e.is_dir() and not e.name.startswith("."))
    except OSError:
        return 0
    for folder in folders:
        names = _beat_names(folder)
        if names and folder.name.isdigit() and any(speaker_id_of(n) == int(folder.name) for n in names):
            return 2
        score = max(score, 1 if names else 0)
    return score


BEAT = register(Recipe(
    name="beat", title="BEAT v0.2.1",
    layout="<root>/<speaker_id>/<take>.bvh|.wav|.TextGrid (+ .txt semantic, .csv emotion labels)",
    joint_map=BEAT_JOINTS, source_fps="120 (BVH Frame Time)", words="Praat TextGrid, tier 'words'",
    split_rules=BEAT_SPLIT_RULES,
    splits="beat: BEAT's official tables by take id (1-hour speakers cut some takes in halves); "
           "qpgesture: QPGesture's file-name rule",
    prepare=scan_beat, process=process_take, detect=detect_beat,
    take_type=take_type_of))
