"""Bad arguments: every command refuses them before any flow starts, in one line on stderr, exit 2.

Every case runs in-process through `gesturedb.cli.main` (what the console script calls); a few also run as real
`gesturedb` processes, for the exit status and the whole stderr of a process as a user starts it.
"""
from __future__ import annotations

import logging
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "PREFECT_SERVER_ANALYTICS_ENABLED": "false", "DO_NOT_TRACK": "1",
       "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))}


def gesturedb(*argv: str, timeout: float = 120) -> subprocess.CompletedProcess:
    """The real command in a fresh process, as a user runs it."""
    return subprocess.run([sys.executable, "-m", "gesturedb.cli", *argv], capture_output=True, text=True,
                          timeout=timeout, env=ENV, cwd=REPO)


def gesturedb_timed_imports(*argv: str) -> tuple[subprocess.CompletedProcess, set[str]]:
    """`gesturedb(*argv)` with Python's import timings on: the result (stderr without them) and the top-level
    packages the process imported."""
    proc = subprocess.run([sys.executable, "-m", "gesturedb.cli", *argv], capture_output=True, text=True,
                          timeout=120, env={**ENV, "PYTHONPROFILEIMPORTTIME": "1"}, cwd=REPO, check=False)
    timings = [line for line in proc.stderr.splitlines() if line.startswith("import time:")]
    proc.stderr = "".join(f"{line}\n" for line in proc.stderr.splitlines() if not line.startswith("import time:"))
    return proc, {line.split("|")[-1].strip().split(".")[0] for line in timings[1:]}


@pytest.fixture(scope="module")
def places(tmp_path_factory, encoded_warehouse) -> dict[str, str]:
    """Paths the cases name: an empty but valid warehouse, the encoded one, a text file, a WAV, a plain file."""
    import soundfile as sf

    from warehouse.catalog import build_catalog
    from warehouse.store import Warehouse

    tmp = tmp_path_factory.mktemp("bad_args")
    build_catalog(Warehouse(tmp / "empty"))  # catalog.sqlite and no takes: a warehouse that holds nothing
    (tmp / "old").mkdir()
    (tmp / "old" / "catalog.duckdb").write_bytes(b"")  # a warehouse of the layout before DuckLake
    (tmp / "notes.txt").write_text("these are my talking points\n")
    (tmp / "plain").write_bytes(b"x")
    t = np.arange(16000) / 16000
    sf.write(tmp / "speech.wav", (0.3 * np.sin(2 * np.pi * 220 * t)).astype(np.float32), 16000)
    return {"tmp": str(tmp), "empty": str(tmp / "empty"), "encoded": str(encoded_warehouse[1].root),
            "notes": str(tmp / "notes.txt"), "wav": str(tmp / "speech.wav"), "file": str(tmp / "plain"),
            "old": str(tmp / "old")}


