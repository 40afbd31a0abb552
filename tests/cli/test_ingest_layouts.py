"""`gesturedb ingest` on folders that are not what they claim to be, or hold no takes, or hold files that are not
takes: refused in one line before Prefect starts and before a warehouse exists, or landed with what was lost.

Each refusal runs in-process through `gesturedb.cli.main` (what the console script calls); all of them also run
side by side as real `gesturedb` processes (the slow tier), for the exit status, stderr as a whole, and what
the process imported before it refused (neither Prefect nor torch)."""
from __future__ import annotations

import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from gesturedb.cli import main
from pipeline.demo.corpus import DemoTake, write_demo_corpus
from tests.datasets.layouts import write_zeggs
from warehouse.catalog import query
from warehouse.store import Warehouse

REPO = Path(__file__).resolve().parents[2]


def gesturedb(*argv: str) -> tuple[subprocess.CompletedProcess, set[str]]:
    """The real command in a fresh process: its result (stderr without import timings) and the top-level
    packages it imported."""
    env = {**os.environ, "PREFECT_SERVER_ANALYTICS_ENABLED": "false", "DO_NOT_TRACK": "1",
           "PYTHONPROFILEIMPORTTIME": "1",
           "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))}
    proc = subprocess.run([sys.executable, "-m", "gesturedb.cli", *argv], capture_output=True, text=True,
                          timeout=120, env=env, cwd=REPO, check=False)
    timings = [line for line in proc.stderr.splitlines() if line.startswith("import time:")]
    proc.stderr = "\n".join(line for line in proc.stderr.splitlines() if not line.startswith("import time:"))
    packages = {line.split("|")[-1].strip().split(".")[0] for line in timings[1:]}
    return proc, packages


@pytest.fixture(scope="module")
def beat(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("beat") / "src"
    write_demo_corpus(root, (DemoTake("2_scott_0_1_1", 2, 2.0, 1), DemoTake("2_scott_0_2_2", 2, 2.0, 2)))
    return root


def _empty(tmp_path: Path) -> Path:
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / ".DS_Store").write_bytes(b"\0")  # what a file browser leaves: still empty
    return tmp_path / "empty"


def _notes(tmp_path: Path) -> Path:
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "talk.txt").write_text("points\n")
    return tmp_path / "notes"


# Each refusal: (argv, the line it prints), given the BEAT folder and a scratch folder (the warehouse is tmp/wh).
REFUSALS = {
    # the observed bug: 2 takes landed as ZEGGS, speaker 1, style "scott", no words, exit 0
    "zeggs": lambda beat, tmp: (
        ["ingest", str(beat), "--dataset", "zeggs", "--warehouse", str(tmp / "wh")],
        (f"gesturedb ingest: {beat}: not a ZEGGS folder: no info.csv in it or beside it, and no take "
         f"name carries a ZEGGS style (<nnn>_<Style>_<k>, e.g. 001_Neutral_0_x_1_0), such as "
         f"2_scott_0_1_1; it looks like a BEAT v0.2.1 folder: give --dataset beat, or leave --dataset out")),
    # --data would write the new lake.json first
    "empty": lambda beat, tmp: (
        ["ingest", str(_empty(tmp)), "--warehouse", str(tmp / "wh"), "--data", str(tmp / "files")],
        f"gesturedb ingest: {tmp / 'empty'}: the folder is empty (no files in it): nothing to ingest"),
    "unknown": lambda beat, tmp: (
        ["ingest", str(_notes(tmp)), "--warehouse", str(tmp / "wh")],
        (f"gesturedb ingest: {tmp / 'notes'}: cannot tell which dataset this folder is: the layout "
         f"of none of beat, beat2, genea2023, zeggs fits it (README, 'Datasets'); give --dataset NAME")),
    "speakers": lambda beat, tmp: (
        ["ingest", str(beat), "--speakers", "7", "--warehouse", str(tmp / "wh")],
        f"gesturedb ingest: {beat}: no BEAT v0.2.1 takes of speaker(s) 7; it has takes of speaker(s) 2"),
}


def _refused_in_process(name: str, beat: Path, tmp_path: Path, capfd) -> None:
    """The refusal through the console script's entry point: exit 2, its one line on stderr, no warehouse.
    capfd: a line written to the process's stderr by anything counts against the one line too."""
    argv, line = REFUSALS[name](beat, tmp_path)
    capfd.readouterr()
    code = main(argv)
    out, err = capfd.readouterr()
    assert code == 2, err
    assert err.splitlines() == [line] and out == ""
    assert not (tmp_path / "wh").exists()


