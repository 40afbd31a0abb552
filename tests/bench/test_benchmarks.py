"""Every benchmark in bench/ runs at its tiny (--quick) size, with ../shared and without it.

Each bench is a subprocess from the repository root, as a developer runs it. GESTUREDB_SHARED, which the
benches honour, points them at the real shared folder or at one that does not exist (a fresh clone). A run
passes when it exits 0, its last stdout line is one JSON object (the bench's summary), and the figures there
are sane: at --quick sizes their values mean nothing, but every rate is positive, every count is what the run
was asked for, and every ratio is the quotient of the figures it names (up to their rounding in the JSON).
Every run is `slow` (seconds to half a minute each, most of it a cold Python with torch): the fast tier keeps
only the check of the list below.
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


def quotient(q: float, num: float, den: float, places: tuple[int, int, int]) -> bool:
    """True when q is num / den, each rounded to its number of decimal places in `places` (num, den, q)."""
    hn, hd, hq = (0.5 * 10.0 ** -p for p in places)
    assert den > hd, (num, den)
    return (num - hn) / (den + hd) - hq <= q <= (num + hn) / (den - hd) + hq


def check_parse_bvh(s: dict, out: str) -> None:
    assert s["frames"] == 120 and s["file_mb"] > 0 and s["ours_seconds"] > 0 and s["write_seconds"] > 0
    assert s["ours_mb_s"] > 0 and s["ours_frames_s"] > 0 and s["loadtxt_mb_s"] > 0
    assert s["ours_mb_s"] == pytest.approx(s["file_mb"] / s["ours_seconds"], rel=0.05)  # 4-place seconds
    assert s["ours_frames_s"] == pytest.approx(s["frames"] / s["ours_seconds"], rel=0.05)
    assert quotient(s["ratio_vs_loadtxt"], s["ours_mb_s"], s["loadtxt_mb_s"], (2, 2, 3))
    measured = {name: v for name, v in s["peers"].items() if not isinstance(v, str)}
    assert all(v.startswith("skipped: ") for v in s["peers"].values() if isinstance(v, str)), s["peers"]
    assert measured and all(v > 0 for v in measured.values()), s["peers"]  # bvh, bvhio, bvhtoolbox are installed
    assert s["fastest_peer"] == max(measured, key=measured.get)
    assert s["fastest_peer_mb_s"] == measured[s["fastest_peer"]]
    assert quotient(s["ratio_vs_fastest_peer"], s["ours_mb_s"], s["fastest_peer_mb_s"], (2, 3, 2))


def check_preview(s: dict, out: str) -> None:
    assert s["frames"] == 120 and s["size"] == 120 and s["fps"] == 120.0
    assert s["ours_frames_s"] > 0 and s["matplotlib_frames_s"] > 0 and 0 < s["matplotlib_frames"] <= s["frames"]
    assert quotient(s["ratio_vs_matplotlib"], s["ours_frames_s"], s["matplotlib_frames_s"], (1, 1, 2))
    assert s["mp4_seconds"] > 0 and s["mp4_mb"] > 0
    assert s["mp4_frames_s"] == pytest.approx(s["frames"] / s["mp4_seconds"], rel=0.05)  # 3-place seconds
    assert s["ours_px_frame0"] > 100 and s["matplotlib_px_frame0"] > 100  # both drew a figure (3 px lines)


def check_search(s: dict, out: str) -> None:
    assert s["db_windows"] == 20 and s["query_codes"] > 0 and s["steps"] > 0  # --quick: 20 windows, a 6 s query
    assert 0 < s["query_24s_seconds"] <= s["query_24s_median_seconds"]
    assert s["query_24s_first_call_seconds"] > 0 and s["reference_seconds"] > 0
    assert quotient(s["reference_ratio"], s["reference_seconds"], s["query_24s_seconds"], (2, 4, 1))
    assert s["reference_agrees"] is True and not s["reference_extrapolated"]
    assert s["reference_steps_run"] == s["steps"]
    assert set(s["scaling_seconds"]) == {"1x"} and s["scaling_seconds"]["1x"] > 0  # --quick: 1x only
    assert set(s["mode_seconds"]) == {"audio_only", "no_phase", "random"}
    assert all(v >= 0 for v in s["mode_seconds"].values())
    for rule, t in s["ties"].items():  # every tie rule ran the query to its end
        assert 0 < t["full_steps"] <= s["steps"] and 0 < t["audio_only_steps"] <= s["steps"], rule
        assert 0 <= t["full_decided"] <= t["full_steps"] and 0 <= t["audio_only_decided"] <= t["audio_only_steps"]
        assert 0 <= t["audio_tied"] <= t["full_steps"] and 0 <= t["text_tied"] <= t["full_steps"], rule
        assert t["seconds"] > 0, rule


def check_encoders(s: dict, out: str, corpora: tuple[str, ...]) -> None:
    for corpus in corpora:  # the unit report: vq-wav2vec and MFCC units against the phones
        for model in ("w2v", "mfcc"):
            k = f"{corpus}_{model}"
            assert s[f"{k}_steps"] > 0 and s[f"{k}_phone_entropy_bits"] > 0, k
            for g in ("g0", "g1"):
                assert 1 <= s[f"{k}_{g}_used"] <= 320, k
                assert 1 <= s[f"{k}_{g}_perplexity"] <= s[f"{k}_{g}_used"] + 1e-3, k  # perplexity of the used units
            for g in ("g0", "g1", "both"):
                assert 0 < s[f"{k}_{g}_purity"] <= 1, (k, g)
                assert 0 <= s[f"{k}_{g}_mi_bits"] <= s[f"{k}_phone_entropy_bits"] + 1e-3, (k, g)
                assert s[f"{k}_{g}_excess_bits"] == pytest.approx(
                    s[f"{k}_{g}_mi_bits"] - s[f"{k}_{g}_chance_bits"], abs=2e-3), (k, g)
        for g in ("g0", "g1", "both"):
            for metric in ("purity", "excess_bits"):
                mfcc = s[f"{corpus}_mfcc_{g}_{metric}"]
                if mfcc >= 0.01:  # a quotient of 3-place figures is only checked where its divisor has digits
                    assert quotient(s[f"{corpus}_w2v_over_mfcc_{g}_{metric}"], s[f"{corpus}_w2v_{g}_{metric}"],
                                    mfcc, (3, 3, 3)), (corpus, g, metric)
        assert s[f"{corpus}_w2v_train_s"] > 0 and s[f"{corpus}_mfcc_fit_s"] > 0


def check_encoder_throughput(s: dict) -> None:
    assert s["frames"] == 480 and s["audio_seconds"] == 8.0  # --quick: an 8 s take
    for key in ("vqvae_small_frames_s", "vqvae_paper_frames_s", "pae_batched_frames_s", "pae_naive_frames_s",
                "mfcc_units_audio_s_per_s", "vqwav2vec_small_audio_s_per_s", "vqwav2vec_paper_audio_s_per_s",
                "text_contexts_s"):
        assert s[key] > 0, key
    assert quotient(s["pae_batched_over_naive"], s["pae_batched_frames_s"], s["pae_naive_frames_s"], (3, 3, 3))
    assert 0 < s["text_unique_fraction"] <= 1


def check_ingest(s: dict, out: str) -> None:
    assert s["take_frames_120fps"] == 240 and s["demo_minutes"] == pytest.approx(2 * 3.0 / 60, abs=1e-3)
    stages = s["take_stage_seconds"]
    assert all(v >= 0 for v in stages.values()) and stages["total"] > 0
    assert sum(v for k, v in stages.items() if k != "total") == pytest.approx(stages["total"], abs=5e-4)
    # the fastest run's wall seconds: its stages and the little between them
    assert stages["total"] - 1e-4 <= s["take_seconds_one_core"] == pytest.approx(stages["total"], rel=0.1, abs=5e-3)
    assert s["peer_loadtxt_take_seconds"] > 0
    assert quotient(s["ratio_vs_loadtxt_ingest"], s["peer_loadtxt_take_seconds"], s["take_seconds_one_core"],
                    (4, 4, 2))
    assert s["demo_flow_seconds"] > 0 and s["rerun_unchanged_seconds"] > 0
    assert quotient(s["demo_mocap_minutes_per_second"], s["demo_minutes"], s["demo_flow_seconds"], (3, 3, 3))
    commits = s["commit_seconds_per_take"]
    assert commits["one_per_transaction"] > 0 and commits["one_group"] > 0
    assert quotient(s["ratio_group_vs_one_per_transaction"], commits["one_per_transaction"], commits["one_group"],
                    (4, 4, 2))
    opens = s["connection_open_ms"]
    assert opens["every_load_checked"] > 0 and opens["checked_once"] > 0
    assert quotient(s["ratio_connection_checked_once"], opens["every_load_checked"], opens["checked_once"], (1, 1, 2))
    for form in ("int16_parquet_snappy", "int16_parquet_zstd", "flac"):
        assert s["audio_storage"][f"{form}_bytes_per_s"] > 0 and s["audio_storage"][f"{form}_read_ms_per_min"] > 0


def check_scale(s: dict, out: str) -> None:
    assert s["quick"] is True and s["scales"] == [1, 2] and s["dask_scales"] == [] and s["base_takes"] == 2
    one, two = s["per_scale"]["1x"], s["per_scale"]["2x"]
    for scale, r in ((1, one), (2, two)):
        assert r["scale"] == scale and r["takes"] == scale * s["base_takes"]
        ingest = r["ingest"]["threads"]
        assert ingest["takes"] == r["takes"] and 0 < ingest["flow_seconds"] <= ingest["wall_seconds"]
        assert quotient(ingest["takes_per_s"], ingest["takes"], ingest["flow_seconds"], (0, 3, 3))
        assert quotient(ingest["wall_takes_per_s"], ingest["takes"], ingest["wall_seconds"], (0, 3, 3))
        db = r["search_db"]
        assert db["windows"] > 0 and db["peer_same_arrays"] is True
        assert db["lake_seconds"] > 0 and db["parquet_seconds"] > 0 and db["export_seconds"] > 0
        assert quotient(db["ratio_lake_vs_parquet"], db["lake_seconds"], db["parquet_seconds"], (4, 4, 2))
        assert r["maintain_seconds"] > 0 and r["snapshots_expired"] > 0
        assert 0 < r["files_after_ingest"] <= r["files_before_maintain"] <= r["disk_files_before_maintain"]
        for when in ("before", "after"):
            assert all(ms > 0 for ms in r[f"query_ms_{when}_maintain"].values()), (scale, when)
        assert r["derived"]["rows"] > 0 and r["derived"]["commits"] > 0
    assert one["derived"]["how"] == "run_train + run_encode" and set(one["derived"]["encoders"]) == {
        "gesture", "phase", "audio", "text", "fgd"}
    assert two["derived"]["how"] == "copied" and two["derived"]["rows"] == 2 * one["derived"]["rows"]
    assert two["derived"]["real_encode_skips_all"] is True  # the copied rows are what encode would write
    assert quotient(two["derived"]["commits_per_s"], two["derived"]["commits"], two["derived"]["commit_seconds"],
                    (0, 3, 2))
    assert two["search_db"]["windows"] == 2 * one["search_db"]["windows"]
    assert s["growth"]["from"] == "1x" and s["growth"]["to"] == "2x"
    assert s["full_beat"]["from_scale"] == "2x" and s["full_beat"]["ingest_seconds"] > 0


def check_search_load(s: dict, out: str) -> None:
    assert s["quick"] is True and s["speakers"] == 2 and s["windows_per_speaker"] == 30
    assert s["build"]["rows"] > 0 and s["build"]["build_seconds"] > 0 and s["build"]["data_bytes"] > 0
    small = s["small"]  # speaker 1 of the synthetic lake: 2 takes of 15 windows + 2 of a cut take
    assert small["windows"] == 32 and small["same_arrays"] is True and small["cache_bytes"] > 0
    assert set(small) >= {"cold_cache", "cached"} and s["large"] is None  # --quick: 1x only
    for mode in ("cold_cache", "cached"):
        r = small[mode]
        assert r["runs"] == 1 and 0 < r["import_s"] < r["wall_s"] and 0 < r["load_s"] < r["wall_s"], (mode, r)
    assert s["goals"]["1x_cached_under_1s"] == (small["cached"]["load_s"] <= 1.0)


def check_torch_dataset(s: dict, out: str) -> None:
    # numpy, LMDB 0/2, both datasets cached and not, 0/2 workers (--quick: the full set alone)
    assert set(s["sets"]) == {"full"} and len(s["cases"]) == 11 and s["workers"] == 2
    assert {"poses", "audio", "words"} <= set(s["sets"]["full"]["fields"])  # its synthetic lake has no codes
    for name, info in s["sets"].items():  # every case saw every window of its set
        assert info["windows"] > 0 and info["takes"] == 2 and info["cache_mb"] > 0
        cases = {k.split(" | ", 1)[1]: c for k, c in s["cases"].items() if k.startswith(name + " |")}
        assert {c["windows"] for c in cases.values()} == {info["windows"]}
        numpy = cases["numpy in memory"]
        assert numpy["ratio_vs_numpy"] == 1.0 and numpy["first_epoch_ratio_vs_numpy"] == 1.0
        for label, c in cases.items():
            assert c["windows_per_s"] > 0 and c["first_epoch_windows_per_s"] > 0 and c["main_peak_mb"] > 0, label
            assert quotient(c["ratio_vs_numpy"], c["windows_per_s"], numpy["windows_per_s"], (1, 1, 3)), label
            assert quotient(c["first_epoch_ratio_vs_numpy"], c["first_epoch_windows_per_s"],
                            numpy["first_epoch_windows_per_s"], (1, 1, 3)), label
            if label.endswith(" 2 workers"):
                assert c["worker_peak_mb"] and c["worker_peak_mb"] > 0, label  # the workers were measured
            if label in ("WindowDataset cached 2 workers", "WindowStream cached 2 workers"):
                assert quotient(c["ratio_vs_target"], c["windows_per_s"], s["targets"][name], (1, 1, 3)), label


def test_the_benchmarks_are_the_ones_listed_here():
    # A new bench must support --quick too: this list makes adding one without it a visible decision.
    assert BENCHES == ["encoders.py", "ingest.py", "parse_bvh.py", "preview.py", "scale.py", "search.py",
                       "search_load.py", "torch_dataset.py"]


# ingest.py, scale.py, search.py, search_load.py and torch_dataset.py synthesise everything they use and read
# nothing from ../shared: one run (without it) covers each
READS_SHARED = [b for b in BENCHES if b not in ("ingest.py", "scale.py", "search.py", "search_load.py",
                                                 "torch_dataset.py")]


def test_no_benchmark_imports_the_tests():
    import ast

    found = {}
    for bench in BENCHES:
        for node in ast.walk(ast.parse((ROOT / "bench" / bench).read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else (
                [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            found.setdefault(bench, []).extend(n for n in names if n == "tests" or n.startswith("tests."))
    assert {b: n for b, n in found.items() if n} == {}


def test_the_benchmarks_run_once_read_no_shared_folder():
    # what lets one run without ../shared cover them: none reads GESTUREDB_SHARED, names the shared folder or
    # a fixture in it, as the others do
    def finds_shared(code: str) -> bool:
        return 'environ.get("GESTUREDB_SHARED")' in code or '"shared"' in code or '"fixtures"' in code

    assert all(finds_shared((ROOT / "bench" / bench).read_text()) for bench in READS_SHARED)
    assert [b for b in BENCHES if b not in READS_SHARED and finds_shared((ROOT / "bench" / b).read_text())] == []


# Runs at once: each bench is mostly one core of a cold Python, so two side by side keep both cores busy.
AT_ONCE = 2


def _arguments(bench: str, with_shared: bool) -> tuple[str, ...]:
    # encoders.py without ../shared: the throughput part reads nothing from it and the run with it covers it
    return ("--parts", "units") if bench == "encoders.py" and not with_shared else ()


@pytest.fixture(scope="module")
def bench_runs(request, tmp_path_factory, prefect_harness):
    """(bench, with_shared) -> the future of its `_run`, for every bench test the session selected: started
    together, AT_ONCE at a time, the longest first, when the first of them runs."""
    from concurrent.futures import ThreadPoolExecutor

    wanted = [(item.callspec.params["bench"], item.originalname == "test_bench_runs_tiny_with_shared")
              for item in request.session.items if item.module is request.module and hasattr(item, "callspec")]
    longest_first = ("scale.py", "torch_dataset.py", "ingest.py", "encoders.py", "search_load.py")
    wanted.sort(key=lambda w: (longest_first.index(w[0]) if w[0] in longest_first else len(longest_first), not w[1]))
    shared_dir = None
    try:
        shared_dir = request.getfixturevalue("shared_dir") if any(w for _, w in wanted) else None
    except pytest.skip.Exception:  # no ../shared outside CI: its tests skip on their own, the others run
        wanted = [w for w in wanted if not w[1]]
    pool = ThreadPoolExecutor(max_workers=AT_ONCE)
    runs = {}
    for bench, with_shared in wanted:
        tmp = tmp_path_factory.mktemp(f"bench-{bench[:-3]}-{'shared' if with_shared else 'none'}")
        shared = shared_dir if with_shared else tmp / "no-shared-here"
        runs[(bench, with_shared)] = pool.submit(_run, bench, shared, tmp, *_arguments(bench, with_shared))
    yield runs
    pool.shutdown(wait=True, cancel_futures=True)


@pytest.mark.slow
@pytest.mark.parametrize("bench", READS_SHARED)
def test_bench_runs_tiny_with_shared(bench, shared_dir, bench_runs):
    summary, out = bench_runs[(bench, True)].result()
    if bench == "preview.py":  # the real-skeleton BVH, drawn by both drawers (frames of 120 px: 3 px lines)
        assert summary["motion"] == "shared"
        check_preview(summary, out)
    if bench == "parse_bvh.py":
        assert "skeleton: " + str(shared_dir / "fixtures/beat/synthetic") in out
        check_parse_bvh(summary, out)
    if bench == "encoders.py":  # the throughput part, and the unit report on the demo corpus and the real BEAT speech
        check_encoder_throughput(summary)
        check_encoders(summary, out, ("demo", "beat"))


@pytest.mark.slow
@pytest.mark.parametrize("bench", BENCHES)
def test_bench_runs_tiny_without_shared(bench, bench_runs):
    summary, out = bench_runs[(bench, False)].result()
    if bench == "preview.py":  # the demo corpus's motion stands in for the shared fixture
        assert summary["motion"] == "demo"
        check_preview(summary, out)
    if bench == "parse_bvh.py":  # the packaged BEAT skeleton stands in for the shared fixture
        assert "skeleton: pipeline.datasets.beat.skeleton.beat_skeleton(2) (no shared fixture)" in out
        check_parse_bvh(summary, out)
    if bench == "search.py":
        check_search(summary, out)
    if bench == "search_load.py":
        check_search_load(summary, out)
    if bench == "torch_dataset.py":
        check_torch_dataset(summary, out)
    if bench == "ingest.py":
        check_ingest(summary, out)
    if bench == "scale.py":
        check_scale(summary, out)
    if bench == "encoders.py":  # the demo corpus part runs anyway; the BEAT part says why it is skipped
        assert "vqvae_small_frames_s" not in summary  # --parts units: no throughput part
        check_encoders(summary, out, ("demo",))
        assert "beat_w2v_g0_used" not in summary
        assert "units vs phones, beat: skipped, no BEAT fixtures" in out
