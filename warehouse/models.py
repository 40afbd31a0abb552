"""Encoder checkpoints and the `encoders` table: save, find and load trained or registered encoders."""
from __future__ import annotations

import hashlib
import io
import json
import threading
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from pipeline.contract import PIPELINE_VERSION
from pipeline.encoders.registry import (
    EncoderKind,
    StoredEncoder,
    encoder_kind,
    groups,
    kinds_of_group,
    pack_checkpoint,
    unpack_checkpoint,
)
from warehouse.files import read_file, write_file
from warehouse.store import Warehouse

_UNHASHED = {"history", "metrics"}  # timings and loss curves must not change an encoder's identity


@dataclass
class EncoderRecord:
    """One row of `encoders`."""

    encoder_id: str
    kind: str
    profile: str
    config: dict
    n_codes: int | None = None
    model_id: str | None = None
    weights_sha256: str | None = None
    train_fingerprint: str | None = None
    train_speakers: list[int] = field(default_factory=list)
    train_split: str | None = None
    train_takes: int = 0
    train_frames: int = 0
    metrics: dict = field(default_factory=dict)
    checkpoint: str | None = None
    created_at: datetime | None = None
    train_snapshot: int | None = None

    def row(self) -> dict:
        return {"encoder_id": self.encoder_id, "kind": self.kind, "profile": self.profile,
                "config_json": json.dumps(self.config, sort_keys=True), "n_codes": self.n_codes,
                "model_id": self.model_id, "weights_sha256": self.weights_sha256,
                "train_fingerprint": self.train_fingerprint, "train_speakers": self.train_speakers,
                "train_split": self.train_split, "train_takes": self.train_takes,
                "train_frames": self.train_frames, "metrics_json": json.dumps(self.metrics, sort_keys=True),
                "checkpoint": self.checkpoint, "pipeline_version": PIPELINE_VERSION,
                "created_at": self.created_at or datetime.now(timezone.utc), "train_snapshot": self.train_snapshot}


def _feed(h, obj) -> None:
    if isinstance(obj, dict):
        for k in sorted(obj, key=str):
            if k in _UNHASHED:
                continue
            h.update(f"<{k}>".encode())
            _feed(h, obj[k])
    elif isinstance(obj, (list, tuple)):
        for x in obj:
            _feed(h, x)
    elif hasattr(obj, "detach"):  # torch tensor
        _feed(h, obj.detach().cpu().contiguous().numpy())
    elif isinstance(obj, np.ndarray):
        h.update(str(obj.dtype).encode() + str(obj.shape).encode())
        h.update(np.ascontiguousarray(obj).tobytes())
    else:
        h.update(repr(obj).encode())


def encoder_id_for(kind: str, *parts) -> str:
    """Content id of an encoder: kind prefix + hash of its config and weights (history excluded)."""
    h = hashlib.sha256(kind.encode())
    for p in parts:
        _feed(h, p)
    return f"{encoder_kind(kind).id_prefix}-{h.hexdigest()[:12]}"


def save_encoder(wh: Warehouse, record: EncoderRecord, state: dict | None) -> EncoderRecord:
    """Write the checkpoint (torch.save of plain state) and the encoders row."""
    import torch

    from warehouse.rows import table_from_rows

    if state is not None:
        rel = f"models/{record.kind}/{record.encoder_id}.pt"  # under the files root: the folder or S3 prefix
        buffer = io.BytesIO()
        torch.save(pack_checkpoint(record.kind, state), buffer)
        write_file(wh.location, rel, buffer.getvalue())
        record.checkpoint = rel
    record.created_at = record.created_at or datetime.now(timezone.utc)
    wh.write_global("encoders", record.encoder_id, table_from_rows("encoders", [record.row()]))
    return record


def list_encoders(wh: Warehouse) -> list[EncoderRecord]:
    """Every registered encoder, oldest first."""
    rows = wh.read("encoders").to_pylist()
    out = [EncoderRecord(
        encoder_id=r["encoder_id"], kind=r["kind"], profile=r["profile"], config=json.loads(r["config_json"]),
        n_codes=r["n_codes"], model_id=r["model_id"], weights_sha256=r["weights_sha256"],
        train_fingerprint=r["train_fingerprint"], train_speakers=r["train_speakers"] or [],
        train_split=r["train_split"], train_takes=r["train_takes"] or 0, train_frames=r["train_frames"] or 0,
        metrics=json.loads(r["metrics_json"] or "{}"), checkpoint=r["checkpoint"], created_at=r["created_at"],
        train_snapshot=r.get("train_snapshot"))
        for r in rows]
    return sorted(out, key=lambda e: e.created_at)


