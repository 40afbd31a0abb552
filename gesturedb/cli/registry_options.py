"""argparse options whose choices and help come from a registry, read only when a command needs them.

Building `gesturedb`'s parser imports no registry module: the dataset recipes import numpy and scipy (a
second), which `gesturedb sql` or `gesturedb --help` should not wait for. The registry is asked when a value
of the option is checked or the command's help is written, so whatever it holds then is offered.
"""
from __future__ import annotations

import argparse
from collections.abc import Callable, Iterator, Sequence


class RegistryChoices:
    """argparse `choices` that ask a registry for its names on every use (`in`, iteration), never before."""

    def __init__(self, names: Callable[[], Sequence[str]]) -> None:
        self._names = names

    def __contains__(self, value: object) -> bool:
        return value in self._names()

    def __iter__(self) -> Iterator[str]:
        return iter(self._names())


class RegistryOption(argparse.Action):
    """`--option NAME`: one of a registry's names (`names`), with the help text `describe` writes from it.

    Given as `p.add_argument(flag, action=RegistryOption, names=..., describe=...)`; a metavar is needed,
    because argparse otherwise lists the choices (reads the registry) as the option is added."""

    def __init__(self, option_strings: list[str], dest: str, names: Callable[[], Sequence[str]],
                 describe: Callable[[], str], metavar: str = "NAME", **kwargs) -> None:
        if kwargs.get("help") is not None:
            raise ValueError("a RegistryOption's help is `describe`'s, not a fixed text")
        self._describe = describe
        super().__init__(option_strings, dest, choices=RegistryChoices(names), metavar=metavar, **kwargs)

    @property
    def help(self) -> str:
        """The registry's text, written now; a % in it stays one (argparse fills in %(default)s and the like)."""
        return self._describe().replace("%", "%%")

    @help.setter
    def help(self, _text: str | None) -> None:
        pass  # argparse's Action.__init__ sets it; the text is always `describe`'s

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        setattr(namespace, self.dest, values)
