"""Every benchmark in bench/ runs at its tiny (--quick) size, with ../shared and without it.

Each bench is a subprocess from the repository root, as a developer runs it. GESTUREDB_SHARED, which the
benches honour, points them at the real shared folder or at one that does not exist (a fresh clone). A run
passes when it exits 0 and its last stdout line is one JSON object (the bench's summary).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import ROOT

BENCHES = sorted(p.name for p in (ROOT / "bench").glob("*.py"))
TIMEOUT_S = 180  # each --quick run takes 1-15 s; the limit only stops a hang


def _run(bench: str, shared: Path, tmp_path: Path, *extra: str) -> tuple[dict, str]:
    from prefect.settings import PREFECT_API_URL

    env = dict(os.environ, GESTUREDB_SHARED=str(shared), PREFECT_HOME=str(tmp_path / "prefect"),
               PREFECT_SERVER_ANALYTICS_ENABLED="false", DO_NOT_TRACK="1", PREFECT_LOGGING_LEVEL="WARNING")
    if PREFECT_API_URL.value():  # the session's test server: a bench's flows need not start one of their own
        env["PREFECT_API_URL"] = PREFECT_API_URL.value()
    proc = subprocess.run([sys.executable, str(ROOT / "bench" / bench), "--quick", *extra], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=TIMEOUT_S)
    assert proc.returncode == 0, f"{bench} exited {proc.returncode}:\n{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}"
    lines = proc.stdout.strip().splitlines()
    assert lines, f"{bench} printed nothing; stderr:\n{proc.stderr[-2000:]}"
    summary = json.loads(lines[-1])
    assert isinstance(summary, dict) and summary, lines[-1]
    return summary, proc.stdout


def test_the_benchmarks_are_the_ones_listed_here():
    # A new bench must support --quick too: this list makes adding one without it a visible decision.
    assert BENCHES == ["encoders.py", "ingest.py", "parse_bvh.py", "preview.py", "scale.py", "search.py",
                       "search_load.py", "torch_dataset.py"]


# ingest.py, scale.py, search_load.py and torch_dataset.py synthesise every take and read nothing from
# ../shared: one run (without it) covers each
READS_SHARED = [b for b in BENCHES if b not in ("ingest.py", "scale.py", "search_load.py", "torch_dataset.py")]


@pytest.mark.parametrize("bench", READS_SHARED)
def test_bench_runs_tiny_with_shared(bench, shared_dir, tmp_path, prefect_harness):
    summary, out = _run(bench, shared_dir, tmp_path)
    if bench == "preview.py":  # the real-skeleton BVH, drawn by both drawers (frames of 120 px: 3 px lines)
        assert summary["motion"] == "shared" and summary["frames"] == 120
        assert summary["ours_px_frame0"] > 100 and summary["matplotlib_px_frame0"] > 100
    if bench == "parse_bvh.py":
        assert "skeleton: " + str(shared_dir / "fixtures/beat/synthetic") in out
        assert summary["frames"] == 120
    if bench == "encoders.py":  # the unit report on the demo corpus and on the real BEAT speech
        for corpus in ("demo", "beat"):
            for model in ("w2v", "mfcc"):
                assert 1 <= summary[f"{corpus}_{model}_g0_used"] <= 320
                assert 0 <= summary[f"{corpus}_{model}_both_mi_bits"] <= summary[f"{corpus}_{model}_phone_entropy_bits"]


@pytest.mark.parametrize("bench", BENCHES)
def test_bench_runs_tiny_without_shared(bench, tmp_path, prefect_harness):
    missing = tmp_path / "no-shared-here"
    # encoders.py: the throughput part reads nothing from ../shared and the run with it covers it
    summary, out = _run(bench, missing, tmp_path, *(["--parts", "units"] if bench == "encoders.py" else []))
    if bench == "preview.py":  # the demo corpus's motion stands in for the shared fixture
        assert summary["motion"] == "demo" and summary["frames"] == 120
    if bench == "parse_bvh.py":  # the packaged BEAT skeleton stands in for the shared fixture
        assert "skeleton: pipeline.beat.skeleton.beat_skeleton(2) (no shared fixture)" in out
        assert summary["frames"] == 120
    if bench == "search_load.py":  # speaker 1 of the synthetic lake: 2 takes of 15 windows + 2 of a cut take
        small = summary["small"]
        assert small["windows"] == 32 and small["same_arrays"] and small["cache_bytes"] > 0
        assert set(small) >= {"cold_cache", "cached"}
    if bench == "torch_dataset.py":  # numpy, LMDB 0/2, both datasets cached and not, 0/2 workers (--quick: full set)
        assert set(summary["sets"]) == {"full"} and len(summary["cases"]) == 11
        assert {"poses", "audio", "words"} <= set(summary["sets"]["full"]["fields"])  # its synthetic lake has no codes
        for name, info in summary["sets"].items():  # every case saw every window of its set
            assert info["windows"] > 0
            assert {c["windows"] for k, c in summary["cases"].items() if k.startswith(name + " |")} == {info["windows"]}
    if bench == "encoders.py":  # the demo corpus part runs anyway; the BEAT part says why it is skipped
        assert "demo_w2v_over_mfcc_both_excess_bits" in summary and "beat_w2v_g0_used" not in summary
        assert "units vs phones, beat: skipped, no BEAT fixtures" in out
