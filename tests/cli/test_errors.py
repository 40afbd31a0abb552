"""Bad arguments: every command refuses them before any flow starts, in one line on stderr, exit 2."""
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


@pytest.fixture(scope="module")
def refusals(places) -> list[subprocess.CompletedProcess]:
    """Every case's command, run as fresh processes a few at a time (each is mostly Python starting up)."""
    with ThreadPoolExecutor(max_workers=max(2, os.cpu_count() or 2)) as pool:
        return list(pool.map(lambda case: gesturedb(*[a.format(**places) for a in case[1]]), CASES))


@pytest.mark.parametrize("case", range(len(CASES)), ids=[f"{c[0].replace(' ', '-')}-{i}" for i, c in enumerate(CASES)])
def test_a_bad_argument_is_one_line_on_stderr(places, refusals, case):
    command, _, names = CASES[case]
    out = refusals[case]
    assert out.returncode == 2, out
    lines = out.stderr.splitlines()
    assert len(lines) == 1, out.stderr
    assert lines[0].startswith(f"gesturedb {command}: "), lines[0]
    for name in names:
        assert name.format(**places) in lines[0], lines[0]
    assert "Traceback" not in out.stdout + out.stderr
    # refused before any flow ran: nothing was created where the ingest would have written
    assert not (Path(places["tmp"]) / "wh").exists() and not (Path(places["tmp"]) / "demo").exists()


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
