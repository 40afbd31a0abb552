"""Command start-up, as a user meets it: real `gesturedb` processes without the session's PREFECT_API_URL.

A bad argument is refused before Prefect is even imported; a flow command reuses the PREFECT_HOME's shared
API server (flows/server.py) instead of starting a temporary one, and prints no Prefect noise.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pipeline.demo.corpus import DemoTake, write_demo_corpus

# wall-clock bounds: after the session's background work (the Prefect test server's start, the encoded build)
pytestmark = pytest.mark.timed
REPO = Path(__file__).resolve().parents[2]
NOISE = ("Traceback", "EventsWorker", "Error flushing", "CancelledError", "Loading weights", "Still processing")


def user_env() -> dict[str, str]:
    """The environment of a user's shell: none of the test session's Prefect server, imports timed."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_") or k == "PREFECT_HOME"}
    return {**env, "PREFECT_SERVER_ANALYTICS_ENABLED": "false", "DO_NOT_TRACK": "1", "PYTHONPROFILEIMPORTTIME": "1",
            "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))}


def gesturedb(env: dict[str, str], *argv: str) -> tuple[subprocess.CompletedProcess, float, dict[str, float]]:
    """Run the command: its result (stderr without the import timings), its wall seconds, and the seconds
    each module took to import, with "" for all the top-level imports together."""
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "gesturedb.cli", *argv], capture_output=True, text=True,
                          timeout=180, env=env, cwd=REPO)
    wall = time.perf_counter() - t0
    imports, rest = {"": 0.0}, []
    for line in proc.stderr.splitlines():
        if not line.startswith("import time:"):
            rest.append(line)
            continue
        fields = line.removeprefix("import time:").split("|")
        if len(fields) != 3 or not fields[1].strip().isdigit():
            continue  # the header line
        seconds = int(fields[1]) / 1e6
        imports[fields[2].strip()] = seconds
        if not fields[2][1:].startswith(" "):  # nested imports are indented below the one that made them
            imports[""] += seconds
    proc.stderr = "\n".join(rest)
    return proc, wall, imports


@pytest.fixture(scope="module")
def ingested(tmp_path_factory):
    """A one-take corpus, ingested by a command that finds the user's shared server or starts it.

    The user's PREFECT_HOME, not a new one: a new one's database takes half a minute to create on a loaded
    machine, once. The server stays for the next commands and stops by itself when idle."""
    root = tmp_path_factory.mktemp("startup")
    write_demo_corpus(root / "src", (DemoTake("2_scott_0_1_1", 2, 4.0, 1),))
    proc, _, _ = gesturedb(user_env(), "ingest", str(root / "src"), "--warehouse", str(root / "wh"))
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.splitlines()[0].startswith("[1/1] ok      2_scott_0_1_1"), proc.stderr
    assert [line for line in proc.stderr.splitlines() if any(n in line for n in NOISE)] == []
    return root


def test_a_folder_of_another_dataset_is_refused_in_a_second_without_prefect(tmp_path):
    write_demo_corpus(tmp_path / "beat", (DemoTake("2_scott_0_1_1", 2, 2.0, 1),))  # a BEAT folder
    argv = ["ingest", "--dataset", "genea2023", str(tmp_path / "beat"), "--warehouse", str(tmp_path / "wh")]
    for _ in range(2):  # a second try rides out a moment of load from other work on the machine
        proc, wall, imports = gesturedb(user_env(), *argv)
        if wall < 3.0:
            break
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == [(f"gesturedb ingest: {tmp_path / 'beat'}: not a GENEA 2023 folder "
                                         f"(no trn, val, tst folders in it); it looks like a BEAT v0.2.1 folder: "
                                         f"give --dataset beat, or leave --dataset out")]
    assert not [m for m in imports if m.split(".")[0] in ("prefect", "torch", "librosa", "sentence_transformers")]
    assert imports[""] > 0.1  # the timings were read
    assert wall < 3.0, f"{wall:.2f} s to refuse a bad --dataset (imports {imports['']:.2f} s)"
    assert not (tmp_path / "wh").exists()


def _snapshot_ids(wh: Path) -> list[int]:
    from warehouse.lake import snapshots
    from warehouse.store import Warehouse

    store = Warehouse(wh)
    try:
        return snapshots(store.connection()).column("snapshot_id").to_pylist()
    finally:
        store.close()


@pytest.mark.slow
def test_a_no_op_reingest_is_settled_in_a_second_without_prefect(ingested):
    before = _snapshot_ids(ingested / "wh")
    argv = ["ingest", str(ingested / "src"), "--warehouse", str(ingested / "wh")]
    for _ in range(2):  # a second try rides out a moment of load from other work on the machine
        proc, wall, imports = gesturedb(user_env(), *argv)
        if wall < 3.0:
            break
    assert proc.returncode == 0, proc.stderr
    lines = proc.stderr.splitlines()
    assert lines[0].startswith("[1/1] skipped 2_scott_0_1_1") and "unchanged" in lines[0]
    assert lines[1].startswith("ingest: 1 takes: 0 ok, 1 skipped, 0 failed") and "no flow run" in lines[1]
    assert len(lines) == 2 and proc.stdout == "", proc.stderr
    # every take's commit id was found stored: no flow, no Prefect, and the lake as it was (no snapshot)
    assert not [m for m in imports if m.split(".")[0] in ("prefect", "torch", "librosa", "sentence_transformers")]
    assert _snapshot_ids(ingested / "wh") == before
    assert wall < 3.0, f"{wall:.2f} s for a no-op ingest (imports {imports['']:.2f} s)"


@pytest.mark.slow
def test_a_changed_take_is_ingested_by_the_flow_on_the_shared_server_quietly(ingested):
    state = Path(os.environ.get("PREFECT_HOME", "~/.prefect")).expanduser() / "gesturedb-server" / "server.json"
    server = json.loads(state.read_text())
    write_demo_corpus(ingested / "src", (DemoTake("2_scott_0_1_1", 2, 4.0, 2),))  # new motion and audio
    proc, wall, imports = gesturedb(user_env(), "ingest", str(ingested / "src"), "--warehouse",
                                    str(ingested / "wh"))
    assert proc.returncode == 0, proc.stderr
    lines = proc.stderr.splitlines()
    assert lines[0].startswith("[1/1] ok      2_scott_0_1_1"), proc.stderr
    assert lines[1].startswith("ingest: 1 takes: 1 ok, 0 skipped, 0 failed") and "no flow run" not in lines[1]
    assert [line for line in lines + proc.stdout.splitlines() if any(n in line for n in NOISE)] == []
    assert len(lines) == 2, proc.stderr
    # The run used the server the first command started: no temporary server, no server code in this process.
    assert json.loads(state.read_text())["pid"] == server["pid"]
    assert "prefect" in imports and "prefect.server.api.server" not in imports
    # Its time is its imports (Prefect, numpy, pyarrow: 2-3 s on an idle machine) plus the flow's own
    # second or two. A temporary server per command, the behaviour this replaces, added the server's import
    # and its subprocess's start (8-12 s here, 15-18 s in all). The bound scales with this process's own
    # import time so that a loaded machine does not fail it; 8 s is the floor on an idle one.
    bound = max(8.0, 2.5 * imports[""])
    assert wall < bound, f"{wall:.2f} s for a changed take's ingest (imports {imports['']:.2f} s)"
