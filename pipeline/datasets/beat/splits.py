"""BEAT's official train/val/test split rule and QPGesture's name rule, as time ranges of a take."""
from __future__ import annotations

from pipeline.datasets.beat.names import TakeName
from pipeline.datasets.processed import SplitRange

FOUR_HOUR_SPEAKERS = frozenset({1, 2, 3, 4, 6, 7, 8, 9, 11, 21})
SPLIT_RULES = ("beat", "qpgesture")  # the first is the default (the recipe's split_rules)
SPLITS = ("train", "val", "test", "excluded")

# Official BEAT split tables: 4-hour speakers keep whole takes; 1-hour speakers cut some takes in halves.
_FIRST_OF_EMOTION = frozenset({65, 73, 81, 87, 95, 103, 111})
_LAST_OF_EMOTION = frozenset({72, 80, 86, 94, 102, 110, 118})
_HALF_CUT_S = {False: 30.0, True: 300.0}  # keyed by is_conversation


def take_splits(name: TakeName, duration_s: float, rule: str = "beat") -> list[SplitRange]:
    """Split assignment of a take as time ranges under BEAT's official rule or QPGesture's."""
    if rule == "qpgesture":
        return [SplitRange(_qpgesture_split(name.take_id), 0.0, duration_s)]
    if rule != "beat":
        raise ValueError(f"unknown split rule {rule!r}; choose one of {', '.join(SPLIT_RULES)}")
    if name.speaker_id in FOUR_HOUR_SPEAKERS:
        return [SplitRange(_four_hour_split(name), 0.0, duration_s)]
    split = _one_hour_split(name)
    if split != "halves":
        return [SplitRange(split, 0.0, duration_s)]
    cut = min(_HALF_CUT_S[name.is_conversation], duration_s)
    ranges = [SplitRange("test", 0.0, cut)]
    if duration_s > cut:
        ranges.append(SplitRange("val", cut, duration_s))
    return ranges


def _four_hour_split(name: TakeName) -> str:
    i = name.start_id
    if name.is_conversation:
        return {1: "test", 12: "val"}.get(i, "train")
    if 1 <= i <= 8 or i in _FIRST_OF_EMOTION:
        return "test"
    if 57 <= i <= 64 or i in _LAST_OF_EMOTION:
        return "val"
    return "train"


def _one_hour_split(name: TakeName) -> str:
    i = name.start_id
    if name.is_conversation:
        return {1: "halves", 2: "train", 3: "train"}.get(i, "train")
    if 1 <= i <= 4:
        return "test"
    if 5 <= i <= 8:
        return "val"
    if i in _FIRST_OF_EMOTION:
        return "halves"
    return "train"


def _qpgesture_split(take_id: str) -> str:
    # QPGesture's released preprocessing matches substrings of the file name, in this order.
    if "81_86" in take_id:
        return "excluded"
    if "103" in take_id:
        return "test"
    if "111" in take_id:
        return "val"
    return "train"
