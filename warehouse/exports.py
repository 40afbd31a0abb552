"""Gather what `gesturedb export` writes: one sequence per split range of a take (npz, h5), or whole BEAT2 takes.

Reads go through the catalog (at a snapshot when one is named); the file layouts are pipeline/formats/exports.py's.
Each take is read once (poses, audio, words and its encoders' rows), then cut into its ranges, so memory holds
one take at a time. An export is checked whole (check_beat2, check_encoded) before its first byte, written into a
temporary beside its target and renamed into place at the end (pipeline/formats/atomic.py).
"""
from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.contract import (
    AUDIO_GROUPS,
    AUDIO_HOP,
    FPS,
    FRAMES_PER_CODE,
    SAMPLE_RATE,
    STEPS_PER_WINDOW,
    WINDOW_SAMPLES,
    WINDOW_SECONDS,
    frame_to_sample,
)
from pipeline.formats.atomic import atomic_output
from pipeline.formats.export_formats import export_format, formats_where
from pipeline.formats.exports import (
    BEAT2_SPLIT_TYPES,
    ENCODER_GROUPS,
    PHASE_KEYS,
    Beat2Take,
    Beat2Writer,
    ExportSequence,
    H5Writer,
    NpzWriter,
    h5_manifest_path,
)
from pipeline.motion.joint_maps import SMPLX, joint_map
from pipeline.motion.smplx_poses import smplx_motion_from_poses
from warehouse.features import load_poses, speaker_skeleton, take_audio
from warehouse.lake import table_ref as at
from warehouse.store import Warehouse

_EPS_S = 1e-6  # split bounds are stored in seconds; a frame boundary compares equal within this


@dataclass(frozen=True)
class ExportTake:
    """A committed take, with what an export needs to know of it."""

    take_id: str
    speaker_id: int
    commit_id: str
    n_frames: int
    joint_map: str
    dataset: str
    skeleton_id: str
    rotation_convention: str


@dataclass(frozen=True)
class ExportRange:
    """One split range of a take, as 60 fps frames [f0, f1)."""

    take: ExportTake
    split: str
    f0: int
    f1: int


@dataclass
class ExportSummary:
    """What an export wrote."""

    format: str
    path: Path
    sequences: int
    takes: int
    frames: int
    encoder_ids: dict[str, str]

    @property
    def seconds(self) -> float:
        return self.frames / FPS


def export_ranges(wh: Warehouse, split: str | None = None, speakers: list[int] | None = None,
                  snapshot: int | None = None) -> list[ExportRange]:
    """Every split range (of one split, or all) of the chosen speakers' takes, sorted by take and start."""
    con = wh.connection()
    known = [r[0] for r in con.execute(f"SELECT DISTINCT split FROM {at('splits', snapshot)} ORDER BY 1").fetchall()]
    if split is not None and split not in known:
        raise ValueError(f"no split {split!r} in warehouse {wh.root}; its splits are {', '.join(known) or 'none'}")
    sql = (f"SELECT t.take_id, t.speaker_id, t.commit_id, t.n_frames, coalesce(t.joint_map, 'beat'), "
           f"coalesce(t.dataset, 'beat'), t.skeleton_id, coalesce(t.rotation_convention, 'physical'), "
           f"s.split, s.start_s, s.end_s FROM {at('splits', snapshot, 's')} "
           f"JOIN {at('takes', snapshot, 't')} USING (take_id) WHERE (s.split = $split OR $split IS NULL)")
    params: dict = {"split": split}
    if speakers:
        sql += " AND list_contains($speakers, t.speaker_id)"
        params["speakers"] = [int(s) for s in speakers]
    rows = con.execute(sql + " ORDER BY t.take_id, s.start_s", params).fetchall()
    out = []
    for *take, name, start_s, end_s in rows:  # one row per split range: a handful per take
        info = ExportTake(*take)
        f0, f1 = round(start_s * FPS), min(info.n_frames, round(end_s * FPS))
        if f1 > f0:
            out.append(ExportRange(info, name, f0, f1))
    if not out:
        of = f" of speaker(s) {', '.join(map(str, speakers))}" if speakers else ""
        raise ValueError(f"no takes{of} in split {split!r} of warehouse {wh.root}" if split else
                         f"no takes{of} with a split in warehouse {wh.root}")
    return out


