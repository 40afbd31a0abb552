"""The ingest choices that change what a take's rows hold, and the commit id they are part of."""
from __future__ import annotations

import hashlib
from dataclasses import dataclass

MISMATCH_LIMIT_S = 1.0  # audio and motion lengths further apart than this are flagged (and refused by `refuse`)
ROTATION_CONVENTIONS = ("physical", "qpgesture")
# trim: cut motion, audio and words to the span both motion and audio cover; pad: extend the shorter one (the
# last pose held, silence) to the longer; refuse: fail takes whose lengths differ by more than MISMATCH_LIMIT_S,
# trim the others.
OVERLAP_RULES = ("trim", "pad", "refuse")


@dataclass(frozen=True)
class IngestOptions:
    """Choices that change what a take's rows hold; part of its commit id."""

    rotation_convention: str = "physical"
    split_rule: str = "beat"
    overlap: str = "trim"
    smplx_model: str | None = None  # SMPL-X model file that gives BEAT2 skeletons their bone lengths
    smplx_model_sha256: str | None = None  # its content, for the commit id (a path alone says nothing)

    def __post_init__(self) -> None:
        if self.rotation_convention not in ROTATION_CONVENTIONS:
            raise ValueError(f"unknown rotation convention {self.rotation_convention!r}; "
                             f"choose one of {', '.join(ROTATION_CONVENTIONS)}")
        if self.overlap not in OVERLAP_RULES:
            raise ValueError(f"unknown overlap rule {self.overlap!r}; choose one of {', '.join(OVERLAP_RULES)}")


def commit_id_for(hashes: dict[str, str | None], options: IngestOptions, pipeline_version: str,
                  dataset: str = "beat") -> str:
    """Deterministic id of a take's committed content: same sources and options give the same id."""
    h = hashlib.sha256()
    for role in sorted(hashes):
        h.update(f"{role}={hashes[role] or '-'};".encode())
    h.update(f"rot={options.rotation_convention};split={options.split_rule};v={pipeline_version}".encode())
    h.update(f";overlap={options.overlap};dataset={dataset};smplx={options.smplx_model_sha256 or '-'}".encode())
    return h.hexdigest()[:16]
