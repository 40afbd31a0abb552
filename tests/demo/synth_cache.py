"""Synthesized demo takes, made once per test session: the takes are deterministic, so sharing them is safe."""
from __future__ import annotations

from pipeline.demo.take import DemoTake, SynthTake, synthesize_take

_CACHE: dict[str, SynthTake] = {}


def synth(take: DemoTake) -> SynthTake:
    """The synthesized take, made on first use."""
    if take.take_id not in _CACHE:
        _CACHE[take.take_id] = synthesize_take(take)
    return _CACHE[take.take_id]
