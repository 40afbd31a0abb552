"""One way to store and restore an encoder's settings: plain dicts out, strict dataclasses back in."""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import MISSING, fields
from typing import Any, ClassVar


def _plain(value: Any) -> Any:
    """Tuples (of tuples) become lists, so the dict is JSON- and torch weights_only-safe."""
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    return value


def _restore(value: Any, default: Any) -> Any:
    """Lists back into the tuple shape of the field's default."""
    if isinstance(default, tuple) and isinstance(value, list):
        inner = default[0] if default else None
        return tuple(_restore(v, inner) for v in value)
    return value


class ModelConfig:
    """Mixin for frozen dataclass configs: `to_dict` and a strict `from_dict` (unknown keys are an error)."""

    # Keys that earlier versions wrote under another name: old checkpoints still load.
    RENAMED_KEYS: ClassVar[Mapping[str, str]] = {}
    # Fields added after configs were first stored, with the value that reproduces what a stored config
    # without the field was made with (which can differ from the field's default for new configs).
    LEGACY_DEFAULTS: ClassVar[Mapping[str, Any]] = {}

    def to_dict(self) -> dict[str, Any]:
        """Plain-type dict of every field (lists for tuples)."""
        return {f.name: _plain(getattr(self, f.name)) for f in fields(self)}  # type: ignore[arg-type]

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]):
        """Inverse of `to_dict`; unknown keys raise ValueError, missing ones take their LEGACY_DEFAULTS value
        if they have one, else the field's default."""
        data = {**cls.LEGACY_DEFAULTS, **{cls.RENAMED_KEYS.get(k, k): v for k, v in data.items()}}
        known = {f.name: f for f in fields(cls)}  # type: ignore[arg-type]
        unknown = set(data) - set(known)
        if unknown:
            raise ValueError(f"unknown {cls.__name__} keys: {sorted(unknown)}")
        kwargs = {}
        for name, value in data.items():
            f = known[name]
            default = f.default if f.default is not MISSING else None
            kwargs[name] = _restore(value, default)
        return cls(**kwargs)
