"""Praat's text files as a token stream: numbers, quoted strings and <flags>, with their offsets for errors."""
from __future__ import annotations

import re
from typing import NoReturn

from pipeline.errors import TextGridError

# Praat's text reader only looks at numbers, quoted strings and <flags>; everything else
# ("xmin =", "intervals [3]:", "item []:") is decoration, so long and short formats
# collapse to the same token stream.
_TOKEN = re.compile(
    r"""
    "(?P<s>(?:[^"]|"")*)"                             # string; "" is an escaped quote
  | (?P<n>[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)(?![\w.])
  | <(?P<f>exists|absent)>
  | (?P<q>")                                          # a quote never closed
  | (?P<bad>[-+.\d][\w.+-]*)                          # digits that are not a number
  | ![^\n]*                                           # comment to end of line
  | [A-Za-z_][\w?]*                                   # keys such as xmin, tiers?, intervals
  | \[\s*\d*\s*\]                                     # indices such as [1], []
  | \S                                                # '=', ':' and other punctuation
    """,
    re.VERBOSE,
)
_KIND_NAMES = {"s": "a quoted string", "n": "a number", "f": "<exists>/<absent>"}


class PraatTokens:
    """Cursor over the token stream: kinds as one string ('s', 'n', 'f'), raw values, offsets."""

    def __init__(self, text: str, source: str):
        self.text = text
        self.source = source
        kinds: list[str] = []
        values: list[str] = []
        offsets: list[int] = []
        for m in _TOKEN.finditer(text):
            kind = m.lastgroup
            if kind is None:
                continue
            if kind == "q":
                self.fail("unterminated quoted string", m.start())
            if kind == "bad":
                self.fail(f"malformed number {m.group(kind)!r}", m.start())
            kinds.append(kind)
            values.append(m.group(kind))
            offsets.append(m.start())
        self.kinds = "".join(kinds)
        self.values = values
        self.offsets = offsets
        self.i = 0

    def line_of(self, offset: int) -> int:
        """1-based line number of a character offset."""
        return self.text.count("\n", 0, offset) + 1

    def fail(self, message: str, offset: int | None = None) -> NoReturn:
        """Raise TextGridError at `offset` (default: the current token)."""
        if offset is None:
            offset = self.offsets[self.i] if self.i < len(self.offsets) else len(self.text)
        raise TextGridError(self.source, message, line=self.line_of(offset))

    def take(self, kind: str, what: str) -> str:
        """Consume one token of `kind`, naming `what` was expected if it is not there."""
        if self.i >= len(self.kinds):
            self.fail(f"file ends where {what} ({_KIND_NAMES[kind]}) was expected")
        if self.kinds[self.i] != kind:
            found = self.values[self.i]
            self.fail(f"expected {what} ({_KIND_NAMES[kind]}), found {found!r}")
        self.i += 1
        return self.values[self.i - 1]

    def number(self, what: str) -> float:
        """Consume a number."""
        return float(self.take("n", what))

    def string(self, what: str) -> str:
        """Consume a quoted string, undoing the doubled-quote escape."""
        return self.take("s", what).replace('""', '"')

    def count(self, what: str) -> int:
        """Consume a non-negative integer count."""
        value = self.number(what)
        if value < 0 or not value.is_integer():
            self.i -= 1
            self.fail(f"{what} must be a non-negative integer, found {value:g}")
        return int(value)

    def run(self, pattern: re.Pattern[str], width: int) -> int:
        """How many records of `width` tokens matching `pattern` follow the cursor."""
        return (pattern.match(self.kinds, self.i).end() - self.i) // width
