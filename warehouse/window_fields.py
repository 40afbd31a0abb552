"""The fields a window of T frames (60 fps) can hold, and the options that choose them.

  * `poses` (T, 135) float32: the take's rows of `poses` (as wide as its joint map);
  * `audio` (T / 60 * 16000,) float32: the take's samples in the lake (`audio_pcm`, as decoded at ingest;
    zeros past their end);
  * `words` (T,) int64 word ids per frame, or (T / 8,) per code (`words_per`), from a `Vocabulary`;
  * `text` (T / 8, 384) float32 text contexts; `codes` (T / 8,) int64 gesture codes;
  * `phase` (T, 4, 8) float32, the PHASE_PARAMS of each frame.

Fields read per code need windows and strides that are whole codes (multiples of 8 frames).
"""
from __future__ import annotations

from dataclasses import dataclass

from pipeline.contract import FRAMES_PER_CODE, PHASE_CHANNELS, POSE_DIM, TEXT_DIM

FIELDS = ("poses", "audio", "words", "text", "codes", "phase")
PHASE_PARAMS = ("phase", "frequency", "amplitude", "offset")  # the order of a phase window's second axis
WORDS_PER = ("frame", "code")


@dataclass(frozen=True)
class TableField:
    """A field made of one table's rows: one row per frame (or per code) of a take."""

    name: str
    table: str
    position: str  # the column that numbers a take's rows
    columns: tuple[str, ...]
    per_code: bool
    group: str | None  # the encoder group whose rows it reads; None for the take's own rows
    dtype: str
    shape: tuple[int, ...]  # of one row's value

    @property
    def unit(self) -> int:
        """Frames per row."""
        return FRAMES_PER_CODE if self.per_code else 1


TABLE_FIELDS = {
    "poses": TableField("poses", "poses", "frame", ("rotmat",), False, None, "float32", (POSE_DIM,)),
    "phase": TableField("phase", "phase", "frame", PHASE_PARAMS, False, "phase", "float32",
                        (len(PHASE_PARAMS), PHASE_CHANNELS)),
    "codes": TableField("codes", "gesture_codes", "code_index", ("code",), True, "gesture", "int64", ()),
    "text": TableField("text", "text_context", "code_index", ("embedding",), True, "text", "float32", (TEXT_DIM,)),
}


def check_options(fields, window: int, stride: int, words_per: str = "frame") -> tuple[str, ...]:
    """The fields as a tuple, once they, the window, the stride and words_per are known to be valid."""
    fields = (fields,) if isinstance(fields, str) else tuple(fields)
    unknown = [f for f in fields if f not in FIELDS]
    if unknown or not fields:
        what = f"unknown field {unknown[0]!r}" if unknown else "no fields asked for"
        raise ValueError(f"{what}; fields are {', '.join(FIELDS)}")
    if len(set(fields)) != len(fields):
        raise ValueError(f"fields {list(fields)} name one field twice")
    if words_per not in WORDS_PER:
        raise ValueError(f"words_per must be one of {', '.join(WORDS_PER)}, not {words_per!r}")
    if int(window) != window or window <= 0 or int(stride) != stride or stride <= 0:
        raise ValueError(f"window ({window}) and stride ({stride}) must be positive whole numbers of frames")
    per_code = [f for f in fields if (f in TABLE_FIELDS and TABLE_FIELDS[f].per_code)
                or (f == "words" and words_per == "code")]
    if per_code and (window % FRAMES_PER_CODE or stride % FRAMES_PER_CODE):
        raise ValueError(f"fields {', '.join(per_code)} are per code of {FRAMES_PER_CODE} frames: window "
                         f"({window}) and stride ({stride}) must be multiples of {FRAMES_PER_CODE}")
    return fields