def find_encoder(wh: Warehouse, group_or_kind: str, encoder_id: str | None = None,
                 encoders: list[EncoderRecord] | None = None) -> EncoderRecord:
    """The encoder with this id, or the newest of a kind (or of a --kind group such as 'audio').

    `encoders`: the warehouse's list, when the caller has read it already."""
    encoders = list_encoders(wh) if encoders is None else encoders
    if encoder_id:
        match = [e for e in encoders if e.encoder_id == encoder_id]
        if not match:
            raise ValueError(f"no encoder {encoder_id!r} in {wh.root}; known: "
                             f"{', '.join(e.encoder_id for e in encoders) or 'none'}")
        return match[0]
    is_group = group_or_kind in groups()
    kinds = {k.name for k in kinds_of_group(group_or_kind)} if is_group else {group_or_kind}
    match = [e for e in encoders if e.kind in kinds]
    if not match:
        raise ValueError(f"no {group_or_kind} encoder in {wh.root}: run `gesturedb train"
                         + (f" --kind {group_or_kind}" if is_group else "") + "` first")
    return match[-1]


def load_state(wh: Warehouse, record: EncoderRecord) -> dict:
    """The checkpoint of an encoder, loaded with weights_only=True."""
    import torch

    if record.checkpoint is None:
        raise ValueError(f"encoder {record.encoder_id} ({record.kind}) has no checkpoint")
    if Path(record.checkpoint).is_absolute():
        where, data = record.checkpoint, _read_or_none(lambda: Path(record.checkpoint).read_bytes())
    else:
        where = wh.location.files + record.checkpoint
        data = _read_or_none(lambda: read_file(wh.location, record.checkpoint))
    if data is None:
        raise FileNotFoundError(f"checkpoint {where} of encoder {record.encoder_id} is missing")
    return unpack_checkpoint(record.kind, torch.load(io.BytesIO(data), map_location="cpu", weights_only=True), where)


def _read_or_none(read) -> bytes | None:
    try:
        return read()
    except FileNotFoundError:
        return None


@dataclass
class LoadedEncoder:
    """An encoder's row, its kind and its model, loaded once per flow run and shared by the tasks."""

    kind: EncoderKind
    record: EncoderRecord
    model: object

    @property
    def encoder_id(self) -> str:
        return self.record.encoder_id


def load_encoder(wh: Warehouse, group: str, encoder_id: str | None = None) -> LoadedEncoder:
    """Find an encoder (newest of its group unless named) and load its model through its kind."""
    record = find_encoder(wh, group, encoder_id)
    kind = encoder_kind(record.kind)
    # kinds registered from a user file keep their weights there (an absolute path: rows of registered
    # vq-wav2vec files from before their weights were copied in); the others have a checkpoint of ours
    ours = record.checkpoint and not kind.from_checkpoint and not Path(record.checkpoint).is_absolute()
    state = load_state(wh, record) if ours else None
    stored = StoredEncoder(record.encoder_id, record.config, state, record.checkpoint, record.weights_sha256)
    return LoadedEncoder(kind, record, kind.load(stored))


# (lake, encoder id) -> the loaded encoder, per process, so that a task gets its model by id: a Dask worker loads
# each encoder once for all its tasks instead of every task carrying the model (the text encoder is ~90 MB) in
# the graph, and the flow's own threads share what the flow loaded. An id names its weights: no entry goes stale.
_LOADED: dict[tuple[str, str, str], LoadedEncoder] = {}
_LOADED_MOST = 8
_LOADED_LOCK = threading.Lock()


def _loaded_key(wh: Warehouse, encoder_id: str) -> tuple[str, str, str]:
    return (wh.location.catalog, wh.location.data_path, encoder_id)


def _remember(wh: Warehouse, enc: LoadedEncoder) -> None:
    """Under _LOADED_LOCK: keep `enc`, dropping the oldest beyond _LOADED_MOST (a long-lived worker meets many)."""
    _LOADED[_loaded_key(wh, enc.encoder_id)] = enc
    while len(_LOADED) > _LOADED_MOST:
        _LOADED.pop(next(iter(_LOADED)))


def keep_loaded(wh: Warehouse, enc: LoadedEncoder) -> LoadedEncoder:
    """Remember a loaded encoder for `loaded_encoder` in this process; returns it."""
    with _LOADED_LOCK:
        _remember(wh, enc)
    return enc


def forget_loaded(wh: Warehouse, encoder_ids: list[str]) -> None:
    """Drop these encoders from this process's loaded ones (a flow's own, once its run ends)."""
    with _LOADED_LOCK:
        for encoder_id in encoder_ids:
            _LOADED.pop(_loaded_key(wh, encoder_id), None)


def loaded_encoder(wh: Warehouse, encoder_id: str) -> LoadedEncoder:
    """The encoder `encoder_id`, loaded once per process (and lake)."""
    with _LOADED_LOCK:
        enc = _LOADED.get(_loaded_key(wh, encoder_id))
        if enc is None:  # loading under the lock: two threads of one worker load it once
            enc = load_encoder(wh, "", encoder_id)
            _remember(wh, enc)
    return enc
