"""The gesturedb command line: help texts, sql output and clear errors."""
from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys

import pytest

from gesturedb.cli import build_parser, main
from pipeline.demo.corpus import DemoTake, write_demo_corpus


def test_every_subcommand_explains_itself():
    parser = build_parser()
    text = parser.format_help()
    for cmd in ("ingest", "demo", "sql", "schedule"):
        assert cmd in text
    sub = {a.dest: a for a in parser._actions}["command"].choices
    assert "--split-rule" in sub["ingest"].format_help() and "qpgesture" in sub["ingest"].format_help()
    assert "--rotation-convention" in sub["ingest"].format_help()
    assert "--cron" in sub["schedule"].format_help() and "prefect server start" in sub["schedule"].format_help()


def _parsers(parser, name="gesturedb"):
    """Every parser and subparser with its command path."""
    yield name, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub_name, sub in action.choices.items():
                yield from _parsers(sub, f"{name} {sub_name}")


def test_every_option_and_argument_has_help_text():
    missing = [f"{name} {a.option_strings or a.dest}" for name, p in _parsers(build_parser()) for a in p._actions
               if not isinstance(a, (argparse._HelpAction, argparse._SubParsersAction)) and not (a.help or "").strip()]
    assert missing == []


def test_sql_help_lists_every_table_and_view():
    from schemas import TABLES
    from warehouse.views import VIEWS

    sub = {a.dest: a for a in build_parser()._actions}["command"].choices
    text = " ".join(sub["sql"].format_help().split())  # argparse wraps lines
    listed = {name.strip(" .") for part in text.split("Tables: ")[1].split(". What")[0].split("Ready views: ")
              for name in part.split(", ")}
    assert {"poses", "gesture_codes", "generations", "column_docs", "alignment", "code_histogram"} <= listed
    assert set(TABLES) | set(VIEWS) <= listed
    assert "column_docs WHERE object_name" in text


def test_console_script_runs():
    exe = shutil.which("gesturedb") or [sys.executable, "-m", "gesturedb.cli"]
    cmd = [exe, "--help"] if isinstance(exe, str) else [*exe, "--help"]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and "gesturedb" in out.stdout


@pytest.fixture(scope="module")
def small_warehouse(tmp_path_factory, prefect_harness):
    root = tmp_path_factory.mktemp("cli")
    write_demo_corpus(root / "src", (DemoTake("2_scott_0_1_1", 2, 4.0, 1), DemoTake("10_kieks_0_9_9", 10, 4.0, 2)))
    assert main(["ingest", str(root / "src"), "--warehouse", str(root / "wh"), "--quiet", "--speakers", "10"]) == 0
    return root


def test_ingest_speakers_filter_and_sql_formats(small_warehouse, capsys):
    wh = str(small_warehouse / "wh")
    capsys.readouterr()
    assert main(["sql", "--warehouse", wh, "--format", "json", "SELECT take_id, fps FROM takes"]) == 0
    assert json.loads(capsys.readouterr().out) == [{"take_id": "10_kieks_0_9_9", "fps": 60}]
    assert main(["sql", "--warehouse", wh, "--format", "csv", "SELECT split, takes FROM split_minutes"]) == 0
    assert capsys.readouterr().out.splitlines() == ['"split","takes"', '"train",1']
    assert main(["sql", "--warehouse", wh, "SELECT speaker_id, speaker_name FROM takes"]) == 0
    assert "kieks" in capsys.readouterr().out


def test_sql_errors_are_one_clear_line(small_warehouse, tmp_path, capsys):
    assert main(["sql", "--warehouse", str(small_warehouse / "wh"), "SELECT * FROM no_such_table"]) == 2
    assert "no_such_table" in capsys.readouterr().err
    assert main(["sql", "--warehouse", str(tmp_path / "empty"), "SELECT 1"]) == 2
    assert "gesturedb ingest" in capsys.readouterr().err
    # the catalog is opened read-only: the user's SQL cannot change it
    assert main(["sql", "--warehouse", str(small_warehouse / "wh"), "DROP VIEW takes"]) == 2
    capsys.readouterr()
    # one statement: two would print only the second's result
    assert main(["sql", "--warehouse", str(small_warehouse / "wh"), "SELECT 1; SELECT 2"]) == 2
    err = capsys.readouterr().err
    assert "holds 2 SQL statements" in err and err.count("\n") == 1
    assert main(["sql", "--warehouse", str(small_warehouse / "wh"), "SELECT 41 + 1 AS n;", "--format", "csv"]) == 0
    assert capsys.readouterr().out.split() == ['"n"', "42"]


def test_ingest_of_a_missing_folder_says_so(tmp_path, capsys, prefect_harness):
    assert main(["ingest", str(tmp_path / "nope"), "--warehouse", str(tmp_path / "wh")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_bad_speaker_list_is_refused(capsys):
    with pytest.raises(SystemExit):
        main(["ingest", "x", "--warehouse", "y", "--speakers", "two"])
    assert "--speakers" in capsys.readouterr().err


def test_schedule_builds_a_cron_deployment_of_ingest():
    from flows.schedule import ingest_deployment

    dep = ingest_deployment("/data/beat", "/wh", "*/30 * * * *", speakers=[2, 10], split_rule="qpgesture",
                            maintain_keep_days=7.0)
    assert dep.name == "ingest-data-beat"
    assert [s.schedule.cron for s in dep.schedules] == ["*/30 * * * *"]
    assert dep.parameters == {"source": "/data/beat", "warehouse": "/wh", "speakers": [2, 10],
                              "split_rule": "qpgesture", "maintain_keep_days": 7.0}
    assert dep.flow_name == "ingest"


def test_a_table_too_wide_to_print_says_how_to_see_every_column(small_warehouse, capsys):
    wh = str(small_warehouse / "wh")
    assert main(["report", "alignment", "--warehouse", wh, "--no-plot"]) == 0
    out = capsys.readouterr().out
    assert "18 columns; some are left out above to fit 200 characters: --format csv" in out
    assert main(["report", "alignment", "--warehouse", wh, "--no-plot", "--format", "csv"]) == 0
    header = capsys.readouterr().out.splitlines()[0].split(",")
    assert len(header) == 18 and "some are left out" not in header[-1]
    assert main(["sql", "--warehouse", wh, "SELECT 1 AS n"]) == 0  # a narrow table: no note
    assert "left out" not in capsys.readouterr().out
