"""BEAT corpus facts: take names, languages, emotions, and the train/val/test split rules."""
from __future__ import annotations

import re
from dataclasses import dataclass

# Recording type digit -> language; even types are speech, odd types conversation.
LANGUAGES = {0: "english", 1: "english", 2: "chinese", 3: "chinese", 4: "spanish", 5: "spanish",
             6: "japanese", 7: "japanese"}
# Speech take id ranges (inclusive) -> emotion, as BEAT numbers its speech takes.
EMOTION_RANGES = ((1, 64, "neutral"), (65, 72, "happiness"), (73, 80, "anger"), (81, 86, "sadness"),
                  (87, 94, "contempt"), (95, 102, "surprise"), (103, 110, "fear"), (111, 118, "disgust"))
FOUR_HOUR_SPEAKERS = frozenset({1, 2, 3, 4, 6, 7, 8, 9, 11, 21})
SPLIT_RULES = ("beat", "qpgesture")
SPLITS = ("train", "val", "test", "excluded")

_TAKE_RE = re.compile(r"^(?P<speaker>\d+)_(?P<name>[A-Za-z]+)_(?P<type>\d)_(?P<start>\d+)_(?P<end>\d+)$")

# Official BEAT split tables: 4-hour speakers keep whole takes; 1-hour speakers cut some takes in halves.
_FIRST_OF_EMOTION = frozenset({65, 73, 81, 87, 95, 103, 111})
_LAST_OF_EMOTION = frozenset({72, 80, 86, 94, 102, 110, 118})
_ONE_HOUR_TRAIN = frozenset(range(9, 17)) | frozenset({66, 74, 82, 88, 96, 104, 112, 118})
_HALF_CUT_S = {False: 30.0, True: 300.0}  # keyed by is_conversation


@dataclass(frozen=True)
class TakeName:
    """The fields encoded in a BEAT take name `<speaker_id>_<name>_<type>_<start>_<end>`."""

    take_id: str
    speaker_id: int
    speaker_name: str
    recording_type: int
    start_id: int
    end_id: int

    @property
    def language(self) -> str:
        return LANGUAGES[self.recording_type]

    @property
    def is_conversation(self) -> bool:
        return self.recording_type % 2 == 1

    @property
    def emotion(self) -> str:
        return take_emotion(self)


def parse_take_name(take_id: str) -> TakeName:
    """Parse a BEAT take name, raising ValueError that says what a valid name looks like."""
    m = _TAKE_RE.match(take_id)
    if m is None or int(m["type"]) not in LANGUAGES:
        raise ValueError(f"take name {take_id!r} is not a BEAT name "
                         "'<speaker_id>_<name>_<type 0-7>_<start>_<end>' (e.g. '2_scott_0_1_1')")
    start, end = int(m["start"]), int(m["end"])
    if end < start:
        raise ValueError(f"take name {take_id!r}: end id {end} is before start id {start}")
    return TakeName(take_id, int(m["speaker"]), m["name"], int(m["type"]), start, end)


def take_emotion(name: TakeName) -> str:
    """Emotion of a take: speech takes by their id range, conversation takes are neutral."""
    if name.is_conversation:
        return "neutral"
    for lo, hi, emotion in EMOTION_RANGES:
        if lo <= name.start_id <= hi:
            return emotion
    return "neutral"


@dataclass(frozen=True)
class SplitRange:
    """One time range of a take assigned to a split."""

    split: str
    start_s: float
    end_s: float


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
