"""PyTorch datasets of fixed-length windows straight from the warehouse (no export, no LMDB cache).

    from gesturedb.torch import WindowDataset, WindowStream, loader

    train = WindowDataset("wh", split="train", fields=("poses", "audio", "codes"))
    for batch in loader(train, batch_size=32, shuffle=True, num_workers=4):
        batch["poses"]  # (32, 240, 135) float32; batch["audio"] (32, 64000); batch["codes"] (32, 30) int64

`WindowDataset` is map-style: the DataLoader's sampler picks windows and each batch is one range query per
table (`__getitems__`). `WindowStream` is iterable: each DataLoader worker streams whole take ranges (its
share, by window count) in record batches, shuffled by take and through a buffer when asked. Both pin the
snapshot they were made at (or the one named): an ingest that commits while they train changes nothing
they read. Fields, shapes and the window grid are described in `warehouse/windows.py`.

Workers must not be forked from a process that has the catalog open: SQLite forbids carrying its open files
into a child, and a forked worker then reads a "malformed" catalog. `loader` is a DataLoader whose workers
start in the forkserver context; with a plain DataLoader pass `multiprocessing_context="forkserver"` (or spawn).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, IterableDataset, get_worker_info

from pipeline.contract import FRAMES_PER_WINDOW
from warehouse.store import Warehouse
from warehouse.windows import (
    FIELDS,
    PHASE_PARAMS,
    Vocabulary,
    WindowIndex,
    WindowReader,
    build_index,
    check_options,
    open_reader,
    shard_segments,
)

__all__ = ["FIELDS", "PHASE_PARAMS", "WORKER_CONTEXT", "Vocabulary", "WindowDataset", "WindowStream", "loader"]

WORKER_CONTEXT = "forkserver"  # workers start from a clean process, never a fork of one holding the catalog


def loader(dataset: Dataset, **kwargs) -> DataLoader:
    """A torch DataLoader over a window dataset whose workers (if any) start in WORKER_CONTEXT, not by fork."""
    if kwargs.get("num_workers", 0) > 0:
        kwargs.setdefault("multiprocessing_context", WORKER_CONTEXT)
    return DataLoader(dataset, **kwargs)


class _Windows:
    """What both datasets share: the index, built once in the constructing process, and a lazy reader."""

    def __init__(self, warehouse: str | Path | Warehouse, split: str = "train", speakers: list[int] | None = None,
                 snapshot: int | None = None, fields=("poses",), window: int = FRAMES_PER_WINDOW,
                 stride: int | None = None, encoders: dict[str, str] | None = None,
                 vocabulary: Vocabulary | str | Path | None = None, words_per: str = "frame"):
        wh = warehouse if isinstance(warehouse, Warehouse) else Warehouse(warehouse)
        check_options(fields, window, window if stride is None else stride, words_per)  # before a connection
        con = open_reader(wh.location) if wh.exists() else None
        try:
            self.index: WindowIndex = build_index(wh, split, speakers, snapshot, fields, window, stride, encoders,
                                                  vocabulary, words_per, con=con)
        except BaseException:
            if con is not None:
                con.close()
            raise
        # this process keeps the index's connection for its own reads; workers open theirs
        self.reader = WindowReader(self.index, con)

    @property
    def snapshot(self) -> int:
        """The lake snapshot every read sees."""
        return self.index.snapshot

    @property
    def vocabulary(self) -> Vocabulary | None:
        """The word ids of the `words` field (save it to read another split with the same ids)."""
        return self.index.vocabulary

    def _prepare(self) -> None:
        # one DuckDB thread per DataLoader worker: the workers are the parallelism
        self.reader.threads = 1 if get_worker_info() is not None else None


def _tensor(value) -> torch.Tensor:
    """A numpy value as a tensor sharing its memory (0-d for the window, take_index and start_frame numbers)."""
    return torch.from_numpy(np.ascontiguousarray(value)) if np.ndim(value) else torch.tensor(value)


def _tensors(arrays: dict[str, np.ndarray], j: int | None = None) -> dict[str, torch.Tensor]:
    return {k: _tensor(v if j is None else v[j]) for k, v in arrays.items()}


class WindowDataset(_Windows, Dataset):
    """Map-style: window i -> dict of tensors (one per field, plus window, take_index and start_frame)."""

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        i = int(i)
        if i < 0:
            i += len(self)
        return self.__getitems__([i])[0]

    def __getitems__(self, indices) -> list[dict[str, torch.Tensor]]:
        """A batch of windows with one query per table (the DataLoader calls this with a batch's indices)."""
        self._prepare()
        arrays = self.reader.read(np.asarray(list(indices), np.int64))
        return [_tensors(arrays, j) for j in range(len(arrays["window"]))]


class WindowStream(_Windows, IterableDataset):
    """Iterable: the windows of each DataLoader worker's takes, streamed in take order (or shuffled).

    `shuffle` reorders the take ranges (by `seed` and `set_epoch`) and mixes windows through a buffer of
    `buffer` windows; every window still comes exactly once per epoch, from one worker.
    """

    def __init__(self, *args, shuffle: bool = False, seed: int = 0, buffer: int = 256, **kwargs):
        if buffer < 1:
            raise ValueError(f"buffer must be at least 1 window, not {buffer}")
        super().__init__(*args, **kwargs)
        self.shuffle, self.seed, self.buffer, self.epoch = shuffle, int(seed), int(buffer), 0

    def __len__(self) -> int:
        return len(self.index)

    def set_epoch(self, epoch: int) -> None:
        """Shuffle differently in this epoch (call it before iterating, as with DistributedSampler)."""
        self.epoch = int(epoch)

    def shards(self, workers: int) -> list[np.ndarray]:
        """The segments each of `workers` workers reads this epoch."""
        order = np.arange(len(self.index.segments))
        if self.shuffle:  # the same permutation in every worker: together they cover each segment once
            order = np.random.default_rng([self.seed, self.epoch]).permutation(order)
        return shard_segments(self.index, workers, order)

    def __iter__(self):
        self._prepare()
        info = get_worker_info()
        worker, workers = (info.id, info.num_workers) if info is not None else (0, 1)
        mine = self.shards(workers)[worker]
        items = (item for segment in mine for item in self.reader.stream(int(segment)))
        if self.shuffle:
            items = _buffered(items, self.buffer, np.random.default_rng([self.seed, self.epoch, worker]))
        for item in items:
            yield _tensors(item)


def _buffered(items, size: int, rng: np.random.Generator):
    """Items in a random order drawn from a buffer of `size`."""
    buf = []
    for item in items:
        if len(buf) < size:
            buf.append(item)
            continue
        k = int(rng.integers(size))
        buf[k], item = item, buf[k]
        yield item
    for k in rng.permutation(len(buf)):
        yield buf[k]
