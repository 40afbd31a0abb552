"""What an ingest run decides before any take is read, and how it reports: no Prefect here.

The `ingest` flow and the `gesturedb ingest` command share it: the command settles a re-run on unchanged
sources (every take's commit id already stored) without starting the flow machinery at all, and says so in
the flow's own words.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from pipeline.contract import PIPELINE_VERSION
from pipeline.datasets.options import IngestOptions, commit_id_for
from pipeline.datasets.recipe import Recipe
from pipeline.formats.fingerprints import sha256_file, source_hashes
from pipeline.formats.sources import TakeSource
from warehouse.audio import has_audio
from warehouse.store import Warehouse


@dataclass
class TakeOutcome:
    """What happened to one take in one ingest run."""

    take_id: str
    status: str  # ok, skipped, failed
    message: str = ""
    source_frames: int = 0
    n_frames: int = 0
    seconds: float = 0.0
    warnings: int = 0


@dataclass
class IngestSummary:
    """Counts of one ingest run, plus every take's outcome."""

    warehouse: str
    outcomes: list[TakeOutcome] = field(default_factory=list)
    seconds: float = 0.0
    files_skipped: int = 0  # files in the source folder that are not takes (README, .DS_Store, a stray .txt)

    def count(self, status: str) -> int:
        return sum(o.status == status for o in self.outcomes)

    @property
    def line(self) -> str:
        others = f", {self.files_skipped} files skipped (not takes)" if self.files_skipped else ""
        return (f"ingest: {len(self.outcomes)} takes: {self.count('ok')} ok, {self.count('skipped')} skipped, "
                f"{self.count('failed')} failed{others} in {self.seconds:.1f} s -> {self.warehouse}")


def skipped_files_line(root: Path, skipped: list[Path], most: int = 5) -> str:
    """`ingest: 3 files are not takes, skipped: README.md, 2/.DS_Store, 2/readme.txt`: the first few by path."""
    names = [str(p.relative_to(root)) if p.is_relative_to(root) else str(p) for p in skipped[:most]]
    more = f" and {len(skipped) - most} more" if len(skipped) > most else ""
    return f"ingest: {len(skipped)} file(s) in {root} are not takes, skipped: {', '.join(names)}{more}"


def progress_line(i: int, n: int, o: TakeOutcome) -> str:
    """`[3/9] ok      2_scott_0_1_1    7350 -> 3675 frames  0.34 s`: one take's line as it lands."""
    width = len(str(n))
    detail = (f"{o.source_frames} -> {o.n_frames} frames" if o.status == "ok" else o.message)
    warn = f"  ({o.warnings} warning{'s' * (o.warnings != 1)})" if o.warnings else ""
    return f"[{i:>{width}}/{n}] {o.status:<7} {o.take_id:<24} {detail}{warn}  {o.seconds:.2f} s"


def ingest_options(rec: Recipe, split_rule: str | None, rotation_convention: str, overlap: str,
                   smplx_model: str | None) -> IngestOptions:
    """The ingest options of one run, checked against the dataset's recipe."""
    if smplx_model is not None:
        rec.check_smplx_model(smplx_model)
    return IngestOptions(rotation_convention=rotation_convention,
                         split_rule=rec.check_split_rule(split_rule or rec.split_rules[0]), overlap=overlap,
                         smplx_model=str(Path(smplx_model).resolve()) if smplx_model else None,
                         smplx_model_sha256=sha256_file(smplx_model) if smplx_model else None)


def failed_before(wh: Warehouse) -> dict[str, str]:
    """take_id -> the commit id of its latest failed attempt (bad input, not I/O trouble)."""
    errors = wh.read("ingest_errors", ["take_id", "severity", "stage", "attempt_commit_id", "at"])
    rows = sorted(zip(*(errors.column(c).to_pylist() for c in errors.column_names)), key=lambda r: r[4])
    latest: dict[str, str] = {}
    for take_id, severity, stage, attempt, _ in rows:  # one row per failure event, not per frame
        if severity == "error" and stage != "io" and attempt:
            latest[take_id] = attempt
    return latest


@dataclass
class LakeState:
    """What the lake holds of the takes an ingest may skip: their commit ids, failed attempts, source stats."""

    committed: dict[str, str]  # take_id -> commit_id, of takes whose audio samples the lake holds too
    failed_before: dict[str, str]  # take_id -> commit id that failed (empty with --retry-failed)
    stats: dict[str, str]  # take_id -> the stat record of its sources (hashing skipped while it matches)

    @classmethod
    def read(cls, wh: Warehouse, retry_failed: bool = False) -> LakeState:
        """The state of an existing lake."""
        committed = wh.committed_commits()
        # takes stored by a gesturedb that kept only their audio's path: read again (same commit id) for samples
        for take_id in set(committed) - has_audio(wh.connection()):
            del committed[take_id]
        return cls(committed, {} if retry_failed else failed_before(wh), wh.source_stats())


def skip_reason(take_id: str, commit_id: str, committed: dict[str, str], failed: dict[str, str]) -> str | None:
    """Why a take whose sources and options give `commit_id` needs no reading, or None when it does."""
    if committed.get(take_id) == commit_id:
        return "unchanged"
    if failed.get(take_id) == commit_id:
        return "failed before, sources unchanged"
    return None


def all_unchanged(sources: list[TakeSource], state: LakeState, options: IngestOptions,
                  dataset: str) -> list[TakeOutcome] | None:
    """Every take's `skipped` outcome when none needs reading (a re-run on unchanged sources), else None.

    Files whose path, size and mtime match the stored stat record are not hashed, so this reads no file."""
    outcomes = []
    for source in sources:
        hashes, _ = source_hashes(source, state.stats.get(source.take_id))
        why = skip_reason(source.take_id, commit_id_for(hashes, options, PIPELINE_VERSION, dataset),
                          state.committed, state.failed_before)
        if why is None:
            return None
        outcomes.append(TakeOutcome(source.take_id, "skipped", why))
    return outcomes