def current_encoders(wh: Warehouse, snapshot: int | None = None) -> dict[str, str]:
    """group -> the newest encoder of each exported group (gesture, phase, audio, text) the warehouse has."""
    from pipeline.encoders.registry import kinds_of_group

    rows = wh.connection().execute(f"SELECT encoder_id, kind FROM {at('encoders', snapshot)} "
                                   "ORDER BY created_at, encoder_id").fetchall()
    out = {}
    for group in ENCODER_GROUPS:
        kinds = {k.name for k in kinds_of_group(group)}
        found = [e for e, kind in rows if kind in kinds]
        if found:
            out[group] = found[-1]  # the newest, as search_db.choose_encoders picks it
    return out


def _words(wh: Warehouse, take_id: str, snapshot: int | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = wh.connection().execute(f"SELECT start_s, end_s, word FROM {at('words', snapshot)} WHERE take_id = ? "
                                "ORDER BY word_index", [take_id]).fetchnumpy()
    return (np.asarray(t["start_s"], np.float64), np.asarray(t["end_s"], np.float64),
            np.asarray(t["word"], dtype=object))


def _fixed(column) -> np.ndarray:
    """A list column of equal-length rows as (rows, width) float32."""
    arr = column.combine_chunks()
    flat = np.asarray(arr.flatten().to_numpy(zero_copy_only=False), np.float32)
    return flat.reshape(len(arr), -1)


# group -> the derived table its encoder writes, and what its rows are called in messages
_DERIVED = {"gesture": ("gesture_codes", "codes"), "phase": ("phase", "frames"),
            "audio": ("audio_units", "audio unit steps"), "text": ("text_context", "text contexts")}


def _audio_windows(take: ExportTake) -> int:
    return max(1, -(-frame_to_sample(take.n_frames) // WINDOW_SAMPLES))  # as audio_windows cuts them


def _expected_rows(group: str, take: ExportTake) -> int:
    """How many rows of `group`'s derived table a wholly encoded take has."""
    if group == "phase":
        return take.n_frames
    if group == "audio":
        return _audio_windows(take) * STEPS_PER_WINDOW
    return take.n_frames // FRAMES_PER_CODE  # gesture codes, text contexts: one per code


def _incomplete(take: ExportTake, encoder_id: str, group: str, found: int, more: int = 0) -> ValueError:
    table, what = _DERIVED[group]
    others = f" (and {more} more take{'s' if more > 1 else ''})" if more else ""
    return ValueError(f"take {take.take_id}{others}: encoder {encoder_id} ({table}) has {found} of its "
                      f"{_expected_rows(group, take)} {what}: run `gesturedb encode`, or export with --no-encoded")


def check_encoded(wh: Warehouse, ranges: list[ExportRange], encoders: dict[str, str],
                  snapshot: int | None = None) -> None:
    """Refuse, before anything is written, an export whose takes `encoders` have not wholly encoded.

    One count per encoder of its rows of every exported take's current commit; the first take (by id) that lacks
    rows is named, with how many more do.
    """
    takes = {r.take.take_id: r.take for r in ranges}
    ids = sorted(takes)
    con = wh.connection()
    for group, encoder_id in encoders.items():
        table, _ = _DERIVED[group]
        rows = con.execute(f"SELECT take_id, take_commit_id, count(*) FROM {at(table, snapshot)} "
                           "WHERE encoder_id = $e AND list_contains($t, take_id) GROUP BY 1, 2",
                           {"e": encoder_id, "t": ids}).fetchall()
        counts = {(t, c): n for t, c, n in rows}
        bad = [(takes[t], counts.get((t, takes[t].commit_id), 0)) for t in ids]
        bad = [(take, n) for take, n in bad if n != _expected_rows(group, take)]
        if bad:
            raise _incomplete(bad[0][0], encoder_id, group, bad[0][1], len(bad) - 1)


def _derived(wh: Warehouse, group: str, columns: str, order: str, take: ExportTake, encoder_id: str,
             snapshot: int | None):
    """One encoder's rows of a take (of its current commit) in a derived table, refused unless complete."""
    table, _ = _DERIVED[group]
    t = wh.connection().sql(
        f"SELECT {columns} FROM {at(table, snapshot)} WHERE take_id = $t AND encoder_id = $e "
        f"AND take_commit_id = $c ORDER BY {order}",
        params={"t": take.take_id, "e": encoder_id, "c": take.commit_id}).to_arrow_table()
    if t.num_rows != _expected_rows(group, take):
        raise _incomplete(take, encoder_id, group, t.num_rows)
    return t


@dataclass
class _TakeEncoded:
    """A whole take's derived arrays, before they are cut into its ranges."""

    codes: np.ndarray | None = None  # (C,) int16
    phase: dict[str, np.ndarray] | None = None  # key -> (F, 8) float32
    units: np.ndarray | None = None  # (W, steps, 2) int16
    text: np.ndarray | None = None  # (C, 384) float32


def _take_encoded(wh: Warehouse, take: ExportTake, encoders: dict[str, str], snapshot: int | None) -> _TakeEncoded:
    out = _TakeEncoded()
    if "gesture" in encoders:
        t = _derived(wh, "gesture", "code", "code_index", take, encoders["gesture"], snapshot)
        out.codes = t.column("code").to_numpy().astype(np.int16)
    if "phase" in encoders:
        t = _derived(wh, "phase", ", ".join(f'"{k}"' for k in PHASE_KEYS), "frame", take, encoders["phase"],
                     snapshot)
        out.phase = {k: _fixed(t.column(k)) for k in PHASE_KEYS}
    if "audio" in encoders:
        t = _derived(wh, "audio", "g0, g1", '"window", step', take, encoders["audio"], snapshot)
        units = np.stack([t.column("g0").to_numpy(), t.column("g1").to_numpy()], -1).astype(np.int16)
        out.units = units.reshape(_audio_windows(take), STEPS_PER_WINDOW, AUDIO_GROUPS)
    if "text" in encoders:
        t = _derived(wh, "text", "embedding", "code_index", take, encoders["text"], snapshot)
        out.text = _fixed(t.column("embedding"))
    return out


def _cut_encoded(enc: _TakeEncoded, take: ExportTake, f0: int, f1: int) -> dict[str, np.ndarray]:
    """The derived arrays of frames [f0, f1): whole codes inside it, its frames, the unit windows inside it."""
    out: dict[str, np.ndarray] = {}
    j0 = -(-f0 // FRAMES_PER_CODE)  # the first code that starts inside the range
    j1 = min(f1 // FRAMES_PER_CODE, take.n_frames // FRAMES_PER_CODE)
    if enc.codes is not None:
        out["codes"] = enc.codes[j0:max(j0, j1)]
        out["code_offset"] = np.array(j0 * FRAMES_PER_CODE - f0, np.int32)  # frame of the range codes[0] starts at
    if enc.phase is not None:
        out.update({k: v[f0:f1] for k, v in enc.phase.items()})
    if enc.units is not None:
        # windows that lie inside the range (the take's last, zero-padded window ends at the take's end), and of
        # their steps those that start inside it
        start_s, end_s, take_s = f0 / FPS, f1 / FPS, take.n_frames / FPS
        w = np.arange(enc.units.shape[0])
        w_start = w * float(WINDOW_SECONDS)
        inside = (w_start >= start_s - _EPS_S) & (np.minimum(w_start + WINDOW_SECONDS, take_s) <= end_s + _EPS_S)
        step_s = w_start[inside, None] + np.arange(STEPS_PER_WINDOW)[None] * (AUDIO_HOP / SAMPLE_RATE) - start_s
        keep = step_s.ravel() < end_s - start_s - _EPS_S
        out["audio_units"] = enc.units[inside].reshape(-1, AUDIO_GROUPS)[keep]
        out["audio_unit_start_s"] = step_s.ravel()[keep]
    if enc.text is not None:
        out["text_embedding"] = enc.text[j0:max(j0, j1)]
    return out


def _by_take(ranges: list[ExportRange]) -> dict[str, list[ExportRange]]:
    grouped: dict[str, list[ExportRange]] = {}
    for r in ranges:
        grouped.setdefault(r.take.take_id, []).append(r)
    return grouped


def iter_sequences(wh: Warehouse, ranges: list[ExportRange], encoders: dict[str, str],
                   snapshot: int | None = None) -> Iterator[ExportSequence]:
    """The sequences of `ranges`, each take read once (its poses, audio, words and `encoders`' rows)."""
    for take_id, take_ranges in _by_take(ranges).items():  # a loop over takes; frames are cut by slicing
        take = take_ranges[0].take
        poses = load_poses(wh, [take_id], snapshot)[take_id]
        audio = take_audio(wh, take_id, snapshot)
        starts, ends, words = _words(wh, take_id, snapshot)
        enc = _take_encoded(wh, take, encoders, snapshot)
        jm = joint_map(take.joint_map)
        for r in take_ranges:
            a, b = r.f0 / FPS, r.f1 / FPS
            inside = (ends > a) & (starts < b)  # words that overlap the range, clipped to it
            yield ExportSequence(
                take_id=take_id, speaker_id=take.speaker_id, split=r.split, start_frame=r.f0,
                poses=poses[r.f0:r.f1], joint_map=jm, audio=audio[frame_to_sample(r.f0):frame_to_sample(r.f1)],
                word_start=np.clip(starts[inside], a, b) - a, word_end=np.clip(ends[inside], a, b) - a,
                words=[str(w) for w in words[inside]], encoded=_cut_encoded(enc, take, r.f0, r.f1),
                encoder_ids=dict(encoders))


def check_beat2(wh: Warehouse, ranges: list[ExportRange], snapshot: int | None = None) -> dict[str, str]:
    """take id -> its one split, refusing takes that are not SMPL-X or whose ranges lie in several splits."""
    not_smplx = sorted({(r.take.take_id, r.take.joint_map) for r in ranges if r.take.joint_map != SMPLX.name})
    if not_smplx:
        take_id, name = not_smplx[0]
        more = f" (and {len(not_smplx) - 1} more takes)" if len(not_smplx) > 1 else ""
        raise ValueError(f"--format beat2 writes SMPL-X archives, but take {take_id}{more} has joint map {name!r}: "
                         f"only takes with joint map {SMPLX.name!r} (ingested with --dataset beat2) can be exported "
                         "as beat2; use --format npz or h5")
    ids = sorted({r.take.take_id for r in ranges})
    rows = wh.connection().execute(f"SELECT take_id, list(DISTINCT split ORDER BY split) FROM "
                                   f"{at('splits', snapshot)} WHERE list_contains(?, take_id) GROUP BY 1",
                                   [ids]).fetchall()
    splits = dict(rows)
    for take_id in ids:
        if len(splits[take_id]) != 1:
            raise ValueError(f"take {take_id} has ranges in splits {', '.join(splits[take_id])}; BEAT2 splits whole "
                             "takes: export it with --format npz or h5")
        if splits[take_id][0] not in BEAT2_SPLIT_TYPES:
            raise ValueError(f"take {take_id} is in split {splits[take_id][0]!r}; BEAT2's train_test_split.csv "
                             f"types are {', '.join(BEAT2_SPLIT_TYPES)}")
    return {t: s[0] for t, s in splits.items()}


def iter_beat2_takes(wh: Warehouse, ranges: list[ExportRange], splits: dict[str, str], fps: float = FPS,
                     snapshot: int | None = None) -> Iterator[Beat2Take]:
    """The whole takes of `ranges` as BEAT2 takes, in the splits check_beat2 gave: archive, speech, words."""
    skeletons: dict[str, object] = {}
    for take_id, take_ranges in _by_take(ranges).items():  # a loop over takes
        take = take_ranges[0].take
        if take.skeleton_id not in skeletons:
            skeletons[take.skeleton_id] = speaker_skeleton(wh, take.speaker_id, take.skeleton_id)
        sk = skeletons[take.skeleton_id]
        poses = load_poses(wh, [take_id], snapshot)[take_id]
        motion = smplx_motion_from_poses(poses, joint_map(take.joint_map), sk.names, sk.channels, sk.reference_row,
                                         take.rotation_convention, fps)
        audio = take_audio(wh, take_id, snapshot)
        # whole samples covering every frame, so that ingesting the export cuts it to the same frame count
        need = -(-take.n_frames * SAMPLE_RATE // FPS)
        audio = np.concatenate([audio, np.zeros(max(0, need - len(audio)), np.float32)])[:max(need, 1)]
        starts, ends, words = _words(wh, take_id, snapshot)
        yield Beat2Take(take_id, splits[take_id], motion, audio, starts, ends, [str(w) for w in words])


def export_warehouse(wh: Warehouse, fmt: str, out: Path, split: str | None = None,
                     speakers: list[int] | None = None, snapshot: int | None = None, encoded: bool = True,
                     fps: float = FPS) -> ExportSummary:
    """Write the chosen split ranges as `fmt` (npz folder, h5 file or beat2 folder) at `out`, whole or not at all.

    Everything that can be checked is checked before the first byte (the split, the takes' joint maps for beat2,
    every take's encoder rows). The files go to a temporary beside `out` (pipeline/formats/atomic.py) that replaces
    `out` at the end (an existing folder or file at `out` is replaced: the command line refuses that without
    --force); a failure removes the temporary and leaves `out` as it was.
    """
    spec = export_format(fmt)
    out = Path(out)
    ranges = export_ranges(wh, split, speakers, snapshot)
    takes = {r.take.take_id: r.take for r in ranges}
    if spec.whole_takes:  # whole takes in a dataset's own layout: no encoder output, any frame rate
        TAKE_EXPORTS[fmt](wh, ranges, out, fps, snapshot)
        return ExportSummary(fmt, out, len(takes), len(takes), sum(t.n_frames for t in takes.values()), {})
    encoders = current_encoders(wh, snapshot) if encoded else {}
    check_encoded(wh, ranges, encoders, snapshot)  # a take an encoder lacks stops the export before any byte
    n, frames = SEQUENCE_EXPORTS[fmt](wh, ranges, out, encoders, snapshot)
    return ExportSummary(fmt, out, n, len(takes), frames, encoders)


def _export_beat2(wh: Warehouse, ranges: list[ExportRange], out: Path, fps: float, snapshot: int | None) -> None:
    """Whole SMPL-X takes in BEAT2's layout, a folder."""
    splits = check_beat2(wh, ranges, snapshot)  # refuse before anything is written
    with atomic_output(out, folder=True) as tmp:
        writer = Beat2Writer(tmp)
        for take in iter_beat2_takes(wh, ranges, splits, fps, snapshot):
            writer.add(take)
        writer.close()


def _export_npz(wh: Warehouse, ranges: list[ExportRange], out: Path, encoders: dict[str, str],
                snapshot: int | None) -> tuple[int, int]:
    """A folder of an npz file per sequence and its manifest: (sequences, frames)."""
    with atomic_output(out, folder=True) as tmp:
        return _write_sequences(NpzWriter(tmp), wh, ranges, encoders, snapshot)


def _export_h5(wh: Warehouse, ranges: list[ExportRange], out: Path, encoders: dict[str, str],
               snapshot: int | None) -> tuple[int, int]:
    """The HDF5 file, then its manifest (the manifest last: it says the export is whole): (sequences, frames)."""
    with atomic_output(h5_manifest_path(out)) as manifest, atomic_output(out) as tmp:
        return _write_sequences(H5Writer(tmp, manifest), wh, ranges, encoders, snapshot)


# The gathering of each export format (pipeline.formats.export_formats), by what it writes.
TAKE_EXPORTS = {"beat2": _export_beat2}
SEQUENCE_EXPORTS = {"npz": _export_npz, "h5": _export_h5}
assert (set(TAKE_EXPORTS), set(SEQUENCE_EXPORTS)) == (set(formats_where(True)), set(formats_where(False))), \
    "every export format of pipeline/formats/export_formats.py needs its export here"


def _write_sequences(writer: NpzWriter | H5Writer, wh: Warehouse, ranges: list[ExportRange],
                     encoders: dict[str, str], snapshot: int | None) -> tuple[int, int]:
    """Every sequence of `ranges` through `writer`, then its manifest; returns (sequences, frames)."""
    n = frames = 0
    try:
        for seq in iter_sequences(wh, ranges, encoders, snapshot):
            writer.add(seq)
            n, frames = n + 1, frames + seq.n_frames
    except BaseException:
        writer.close(complete=False)  # an HDF5 file is closed; no manifest says the export is whole
        raise
    writer.close()
    return n, frames
