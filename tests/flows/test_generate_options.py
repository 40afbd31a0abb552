"""Generate's search options: --released, --tie-rank and the single switches, and what generate reports."""
from __future__ import annotations

import argparse
import dataclasses

import numpy as np
import pytest

from flows.generate import make_options, search_notes
from gesturedb.cli.generate import add_parser, search_choices
from pipeline.demo.synthetic_search import synthetic_database, synthetic_query
from pipeline.search.choices import released_values
from pipeline.search.options import SearchChoices
from pipeline.search.qpgesture import search
from warehouse.search_db import LoadedDatabase


@pytest.fixture(scope="module")
def loaded() -> LoadedDatabase:
    """A small synthetic database dressed as a loaded one: 4 windows of two takes."""
    db = synthetic_database(4, n_codes=16, seed=3, text_dim=16)
    return LoadedDatabase(db, None, [2], "train", np.array(["a", "a", "b", "b"], dtype=object), np.arange(4),
                          np.array(["neutral"] * 4, dtype=object))


def parse(*argv: str) -> argparse.Namespace:
    """`gesturedb generate` arguments."""
    parser = argparse.ArgumentParser()
    add_parser(parser.add_subparsers(), "generate")
    return parser.parse_args(["generate", "--warehouse", "w", "--audio", "a.wav", "--speaker", "2", *argv])


def test_defaults_are_ours(loaded):
    opts = make_options(loaded, search_choices(parse()))
    assert opts.released_differences() == {} and opts.tie_rank == "min" and opts.seed == 0
    assert opts.mode == "full"


def test_released_with_one_switch_back(loaded):
    args = parse("--released", "--step-grid", "global", "--exclude-take", "b", "--mode", "audio_only")
    opts = make_options(loaded, search_choices(args), exclude_takes=["b"])
    assert opts.released_differences() == {k: v for k, v in released_values().items() if k != "step_grid"}
    assert opts.step_grid == "global" and opts.seed == 123456 and opts.mode == "audio_only"
    assert opts.window_mask.tolist() == [True, True, False, False]
    opts = make_options(loaded, search_choices(parse("--tie-rank", "average", "--tail", "drop", "--seed", "5")))
    assert opts.released_differences() == {"tail": "drop"} and opts.tie_rank == "average" and opts.seed == 5
    with pytest.raises(ValueError, match="unknown search choices"):
        SearchChoices(given={"grid": "global"})


def test_notes_say_what_ran_the_dropped_tail_and_the_ties(loaded):
    query = synthetic_query(9.0, seed=1, text_dim=16)
    no_text = dataclasses.replace(query, text=None)
    notes = search_notes(search(loaded.db, no_text, make_options(loaded)), "full", query.n_codes)
    assert notes[0].startswith("mode full ran as audio_only") and notes[-1].startswith("ties (min ranks)")
    dropped = search(loaded.db, query, make_options(loaded, SearchChoices(released=True, seed=1)))
    notes = search_notes(dropped, "full", query.n_codes)
    assert len(dropped.codes) == 60 and any("7 codes after the last whole 4 s window" in n for n in notes)
    assert notes[-1].startswith("ties (argsort ranks)")


def test_notes_say_where_the_released_code_would_emit_nothing():
    from pipeline.search.options import SearchOptions
    from tests.search.test_released import missing_codes

    db, query = missing_codes(2, n_codes=8, n_missing=4)
    result = search(db, query, SearchOptions.released(seed=1, mode="audio_only"))
    skipped = int(result.skipped_unpositioned.sum())
    assert skipped and f"{skipped} of 16 steps ranked a code with no usable database position first" in \
        search_notes(result, "audio_only", query.n_codes)[-1]
