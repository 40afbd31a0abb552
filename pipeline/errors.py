"""Errors raised by pipeline stages on bad input: each names the file and what is wrong."""
from __future__ import annotations

from pathlib import Path


class InputError(Exception):
    """A source file that cannot be turned into data; `stage` says which reader refused it."""

    stage = "input"

    def __init__(self, path: str | Path, message: str, line: int | None = None):
        self.path = str(path)
        self.line = line
        self.detail = message
        where = f"{self.path}:{line}" if line is not None else self.path
        super().__init__(f"{where}: {message}")


class BvhError(InputError):
    """A BVH file that is malformed or holds non-finite values."""

    stage = "bvh"


class AudioError(InputError):
    """An audio file that is missing, corrupt, or not the format its name says and cannot be decoded."""

    stage = "audio"


class TextGridError(InputError):
    """A Praat TextGrid that cannot be parsed."""

    stage = "textgrid"


class AnnotationError(InputError):
    """A BEAT semantic (.txt) or emotion (.csv) label file that cannot be parsed."""

    stage = "annotations"


class TakeNameError(InputError):
    """A source file whose stem is not a BEAT take name."""

    stage = "name"


class MotionError(InputError):
    """A BVH that parses but cannot give upper-body features (missing joints, too few frames)."""

    stage = "motion"


class AlignmentError(InputError):
    """A take whose motion and audio lengths differ by more than the overlap rule `refuse` allows."""

    stage = "alignment"


class DatasetError(InputError):
    """A dataset file (a split list, metadata, a motion archive) that is missing or does not say what it must."""

    stage = "dataset"


class TakeError(InputError):
    """A take whose assembled parts contradict each other: splits that do not cover it, words outside it, poses
    of the wrong width (`ProcessedTake.validate`)."""

    stage = "take"