def test_a_beat_folder_given_as_zeggs_is_refused_and_named_beat(beat, tmp_path, capfd):
    _refused_in_process("zeggs", beat, tmp_path, capfd)


def test_an_empty_folder_is_refused_and_no_warehouse_is_made(beat, tmp_path, capfd):
    _refused_in_process("empty", beat, tmp_path, capfd)


def test_a_folder_of_no_known_layout_asks_for_dataset(beat, tmp_path, capfd):
    _refused_in_process("unknown", beat, tmp_path, capfd)


def test_speakers_that_have_no_takes_are_refused_naming_those_that_do(beat, tmp_path, capfd):
    _refused_in_process("speakers", beat, tmp_path, capfd)


@pytest.mark.slow
def test_every_refusal_is_one_line_of_a_real_process_that_loaded_neither_prefect_nor_torch(beat, tmp_path):
    cases = {}
    for name, case in REFUSALS.items():  # each in a scratch folder of its own
        (tmp_path / name).mkdir()
        cases[name] = case(beat, tmp_path / name)
    with ThreadPoolExecutor(max_workers=len(cases)) as pool:  # each is mostly Python starting up
        runs = dict(zip(cases, pool.map(lambda argv: gesturedb(*argv), [argv for argv, _ in cases.values()])))
    for name, (proc, packages) in runs.items():
        assert proc.returncode == 2, (name, proc.stderr)
        assert proc.stderr.splitlines() == [cases[name][1]] and proc.stdout == "", name
        assert packages and "prefect" not in packages and "torch" not in packages, (name, packages)  # refused
        assert not (tmp_path / name / "wh").exists(), name  # before the flow machinery loads


@pytest.mark.slow
def test_files_that_are_not_takes_are_skipped_and_counted_and_the_dataset_is_detected(tmp_path, capsys,
                                                                                     prefect_harness):
    src = tmp_path / "src"
    write_demo_corpus(src, (DemoTake("2_scott_0_1_1", 2, 2.0, 1),))
    (src / "README.md").write_text("BEAT, two takes\n")
    (src / ".DS_Store").write_bytes(b"\0")
    (src / "2" / "readme.txt").write_text("speaker 2\n")  # a .txt that is no take's semantic labels
    assert main(["ingest", str(src), "--warehouse", str(tmp_path / "wh")]) == 0  # no --dataset
    err = capsys.readouterr().err.splitlines()
    assert f"ingest: 3 file(s) in {src} are not takes, skipped: .DS_Store, 2/readme.txt, README.md" in err
    assert [x for x in err if x.startswith("ingest: 1 takes: 1 ok, 0 skipped, 0 failed, 3 files skipped "
                                           "(not takes) in ")], err
    wh = Warehouse(tmp_path / "wh")
    assert query(wh, "SELECT take_id, dataset FROM takes").to_pylist() == [{"take_id": "2_scott_0_1_1",
                                                                            "dataset": "beat"}]
    assert query(wh, "SELECT count(*) AS n FROM ingest_errors").to_pylist() == [{"n": 0}]
    params = query(wh, "SELECT parameters_json FROM runs WHERE flow = 'ingest'").column(0).to_pylist()
    assert len(params) == 1 and '"dataset": "beat"' in params[0]  # the resolved name, not None


@pytest.mark.slow
def test_zeggs_without_info_csv_lands_every_take_with_a_warning_row(tmp_path, capsys, prefect_harness):
    src = write_zeggs(tmp_path / "zeggs", takes=(("001_Neutral_0_x_1_0", 1.0), ("006_Sad_0_x_1_0", 1.0)), info=False)
    assert main(["ingest", str(src), "--warehouse", str(tmp_path / "wh"), "--quiet"]) == 0
    wh = Warehouse(tmp_path / "wh")
    rows = query(wh, "SELECT t.take_id, t.dataset, t.emotion, t.split_rule, s.split FROM takes t JOIN splits s "
                     "USING (take_id) ORDER BY take_id").to_pylist()
    assert [tuple(r.values()) for r in rows] == [("001_Neutral_0_x_1_0", "zeggs", "neutral", "style", "train"),
                                                 ("006_Sad_0_x_1_0", "zeggs", "sad", "style", "train")]
    warnings = query(wh, "SELECT take_id, stage, severity, message FROM ingest_errors ORDER BY take_id").to_pylist()
    assert [(w["take_id"], w["stage"], w["severity"]) for w in warnings] == [
        ("001_Neutral_0_x_1_0", "dataset", "warning"), ("006_Sad_0_x_1_0", "dataset", "warning")]
    assert all("no info.csv" in w["message"] and "split by the style rule" in w["message"] for w in warnings)
