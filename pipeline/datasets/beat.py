"""BEAT v0.2.1: `<root>/<speaker>/<take>.{bvh,wav,TextGrid,txt,csv}`, 120 fps BVH on BEAT's own skeleton."""
from __future__ import annotations

from pipeline.beat.take import BEAT_SPLIT_RULES, process_take
from pipeline.datasets.recipe import Recipe, register
from pipeline.formats.sources import discover_takes
from pipeline.motion.joint_maps import BEAT as BEAT_JOINTS

BEAT = register(Recipe(
    name="beat", title="BEAT v0.2.1",
    layout="<root>/<speaker_id>/<take>.bvh|.wav|.TextGrid (+ .txt semantic, .csv emotion labels)",
    joint_map=BEAT_JOINTS, source_fps="120 (BVH Frame Time)", words="Praat TextGrid, tier 'words'",
    split_rules=BEAT_SPLIT_RULES,
    splits="beat: BEAT's official tables by take id (1-hour speakers cut some takes in halves); "
           "qpgesture: QPGesture's file-name rule",
    prepare=discover_takes, process=process_take))
