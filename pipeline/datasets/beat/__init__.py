"""BEAT v0.2.1: `<root>/<speaker>/<take>.{bvh,wav,TextGrid,txt,csv}`, 120 fps BVH on BEAT's own skeleton.

The recipe's parts: `names` (take names, languages, emotions), `splits` (BEAT's official split tables and
QPGesture's name rule), `skeleton` (the real skeletons of speakers 2 and 10), `layout` (the folder scan and its
detection) and `process` (one take's files -> a ProcessedTake). Importing the package registers the recipe.
"""
from __future__ import annotations

from pipeline.datasets.beat.layout import detect_beat, scan_beat
from pipeline.datasets.beat.names import take_type_of
from pipeline.datasets.beat.process import process_take
from pipeline.datasets.beat.splits import SPLIT_RULES
from pipeline.datasets.recipe import Preset, Recipe, register
from pipeline.motion.joint_maps import BEAT as BEAT_JOINTS

# QPGesture's released process/make_beat_dataset.py: the file-name split rule and only "state 0" takes (BEAT
# names' <type> digit 0, English speech; the released scripts work on one `speaker_<id>_state_0` folder at a
# time), rotations read as its scipy 'ZXY' on BEAT's XYZ triples.
QPGESTURE = Preset("qpgesture", "the database QPGesture's released make_beat_dataset.py builds",
                   split_rule="qpgesture", take_types=(0,), rotation_convention="qpgesture")
BEAT = register(Recipe(
    name="beat", title="BEAT v0.2.1",
    layout="<root>/<speaker_id>/<take>.bvh|.wav|.TextGrid (+ .txt semantic, .csv emotion labels)",
    joint_map=BEAT_JOINTS, source_fps="120 (BVH Frame Time)", words="Praat TextGrid, tier 'words'",
    split_rules=SPLIT_RULES,
    splits="beat: BEAT's official tables by take id (1-hour speakers cut some takes in halves); "
           "qpgesture: QPGesture's file-name rule",
    prepare=scan_beat, process=process_take, detect=detect_beat,
    take_type=take_type_of, presets=(QPGESTURE,)))
