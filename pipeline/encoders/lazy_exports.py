"""A package's public names, each imported from its submodule on first use (PEP 562 module `__getattr__`).

The encoder packages re-export their submodules' names, but the registry imports only their `kind` modules to
learn names and groups: without this, asking which encoders exist (every `generate`, the search database's
load, `--kind` checks) would import torch.
"""
from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any


def lazy_exports(package: str, exports: dict[str, str]) -> Callable[[str], Any]:
    """The `__getattr__` of `package`: name -> the attribute of `package.<exports[name]>`, imported when asked."""
    def __getattr__(name: str) -> Any:
        module = exports.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        return getattr(importlib.import_module(module if "." in module else f"{package}.{module}"), name)

    return __getattr__
