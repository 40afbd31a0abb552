"""`gesturedb snapshots`, `sql --snapshot/--at` and `maintain` on a small warehouse, in-process."""
from __future__ import annotations

import json
import re

import pytest

from gesturedb.cli import main
from pipeline.demo.corpus import DemoTake, write_demo_corpus

# two ingests through the command, then maintain: seconds for the few tests here, the slow tier
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def two_ingests(tmp_path_factory, prefect_harness):
    root = tmp_path_factory.mktemp("snapcli")
    write_demo_corpus(root / "src", (DemoTake("2_scott_0_1_1", 2, 4.0, 1),))
    assert main(["ingest", str(root / "src"), "--warehouse", str(root / "wh"), "--quiet"]) == 0
    write_demo_corpus(root / "src", (DemoTake("10_kieks_0_9_9", 10, 4.0, 2),))
    assert main(["ingest", str(root / "src"), "--warehouse", str(root / "wh"), "--quiet"]) == 0
    return root / "wh"


def _json(capsys, argv):
    capsys.readouterr()
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)


def test_snapshots_name_the_runs_and_sql_reads_each_one(two_ingests, capsys):
    wh = str(two_ingests)
    snaps = _json(capsys, ["snapshots", "--warehouse", wh, "--format", "json"])
    ingests = {s["commit_message"].split()[1]: s["snapshot_id"] for s in snaps
               if (s["commit_message"] or "").startswith("ingest ") and "errors" not in s["commit_message"]}
    assert set(ingests) == {"2_scott_0_1_1", "10_kieks_0_9_9"}
    first = ingests["2_scott_0_1_1"]
    assert ingests["10_kieks_0_9_9"] > first
    # each take's snapshot names its own ingest run, which the runs table lists as an ingest
    by_id = {s["snapshot_id"]: s for s in snaps}
    runs = {by_id[i]["run_id"] for i in ingests.values()}
    assert len(runs) == 2 and None not in runs and {by_id[i]["flow"] for i in ingests.values()} == {"ingest"}
    listed = _json(capsys, ["sql", "--warehouse", wh, "--format", "json", "SELECT run_id, flow FROM runs"])
    assert {r["run_id"] for r in listed} == runs
    then = _json(capsys, ["sql", "--warehouse", wh, "--format", "json", "--snapshot", str(first),
                          "SELECT take_id FROM takes ORDER BY 1"])
    now = _json(capsys, ["sql", "--warehouse", wh, "--format", "json", "SELECT take_id FROM takes ORDER BY 1"])
    assert then == [{"take_id": "2_scott_0_1_1"}]
    assert now == [{"take_id": "10_kieks_0_9_9"}, {"take_id": "2_scott_0_1_1"}]
    at = next(s["snapshot_time"] for s in snaps if s["snapshot_id"] == first)
    by_time = _json(capsys, ["sql", "--warehouse", wh, "--format", "json", "--at", str(at),
                             "SELECT count(*) AS n FROM takes"])
    assert by_time == [{"n": 1}]


def test_a_snapshot_that_does_not_exist_is_one_clear_line(two_ingests, capsys):
    capsys.readouterr()
    assert main(["sql", "--warehouse", str(two_ingests), "--snapshot", "100000", "SELECT 1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("gesturedb sql: snapshot 100000 is not in the warehouse") and "\n" not in err


@pytest.mark.slow
def test_maintain_expires_old_snapshots_and_keeps_the_data(two_ingests, capsys):
    wh = str(two_ingests)
    before = _json(capsys, ["snapshots", "--warehouse", wh, "--format", "json"])
    rows = _json(capsys, ["sql", "--warehouse", wh, "--format", "json",
                          "SELECT take_id, count(*) AS n FROM poses GROUP BY 1 ORDER BY 1"])
    capsys.readouterr()
    assert main(["maintain", "--warehouse", wh, "--keep-days", "0"]) == 0
    line = capsys.readouterr().out
    assert line.startswith("maintain: ") and "expired" in line
    # where its time went, step by step (the merge is most of it on a large lake)
    assert re.search(r"; flush [\d.]+ s, rewrite [\d.]+ s, merge [\d.]+ s, expire [\d.]+ s, cleanup [\d.]+ s$",
                     line.strip()), line
    # the files on disk, not only the current tables' (those grow when rows held in the catalog are written out)
    disk = re.search(r"(\d+) -> (\d+) Parquet files on disk", line)
    assert disk and int(disk.group(2)) == sum(1 for _ in (two_ingests / "data").rglob("*.parquet")), line
    after = _json(capsys, ["snapshots", "--warehouse", wh, "--format", "json"])
    assert len(after) < len(before)
    assert _json(capsys, ["sql", "--warehouse", wh, "--format", "json",
                          "SELECT take_id, count(*) AS n FROM poses GROUP BY 1 ORDER BY 1"]) == rows
    assert [r["n"] for r in rows] == [240, 240]  # 4 s at 60 fps per take