# (command as the error line names it, argv, what the line must mention); {name} is a path from `places`.
CASES = [
    ("ingest", ["ingest", "{tmp}/missing", "--warehouse", "{tmp}/wh"], ["{tmp}/missing", "does not exist"]),
    ("ingest", ["ingest", "{tmp}", "--warehouse", "{tmp}/wh", "--workers", "-1"], ["--workers", "not -1"]),
    ("ingest", ["ingest", "{tmp}", "--warehouse", "{file}"], ["{file}"]),
    ("demo", ["demo", "--warehouse", "{tmp}/demo", "--takes", "1"], ["--takes", "not 1"]),
    ("demo", ["demo", "--warehouse", "{tmp}/demo", "--seconds", "0.5"], ["--seconds", "not 0.5"]),
    ("train", ["train", "--warehouse", "{empty}", "--kind", "bogus"], ["bogus"]),
    ("train", ["train", "--warehouse", "{empty}", "--steps", "0"], ["--steps", "not 0"]),
    ("train", ["train", "--warehouse", "{empty}", "--vqwav2vec", "{tmp}/vq-wav2vec.pt"], ["{tmp}/vq-wav2vec.pt"]),
    ("train", ["train", "--warehouse", "{encoded}", "--split", "nosuchsplit"], ["'nosuchsplit'"]),
    ("encode", ["encode", "--warehouse", "{tmp}/nowhere"], ["{tmp}/nowhere", "gesturedb ingest"]),
    ("encode", ["encode", "--warehouse", "{encoded}", "--encoder", "vq-000000000000"], ["vq-000000000000"]),
    ("stats codes", ["stats", "codes", "--warehouse", "{empty}", "--speaker", "2", "--top", "0"], ["--top", "not 0"]),
    ("stats code", ["stats", "code", "-3", "--warehouse", "{empty}"], ["code", "not -3"]),
    ("stats usage", ["stats", "usage", "--warehouse", "{file}"], ["{file}"]),
    ("generate", ["generate", "--warehouse", "{encoded}", "--audio", "{notes}", "--speaker", "2"],
     ["{notes}", "audio format"]),
    ("generate", ["generate", "--warehouse", "{encoded}", "--audio", "{wav}", "--textgrid", "{notes}",
                  "--speaker", "2"], ["{notes}"]),
    ("generate", ["generate", "--warehouse", "{encoded}", "--audio", "{wav}", "--speaker", "99"], ["speaker(s) 99"]),
    ("generate", ["generate", "--warehouse", "{empty}", "--audio", "{wav}", "--speaker", "2",
                  "--substitute", "318-260"], ["318-260"]),
    ("evaluate", ["evaluate", "--warehouse", "{empty}", "--max-seconds", "0"], ["--max-seconds", "not 0.0"]),
    ("evaluate", ["evaluate", "--warehouse", "{encoded}", "--speakers", "77"], ["speaker(s) 77", "'test'"]),
    ("sql", ["sql", "--warehouse", "{tmp}", "SELECT 1"], ["{tmp}", "no warehouse", "catalog.sqlite"]),
    ("sql", ["sql", "--warehouse", "{empty}", "SELECT * FROM no_such_table"], ["no_such_table"]),
    ("schedule", ["schedule", "{tmp}/missing", "--warehouse", "{tmp}/wh", "--cron", "*/30 * * * *"],
     ["{tmp}/missing"]),
    ("schedule", ["schedule", "{tmp}", "--warehouse", "{tmp}/wh", "--cron", "every tuesday"], ["every tuesday"]),
    ("sql", ["sql", "--warehouse", "{old}", "SELECT 1"], ["{old}", "earlier layout", "into a new folder"]),
    ("sql", ["sql", "--warehouse", "{empty}", "--snapshot", "99999", "SELECT 1"], ["snapshot 99999"]),
    ("snapshots", ["snapshots", "--warehouse", "{tmp}/nowhere"], ["{tmp}/nowhere", "gesturedb ingest"]),
    ("maintain", ["maintain", "--warehouse", "{empty}", "--keep-days", "-1"], ["--keep-days", "not -1"]),
    ("maintain", ["maintain", "--warehouse", "{file}"], ["{file}"]),
    ("train", ["train", "--warehouse", "{empty}", "--snapshot", "99999"], ["snapshot 99999"]),
    ("ingest", ["ingest", "{tmp}", "--warehouse", "{tmp}/wh", "--runner", "dask-local:0"],
     ["--runner 'dask-local:0'", "dask://HOST:PORT"]),
    ("encode", ["encode", "--warehouse", "{encoded}", "--runner", "processes"], ["--runner 'processes'"]),
    ("ingest", ["ingest", "{tmp}", "--warehouse", "{tmp}/wh", "--catalog", "mysql://db/x"],
     ["--catalog 'mysql://db/x'", "postgresql://"]),
    ("ingest", ["ingest", "{tmp}", "--warehouse", "{tmp}/wh", "--catalog", "postgresql://me:pw@db:5432"],
     ["names no database", "me:***@db"]),
    ("demo", ["demo", "--warehouse", "{tmp}/demo", "--data", "s3:///prefix"], ["names no bucket"]),
    ("ingest", ["ingest", "{tmp}", "--warehouse", "{empty}", "--data", "s3://bucket/x"],
     ["{empty}", "leave them out, or give a new --warehouse"]),
]


def _argv(case: int, places: dict[str, str]) -> list[str]:
    return [a.format(**places) for a in CASES[case][1]]


