"""`gesturedb demo --warehouse DIR`, the README's first command, end to end in a real process, at a small size."""
from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
TAKES, SECONDS, STEPS = 2, 8.0, 1  # the CLI's smallest demo: 2 takes of 8 s; one training step per encoder


@pytest.mark.slow
def test_a_small_demo_runs_the_whole_pipeline(tmp_path, prefect_harness):
    import soundfile as sf
    from prefect.settings import PREFECT_API_URL

    from pipeline.formats.bvh import read_bvh
    from warehouse.catalog import query
    from warehouse.store import Warehouse

    # the session's Prefect test server: the process skips starting a temporary one of its own. Idle OpenMP
    # threads sleep instead of spinning: on a busy machine spinning torch threads train several times slower.
    env = {"OMP_WAIT_POLICY": "PASSIVE", **os.environ, "PREFECT_SERVER_ANALYTICS_ENABLED": "false", "DO_NOT_TRACK": "1",
           "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")])),
           **({"PREFECT_API_URL": PREFECT_API_URL.value()} if PREFECT_API_URL.value() else {})}
    wh = tmp_path / "demo_wh"
    out = subprocess.run([sys.executable, "-m", "gesturedb.cli", "demo", "--warehouse", str(wh), "--workers", "2",
                          "--takes", str(TAKES), "--seconds", str(SECONDS), "--steps", str(STEPS)],
                         capture_output=True, text=True, timeout=300, env=env, cwd=REPO)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "Traceback" not in out.stdout + out.stderr
    wavs = sorted((wh / "demo_corpus").glob("*/*.wav"))
    assert len(wavs) == TAKES and {w.stem for w in wavs} == {"2_scott_0_1_1", "2_scott_0_9_9"}
    held_out = sf.info(str(wh / "demo_corpus" / "2" / "2_scott_0_1_1.wav"))
    assert held_out.frames / held_out.samplerate == SECONDS

    bvh = read_bvh(wh / "demo_generation.bvh")
    assert bvh.fps == 60 and bvh.n_frames == math.ceil(held_out.frames / held_out.samplerate * 60)
    assert bvh.n_channels == read_bvh(wh / "demo_corpus" / "2" / "2_scott_0_1_1.bvh").n_channels

    # the GENEA protocol's table (8 columns); the repr and beat tables follow it with 11 and 4
    names = [line.split("|")[0].strip() for line in out.stdout.splitlines() if line.count("|") == 7]
    # the small profiles' method name says so (pipeline/evaluation/naming.py)
    assert names == ["Name", "Ground Truth", "qpgesture[small]", "random", "audio_only", "text_only", "no_phase"]
    assert "encoders: gesture vq-" in out.stdout
    steps = query(Warehouse(wh), "SELECT kind, json_extract(config_json, '$.steps')::INT AS steps FROM encoders "
                                 "WHERE kind IN ('gesture_vqvae', 'phase_pae') ORDER BY kind").to_pylist()
    assert steps == [{"kind": "gesture_vqvae", "steps": STEPS}, {"kind": "phase_pae", "steps": STEPS}]
    assert f"gesturedb stats codes --warehouse {wh} --speaker 2" in out.stdout
    for line in ("ingest: 2 takes: 2 ok, 0 skipped, 0 failed", "generate: ", "evaluate: speaker 2, split test"):
        assert line in out.stderr
