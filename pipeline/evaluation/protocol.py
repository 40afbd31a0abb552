"""The evaluation protocols by name, one scored row per method and protocol, and the printed tables.

A protocol is a frozen dataclass holding every parameter of the reference code it follows (genea.py,
reprgesture.py, beat.py); `score(sequences, reference)` returns its metrics by key, and its `columns` say
how its table prints them. `params()` is what an `evaluations` row stores.
"""
from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from pipeline.evaluation.beat import BeatProtocol
from pipeline.evaluation.common import MeanStd, ProtocolBase
from pipeline.evaluation.genea import GeneaProtocol
from pipeline.evaluation.inputs import Reference, Sequences
from pipeline.evaluation.reprgesture import ReprProtocol

PROTOCOLS: dict[str, ProtocolBase] = {p.name: p for p in (GeneaProtocol(), ReprProtocol(), BeatProtocol())}
GROUND_TRUTH = "ground_truth"


def protocol_names() -> tuple[str, ...]:
    """Every registered protocol, in table order."""
    return tuple(PROTOCOLS)


def get_protocol(name: str) -> ProtocolBase:
    """The protocol of this name (its default parameters)."""
    try:
        return PROTOCOLS[name]
    except KeyError:
        raise ValueError(f"unknown evaluation protocol {name!r}; choose from {', '.join(PROTOCOLS)}") from None


@dataclass
class ScoredRow:
    """One method's metrics by one protocol on one speaker's sequences."""

    method: str  # ground_truth, qpgesture (or qpgesture[small], qpgesture[mfcc], ...), random, audio_only, ...
    protocol: ProtocolBase
    values: dict[str, float | MeanStd] = field(default_factory=dict)
    speaker_id: int | None = None

    def value(self, key: str) -> float:
        """A metric's value (the mean of a mean ± std), NaN when the protocol has no such metric."""
        v = self.values.get(key, float("nan"))
        return v.mean if isinstance(v, MeanStd) else float(v)

    def std(self, key: str) -> float:
        """A metric's std over sequences, NaN when it has none."""
        v = self.values.get(key)
        return v.std if isinstance(v, MeanStd) else float("nan")

    @property
    def params_json(self) -> str:
        """The protocol's parameters as the evaluations row stores them."""
        return json.dumps(self.protocol.params(), sort_keys=True)


def score_methods(protocol: ProtocolBase, methods: dict[str, Sequences], reference: Reference) -> list[ScoredRow]:
    """The protocol's row of the ground truth (scored against itself) and of every method, in that order."""
    rows = [ScoredRow(GROUND_TRUTH, protocol, protocol.score(reference.truth, reference))]
    rows += [ScoredRow(name, protocol, protocol.score(seqs, reference)) for name, seqs in methods.items()]
    return rows


def _cell(value: float | MeanStd | None, digits: int) -> str:
    if isinstance(value, MeanStd):
        return "-" if np.isnan(value.mean) else f"{value.mean:.{digits}f} ± {value.std:.{digits}f}"
    return "-" if value is None or np.isnan(value) else f"{value:.{digits}f}"


def format_table(rows: Sequence[ScoredRow], ground_truth_label: str = "Ground Truth",
                 caption: str | None = None) -> str:
    """A plain-text table of one protocol's rows: names left, numbers right-aligned, the ground truth first;
    `caption` (the encoder profiles that ran, naming.profiles_line) heads it."""
    if not rows:
        return ""
    protocol = rows[0].protocol
    if any(r.protocol.name != protocol.name for r in rows):
        raise ValueError("one table holds the rows of one protocol")
    ordered = sorted(rows, key=lambda r: r.method != GROUND_TRUTH)
    header = ["Name", *(h for _, h, _ in protocol.columns)]
    cells = [header] + [[ground_truth_label if r.method == GROUND_TRUTH else r.method,
                         *(_cell(r.values.get(k), d) for k, _, d in protocol.columns)] for r in ordered]
    widths = [max(len(line[c]) for line in cells) for c in range(len(header))]

    def render(line: list[str]) -> str:
        return " | ".join([line[0].ljust(widths[0])] + [v.rjust(w) for v, w in zip(line[1:], widths[1:])])

    lines = [render(cells[0]), "-+-".join("-" * w for w in widths)] + [render(line) for line in cells[1:]]
    return "\n".join(([caption] if caption else []) + lines)
