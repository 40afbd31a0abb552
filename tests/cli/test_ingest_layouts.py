"""`gesturedb ingest` on folders that are not what they claim to be, or hold no takes, or hold files that are not
takes: refused in one line before Prefect starts and before a warehouse exists, or landed with what was lost."""
from __future__ import annotations

import os
import subprocess
import sys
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


def _refused(proc: subprocess.CompletedProcess, packages: set[str], warehouse: Path) -> str:
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("gesturedb ingest: "), proc.stderr
    assert "prefect" not in packages and "torch" not in packages  # refused before the flow machinery loads
    assert not warehouse.exists()
    return lines[0]


def test_a_beat_folder_given_as_zeggs_is_refused_and_named_beat(beat, tmp_path):
    # the observed bug: 2 takes landed as ZEGGS, speaker 1, style "scott", no words, exit 0
    proc, packages = gesturedb("ingest", str(beat), "--dataset", "zeggs", "--warehouse", str(tmp_path / "wh"))
    line = _refused(proc, packages, tmp_path / "wh")
    assert line == (f"gesturedb ingest: {beat}: not a ZEGGS folder: no info.csv in it or beside it, and no take "
                    f"name carries a ZEGGS style (<nnn>_<Style>_<k>, e.g. 001_Neutral_0_x_1_0), such as "
                    f"2_scott_0_1_1; it looks like a BEAT v0.2.1 folder: give --dataset beat, or leave --dataset out")


def test_an_empty_folder_is_refused_and_no_warehouse_is_made(tmp_path):
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / ".DS_Store").write_bytes(b"\0")  # what a file browser leaves: still empty
    proc, packages = gesturedb("ingest", str(tmp_path / "empty"), "--warehouse", str(tmp_path / "wh"),
                               "--data", str(tmp_path / "files"))  # --data would write the new lake.json first
    line = _refused(proc, packages, tmp_path / "wh")
    assert line == f"gesturedb ingest: {tmp_path / 'empty'}: the folder is empty (no files in it): nothing to ingest"


def test_a_folder_of_no_known_layout_asks_for_dataset(tmp_path):
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "talk.txt").write_text("points\n")
    proc, packages = gesturedb("ingest", str(tmp_path / "notes"), "--warehouse", str(tmp_path / "wh"))
    line = _refused(proc, packages, tmp_path / "wh")
    assert line == (f"gesturedb ingest: {tmp_path / 'notes'}: cannot tell which dataset this folder is: the layout "
                    f"of none of beat, beat2, genea2023, zeggs fits it (README, 'Datasets'); give --dataset NAME")


def test_speakers_that_have_no_takes_are_refused_naming_those_that_do(beat, tmp_path):
    proc, packages = gesturedb("ingest", str(beat), "--speakers", "7", "--warehouse", str(tmp_path / "wh"))
    line = _refused(proc, packages, tmp_path / "wh")
    assert line == f"gesturedb ingest: {beat}: no BEAT v0.2.1 takes of speaker(s) 7; it has takes of speaker(s) 2"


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
