"""The session's encoded demo warehouse (`encoded_warehouse` in tests/conftest.py): its takes, and how it is built.

Four demo takes are ingested, all five encoders trained briefly (profile small, 30 steps) and every take
encoded, into ROOT/wh from the corpus ROOT/src. `build(root)` does it in this process. When other tests run
first, the session builds it in a process of its own instead, while they run (on the other core):

    python -m tests.encoded_warehouse ROOT PREFECT_API_URL

waits for the session's Prefect server, builds, and leaves what the fixture returns besides the folder (the
encoder ids of the train flow and the encode flow's summary) in ROOT/built.pickle, or the error in
ROOT/build.failed; ROOT/build.log holds its output. `Background` is the handle of the process that started it;
`Shared` that of every other pytest-xdist worker of the session, which waits for those files.
"""
from __future__ import annotations

import os
import pickle
import shutil
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

from pipeline.demo.corpus import DemoTake

# Three train takes, one held-out (test) take of speaker 2, one take of speaker 10.
ENCODED_TAKES = (DemoTake("2_scott_0_9_9", 2, 20.0, 1), DemoTake("2_scott_0_10_10", 2, 20.0, 2),
                 DemoTake("2_scott_0_1_1", 2, 9.0, 3), DemoTake("10_kieks_0_9_9", 10, 12.0, 4))
RESULT, FAILED = "built.pickle", "build.failed"
ROOT = Path(__file__).resolve().parents[1]


def copy_lake(src: Path, dest: Path) -> Path:
    """Copy the warehouse folder `src` (one that no process writes) to `dest`, for a test that writes.

    Left out is what the readers of `src` in the session's other worker make and remove while they read, which
    may vanish mid-copy: SQLite's -wal and -shm files (they hold no commit, the build having closed the catalog,
    which folds its log into the file), and the lake's cache/ folder (keyed caches a reader rebuilds)."""
    sqlite_logs = shutil.ignore_patterns("*.sqlite-wal", "*.sqlite-shm")

    def ignore(folder: str, names: list[str]) -> set[str]:
        return set(sqlite_logs(folder, names)) | ({"cache"} if Path(folder) == src else set())

    shutil.copytree(src, dest, ignore=ignore)
    return dest


def build(root: Path) -> tuple[dict[str, str], object]:
    """Corpus, ingest, train, encode under `root` (with the Prefect settings the caller set up): the train
    flow's encoder ids and the encode flow's summary."""
    from flows.encode import run_encode
    from flows.ingest import run_ingest
    from flows.train import run_train
    from pipeline.demo.corpus import write_demo_corpus

    write_demo_corpus(root / "src", ENCODED_TAKES)
    ingested = run_ingest(root / "src", root / "wh", workers=2, quiet=True)
    assert ingested.count("ok") == len(ENCODED_TAKES), ingested.line
    ids = run_train(root / "wh", profile="small", steps=30, quiet=True)
    summary = run_encode(root / "wh", workers=2, quiet=True)
    return ids, summary


class Background:
    """`build` in a process of its own, started now; `result()` waits for it."""

    def __init__(self, root: Path, api_url: str) -> None:
        self.root = root
        root.mkdir(parents=True, exist_ok=True)
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))}
        with open(root / "build.log", "wb") as log:
            self.proc = subprocess.Popen([sys.executable, "-m", "tests.encoded_warehouse", str(root), api_url],
                                         cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT,
                                         stdin=subprocess.DEVNULL)

    def result(self, timeout: float = 900.0) -> tuple[dict[str, str], object]:
        """The build's ids and summary; RuntimeError (with the end of its output) when it failed."""
        try:
            code = self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.stop()
            code = f"nothing after {timeout:.0f} s"
        if code != 0:
            tail = (self.root / "build.log").read_text(errors="replace")[-4000:]
            raise RuntimeError(f"building the encoded warehouse in its own process: exit {code}\n{tail}")
        with open(self.root / RESULT, "rb") as f:
            return pickle.load(f)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
            (self.root / FAILED).write_text("stopped: the pytest process that started the build ended first\n")


class Shared:
    """The build another worker of this session started in ROOT: `result()` waits for its files."""

    def __init__(self, root: Path) -> None:
        self.root = root

    def result(self, timeout: float = 900.0) -> tuple[dict[str, str], object]:
        """The build's ids and summary; RuntimeError when it failed or nothing came in `timeout` seconds."""
        end = time.monotonic() + timeout
        while not (self.root / RESULT).is_file():
            if (self.root / FAILED).is_file():
                tail = (self.root / "build.log").read_text(errors="replace")[-4000:]
                raise RuntimeError(f"building the encoded warehouse in another worker's process failed: "
                                   f"{(self.root / FAILED).read_text().strip()}\n{tail}")
            if time.monotonic() > end:
                raise RuntimeError(f"the encoded warehouse in {self.root}: no result after {timeout:.0f} s")
            time.sleep(0.2)
        with open(self.root / RESULT, "rb") as f:
            return pickle.load(f)

    def stop(self) -> None:
        pass


def _wait_for(api_url: str, timeout: float = 300.0) -> None:
    end = time.monotonic() + timeout
    while True:
        try:
            with urllib.request.urlopen(f"{api_url}/health", timeout=5) as r:
                if r.status == 200:
                    return
        except OSError:
            pass
        if time.monotonic() > end:
            raise SystemExit(f"the session's Prefect server at {api_url} did not answer in {timeout:.0f} s")
        time.sleep(0.2)


def main(root: Path, api_url: str) -> None:
    # as tests/conftest.py sets them for the session (before torch is imported)
    for name, value in (("PREFECT_LOGGING_LEVEL", "WARNING"), ("OMP_WAIT_POLICY", "PASSIVE")):
        os.environ.setdefault(name, value)
    from prefect.settings import PREFECT_API_URL, temporary_settings

    from flows.settings import flow_settings

    try:
        _wait_for(api_url)
        with temporary_settings(updates={PREFECT_API_URL: api_url}), flow_settings():
            result = build(root)
    except BaseException as exc:  # the other workers wait for one of the two files
        (root / FAILED).write_text(f"{type(exc).__name__}: {exc}\n")
        raise
    tmp = root / f"{RESULT}.tmp"
    with open(tmp, "wb") as f:
        pickle.dump(result, f)
    tmp.rename(root / RESULT)


if __name__ == "__main__":
    main(Path(sys.argv[1]), sys.argv[2])