def _check_refusal(case: int, places: dict[str, str], code: int, out: str, err: str) -> None:
    """Exit 2, one line on stderr naming the command and what the case says, no traceback, nothing created."""
    command, _, names = CASES[case]
    assert code == 2, (code, out, err)
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"gesturedb {command}: "), lines[0]
    for name in names:
        assert name.format(**places) in lines[0], lines[0]
    assert "Traceback" not in out + err
    # refused before any flow ran: nothing was created where the ingest would have written
    assert not (Path(places["tmp"]) / "wh").exists() and not (Path(places["tmp"]) / "demo").exists()


CASE_IDS = [f"{c[0].replace(' ', '-')}-{i}" for i, c in enumerate(CASES)]


@pytest.mark.parametrize("case", range(len(CASES)), ids=CASE_IDS)
def test_a_bad_argument_is_one_line_on_stderr(places, case, capfd):
    """Every case in-process, through the console script's entry point (`gesturedb.cli.main`).

    capfd, not capsys: a line written to the process's stderr by anything (a logging handler holding the
    real stream, a library printing at the C level) counts against the one line too."""
    from gesturedb.cli import main

    capfd.readouterr()
    code = main(_argv(case, places))
    out, err = capfd.readouterr()
    _check_refusal(case, places, code, out, err)


# The few cases that need a real process, as a user runs the console script: its exit status, and stderr as a
# whole (whatever Python, Prefect or torch might print when they load, or at exit). One refused before anything
# heavy loads (ingest: a missing source folder, without Prefect or torch), one refused after reading the encoded
# warehouse's catalog (generate: a speaker it has no takes of), one refused with torch loaded (evaluate: a
# speaker with no test takes); `--debug` below is the fourth process.
PROCESS_CASES = [0, 16, 19]


@pytest.fixture(scope="module")
def refusals(places) -> dict[int, tuple[subprocess.CompletedProcess, set[str]]]:
    """The PROCESS_CASES' commands, run as fresh processes side by side (each is mostly Python starting up)."""
    with ThreadPoolExecutor(max_workers=len(PROCESS_CASES)) as pool:
        runs = pool.map(lambda case: gesturedb_timed_imports(*_argv(case, places)), PROCESS_CASES)
        return dict(zip(PROCESS_CASES, runs))


@pytest.mark.slow
@pytest.mark.parametrize("case", PROCESS_CASES, ids=[CASE_IDS[i] for i in PROCESS_CASES])
def test_a_bad_argument_is_one_line_on_stderr_of_a_real_process(places, refusals, case):
    out, packages = refusals[case]
    _check_refusal(case, places, out.returncode, out.stdout, out.stderr)
    assert packages  # the import timings were read
    if CASES[case][0] == "ingest":  # a source folder that is not there: refused before the flow machinery loads
        assert not packages & {"prefect", "torch", "librosa", "sentence_transformers"}, packages


def test_the_process_cases_are_what_their_comment_says():
    assert [CASES[i][0] for i in PROCESS_CASES] == ["ingest", "generate", "evaluate"]
    assert "99" in CASES[16][1] and "77" in CASES[19][1]


def test_debug_shows_the_traceback(places):
    out = gesturedb("--debug", "generate", "--warehouse", places["encoded"], "--audio", places["notes"],
                    "--speaker", "2")
    assert out.returncode != 0
    assert "Traceback (most recent call last)" in out.stderr
    assert "pipeline.errors.AudioError" in out.stderr and places["notes"] in out.stderr


def test_prefect_logs_of_user_errors_are_dropped_but_not_others():
    from gesturedb.cli import _HideUserErrorTracebacks
    from pipeline.errors import TextGridError

    def record(exc: BaseException) -> logging.LogRecord:
        return logging.LogRecord("prefect.flow_runs", logging.ERROR, __file__, 1, "Encountered exception", (),
                                 (type(exc), exc, None))

    keep = _HideUserErrorTracebacks().filter
    assert not keep(record(TextGridError("a.TextGrid", "bad")))
    assert not keep(record(ValueError("no takes")))
    assert keep(record(RuntimeError("a bug"))) and keep(record(KeyError("x")))
    assert keep(logging.LogRecord("prefect.flow_runs", logging.INFO, __file__, 1, "Finished", (), None))
