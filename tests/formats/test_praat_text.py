"""pipeline/formats/praat_text.py: Praat text as numbers, strings and flags; decoration is skipped."""
from __future__ import annotations

import re

import pytest

from pipeline.errors import TextGridError
from pipeline.formats.praat_text import PraatTokens


def test_tokens_keep_numbers_strings_and_flags_only():
    tok = PraatTokens('xmin = 0\nxmax = 2.5e1 ! a comment\ntiers? <exists>\ntext = "say ""hi"""\n', "t")
    assert tok.kinds == "nnfs"
    assert (tok.number("xmin"), tok.number("xmax"), tok.take("f", "flag"), tok.string("text")) == \
        (0.0, 25.0, "exists", 'say "hi"')
    assert PraatTokens("1 2 \"a\" 3 4 \"b\" 5", "t").run(re.compile(r"(?:nns)*"), 3) == 2


def test_errors_name_the_line():
    with pytest.raises(TextGridError, match="t:2: unterminated quoted string"):
        PraatTokens('xmin = 0\ntext = "open', "t")
    tok = PraatTokens("size = 1.5", "t")
    with pytest.raises(TextGridError, match="non-negative integer"):
        tok.count("size")
    with pytest.raises(TextGridError, match="expected name"):
        PraatTokens("3", "t").string("name")
