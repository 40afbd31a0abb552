"""What a method's row is called: `qpgesture` only with the paper's audio units, else the units it used."""
from __future__ import annotations

import hashlib

# QPGesture searches vq-wav2vec units; a database built on other units is another method.
PAPER_AUDIO_KIND = "audio_units_vqwav2vec"
_UNIT_PREFIX = "audio_units_"
FULL_METHOD = "qpgesture"


def method_label(method: str, audio_kind: str) -> str:
    """`qpgesture` with vq-wav2vec units, `qpgesture[mfcc]` (the kind without `audio_units_`) with others;
    the baselines keep their names."""
    if method != FULL_METHOD or audio_kind == PAPER_AUDIO_KIND:
        return method
    units = audio_kind.removeprefix(_UNIT_PREFIX)
    return f"{FULL_METHOD}[{units}]"


def query_seed(seed: int, *key: object) -> int:
    """A seed of its own for one query: the run's seed mixed with what identifies the query (take, range, method).

    One seed for every query gave the random baseline the same windows for every query of the same length,
    so two 30 s queries produced identical motion and a standard deviation of exactly 0.
    """
    digest = hashlib.sha256(":".join(str(k) for k in (seed, *key)).encode()).digest()
    return int.from_bytes(digest[:4], "little")
