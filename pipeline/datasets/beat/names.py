"""BEAT take names: speaker, recording type, language and emotion encoded in `2_scott_0_1_1`."""
from __future__ import annotations

import re
from dataclasses import dataclass

BEAT_FPS = 120  # BEAT's motion capture rate; ingest resamples to the contract's 60 fps
# Recording type digit -> language; even types are speech, odd types conversation.
LANGUAGES = {0: "english", 1: "english", 2: "chinese", 3: "chinese", 4: "spanish", 5: "spanish",
             6: "japanese", 7: "japanese"}
# Speech take id ranges (inclusive) -> emotion, as BEAT numbers its speech takes.
EMOTION_RANGES = ((1, 64, "neutral"), (65, 72, "happiness"), (73, 80, "anger"), (81, 86, "sadness"),
                  (87, 94, "contempt"), (95, 102, "surprise"), (103, 110, "fear"), (111, 118, "disgust"))
_TAKE_RE = re.compile(r"^(?P<speaker>\d+)_(?P<name>[A-Za-z]+)_(?P<type>\d)_(?P<start>\d+)_(?P<end>\d+)$")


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


def speaker_id_of(take_id: str) -> int | None:
    """The speaker id a take name starts with (`2_scott_...` -> 2), or None; lenient, unlike parse_take_name."""
    head = take_id.split("_", 1)[0]
    return int(head) if head.isdigit() else None


def take_type_of(take_id: str) -> int | None:
    """The <type> digit of a BEAT take name (0 English speech, 1 English conversation, ...), or None."""
    m = _TAKE_RE.match(take_id)
    return int(m["type"]) if m is not None else None


def is_take_name(stem: str) -> bool:
    """True when a file stem is a BEAT take name (as parse_take_name accepts it)."""
    m = _TAKE_RE.match(stem)
    return m is not None and int(m["type"]) in LANGUAGES and int(m["end"]) >= int(m["start"])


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
