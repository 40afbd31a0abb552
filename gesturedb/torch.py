"""PyTorch datasets of fixed-length windows from the warehouse, through a memory-mapped cache of their fields.

    from gesturedb.torch import WindowDataset, WindowStream, loader

    train = WindowDataset("wh", split="train", fields=("poses", "audio", "codes"))
    for batch in loader(train, batch_size=32, shuffle=True, num_workers=4):
        batch["poses"]  # (32, 240, 135) float32; batch["audio"] (32, 64000); batch["codes"] (32, 30) int64

`WindowDataset` is map-style: the DataLoader's sampler picks windows and `__getitems__` cuts a batch.
`WindowStream` is iterable: each DataLoader worker reads whole take ranges (its share, by window count),
shuffled when asked. Both pin the snapshot they were made at (or the one named): an ingest that commits while
they train changes nothing they read. Fields and shapes are described in `warehouse/window_fields.py`, the window grid in `warehouse/window_index.py`.

By default (`cache=None`: on for a local lake) the constructor builds, once per key, a cache of the split's
fields (`warehouse/window_cache.py`: one memory-mapped .npy file per field, filled by WindowReader), and a batch
is one np.take per field from it, cut in the process that iterates. `cache=False` reads every
batch from the lake as before: one range query per table (`__getitems__`), or record batches per take range
(`WindowStream`, mixed through a buffer of `buffer` windows).

`loader` is a DataLoader with persistent workers and a collate that takes a cached batch as it is. Workers of a
cached dataset are forked (they never open the catalog: a script needs no `__main__` guard); workers that read
the lake start by forkserver, since a worker forked from a process with the SQLite catalog open reads a
"malformed" catalog, and `loader` then refuses, in one line, a script that would start them unguarded.
"""
from __future__ import annotations

import ast
import copy
import multiprocessing
import operator
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, IterableDataset, default_collate, get_worker_info

from pipeline.contract import FRAMES_PER_WINDOW
from warehouse.store import Warehouse
from warehouse.vocabulary import Vocabulary
from warehouse.window_cache import WindowCache, open_cache
from warehouse.window_fields import FIELDS, PHASE_PARAMS, check_options
from warehouse.window_index import WindowIndex, build_index, open_reader, shard_segments
from warehouse.window_reader import WindowReader

__all__ = ["FIELDS", "PHASE_PARAMS", "WORKER_CONTEXT", "Vocabulary", "WindowDataset", "WindowStream", "collate",
           "loader"]

WORKER_CONTEXT = "forkserver"  # workers that read the lake start from a clean process, never a fork of one holding the catalog
CACHED_WORKER_CONTEXT = "fork" if "fork" in multiprocessing.get_all_start_methods() else WORKER_CONTEXT


def loader(dataset: Dataset, **kwargs) -> DataLoader:
    """A torch DataLoader over a window dataset: persistent workers (if any), `collate`, and workers forked for
    a cached dataset or started in WORKER_CONTEXT for one that reads the lake.

    With the cache, workers pass only the window ids of each batch and the batch is cut from the memory-mapped
    cache in the process that iterates: one copy, where copying it into shared memory in a worker and passing
    it would cost more than cutting it."""
    kwargs.setdefault("collate_fn", collate)
    cached = getattr(dataset, "cache", None) is not None
    if kwargs.get("num_workers", 0) > 0:
        kwargs.setdefault("persistent_workers", True)
        context = kwargs.setdefault("multiprocessing_context",
                                    CACHED_WORKER_CONTEXT if cached else WORKER_CONTEXT)
        _check_main_guard(context)
        if cached and kwargs["collate_fn"] is collate:
            ids_only = copy.copy(dataset)  # shares the index, the cache and the stream's epoch counter
            ids_only._ids_only = True
            return _CachedLoader(ids_only, **kwargs)
    return DataLoader(dataset, **kwargs)


class _Ids:
    """A batch's window ids, from a worker of a cached dataset (the iterating process cuts the batch)."""

    def __init__(self, ids: np.ndarray):
        self.ids = ids


class _CachedLoader(DataLoader):
    """A DataLoader whose workers give window ids, cut into batches from the cache as they are iterated."""

    def __iter__(self):
        for batch in super().__iter__():
            yield self.dataset._batch(batch.ids, ids_only=False).tensors if isinstance(batch, _Ids) else batch


def _check_main_guard(context) -> None:
    """Refuse workers that start by spawn or forkserver from a script's unguarded top level (each would
    import the script again and run it) with one line saying what to add."""
    method = context if isinstance(context, str) else getattr(context, "_name", None)
    if method == "fork":
        return
    main = sys.modules.get("__main__")
    path = getattr(main, "__file__", None)
    if main is None or not path or not str(path).endswith(".py"):
        return  # an interactive session, python -c or a notebook: nothing is imported again
    frame = sys._getframe(1)
    while frame is not None and not (frame.f_code.co_name == "<module>" and frame.f_globals is main.__dict__):
        frame = frame.f_back
    if frame is None:
        return  # the script has finished running its top level
    try:
        tree = ast.parse(Path(path).read_text())
    except (OSError, SyntaxError, ValueError):
        return
    line = frame.f_lineno
    for node in tree.body:
        if isinstance(node, ast.If) and "__main__" in ast.unparse(node.test) and "__name__" in ast.unparse(node.test) \
                and node.lineno <= line <= (node.end_lineno or node.lineno):
            return
    raise RuntimeError(f"{path}:{line} starts DataLoader workers by {method} at the script's top level: put the "
                       "code that iterates the loader under `if __name__ == \"__main__\":` (each worker imports "
                       "the script again)")


class WindowBatch(Sequence):
    """A batch `__getitems__` cut: `collate` returns its tensors as they are; default_collate sees windows."""

    def __init__(self, tensors: dict[str, torch.Tensor]):
        self.tensors = tensors

    def __len__(self) -> int:
        return len(self.tensors["window"])

    def __getitem__(self, j):
        if isinstance(j, slice):
            return [self[k] for k in range(*j.indices(len(self)))]
        return {k: v[j] for k, v in self.tensors.items()}


class _Pick(Mapping):
    """One window of a cached stream: `collate` cuts a batch of them with one take per field; reading a key
    (a plain DataLoader, a loop over the stream) reads the window alone."""

    __slots__ = ("owner", "window", "_item")

    def __init__(self, owner: _Windows, window: int):
        self.owner, self.window, self._item = owner, window, None

    def _read(self) -> dict[str, torch.Tensor]:
        if self._item is None:
            self._item = self.owner._batch(np.array([self.window], np.int64), ids_only=False)[0]
        return self._item

    def __getitem__(self, key):
        return self._read()[key]

    def __iter__(self):
        return iter(self._read())

    def __len__(self) -> int:
        return len(self._read())


def collate(batch):
    """default_collate, except for a cached batch (as it is) and cached stream windows (one take per field)."""
    if isinstance(batch, (WindowBatch, _Ids)):
        return batch.tensors if isinstance(batch, WindowBatch) else batch
    if isinstance(batch, list) and batch and isinstance(batch[0], _Pick):
        owner = batch[0].owner
        if all(p.owner is owner for p in batch):
            out = owner._batch(np.fromiter((p.window for p in batch), np.int64, len(batch)))
            return out.tensors if isinstance(out, WindowBatch) else out
    return default_collate(batch)


_TORCH_DTYPES = {"float32": torch.float32, "int64": torch.int64}


def _empty(shape: tuple[int, ...], dtype: str, shared: bool) -> torch.Tensor:
    """A tensor to fill, in shared memory when it goes to another process (as default_collate does in a
    worker: the tensor is then passed without a copy)."""
    t = torch.empty(0, dtype=_TORCH_DTYPES[dtype])
    if not shared:
        return torch.empty(shape, dtype=t.dtype)
    n = int(np.prod(shape, dtype=np.int64))
    storage = t._typed_storage()._new_shared(n, device=t.device)
    return t.new(storage).view(shape)


class _Windows:
    """What both datasets share: the index, built once in the constructing process, and a lazy reader."""

    def __init__(self, warehouse: str | Path | Warehouse, split: str = "train", speakers: list[int] | None = None,
                 snapshot: int | None = None, fields=("poses",), window: int = FRAMES_PER_WINDOW,
                 stride: int | None = None, encoders: dict[str, str] | None = None,
                 vocabulary: Vocabulary | str | Path | None = None, words_per: str = "frame",
                 cache: bool | None = None, cache_root: str | Path | None = None):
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
        # the cache: None (default) is on where the lake has a place for it (a local lake, or cache_root)
        self.cache: WindowCache | None = None
        if cache or cache is None:
            self.cache = open_cache(self.index, self.reader, cache_root)
            if self.cache is None and cache:
                raise ValueError(f"the lake at {wh.location.files} is not local: pass cache_root=<a local folder> "
                                 "to keep its window cache there, or cache=None/False to read the lake")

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

    _ids_only = False  # set on loader's copy of a cached dataset: its workers pass window ids

    def _batch(self, ids: np.ndarray, ids_only: bool | None = None) -> WindowBatch | _Ids:
        """Windows `ids` from the cache, in shared memory when this is a DataLoader worker (or their ids alone)."""
        if self._ids_only if ids_only is None else ids_only:
            return _Ids(ids)
        shared = get_worker_info() is not None
        out = {name: _empty((len(ids), *self.cache.window_shape(name)), self.cache.layout[name].dtype, shared)
               for name in self.index.fields}
        arrays = self.cache.read(ids, {name: t.numpy() for name, t in out.items()})
        for name in ("window", "take_index", "start_frame"):
            out[name] = torch.from_numpy(np.array(arrays[name], np.int64))
        return WindowBatch(out)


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
        i = _window_number(i)
        if i < 0:
            i += len(self)
        return self.__getitems__([i])[0]

    def __getitems__(self, indices) -> Sequence[dict[str, torch.Tensor]]:
        """A batch of windows (the DataLoader calls this with a batch's indices): one np.take per field from the
        cache, or one query per table without it."""
        ids = _window_numbers(indices)
        if self.cache is not None:
            return self._batch(ids)
        self._prepare()
        arrays = self.reader.read(ids)
        return [_tensors(arrays, j) for j in range(len(arrays["window"]))]


def _window_number(i) -> int:
    """An integer window index; a float, a bool or anything else is refused."""
    if isinstance(i, (bool, np.bool_)) or (isinstance(i, torch.Tensor) and i.dtype == torch.bool):
        raise TypeError(f"window indices must be integers, not {type(i).__name__}")
    try:
        return operator.index(i)
    except TypeError:
        raise TypeError(f"window indices must be integers, not {type(i).__name__} ({i!r})") from None


def _window_numbers(indices) -> np.ndarray:
    """Integer window indices as int64 (a batch from a sampler is a list of ints)."""
    ids = np.asarray(indices.numpy() if isinstance(indices, torch.Tensor) else list(indices))
    if ids.size and ids.dtype.kind not in "iu":
        raise TypeError(f"window indices must be integers, not {ids.dtype} values")
    return ids.astype(np.int64).reshape(-1)


class WindowStream(_Windows, IterableDataset):
    """Iterable: the windows of each DataLoader worker's takes, streamed in take order (or shuffled).

    `shuffle` reorders the take ranges (by `seed` and `set_epoch`) and mixes each worker's windows: all of them
    (a permutation) with the cache, through a buffer of `buffer` windows without it; every window still comes
    exactly once per epoch, from one worker. `set_epoch` reaches persistent workers (a shared counter).
    """

    def __init__(self, *args, shuffle: bool = False, seed: int = 0, buffer: int = 256, **kwargs):
        if buffer < 1:
            raise ValueError(f"buffer must be at least 1 window, not {buffer}")
        super().__init__(*args, **kwargs)
        self.shuffle, self.seed, self.buffer = shuffle, int(seed), int(buffer)
        self._epoch = torch.zeros(1, dtype=torch.int64).share_memory_()  # seen by workers that persist

    @property
    def epoch(self) -> int:
        return int(self._epoch[0])

    def __len__(self) -> int:
        return len(self.index)

    def set_epoch(self, epoch: int) -> None:
        """Shuffle differently in this epoch (call it before iterating, as with DistributedSampler)."""
        self._epoch[0] = int(epoch)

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
        if self.cache is not None:
            ids = (np.concatenate([self.index.segment_windows(int(s)) for s in mine]) if len(mine)
                   else np.zeros(0, np.int64))
            if self.shuffle:
                ids = np.random.default_rng([self.seed, self.epoch, worker]).permutation(ids)
            for i in ids.tolist():  # DataLoader's fetcher takes items one by one; collate cuts them in one take
                yield _Pick(self, i)
            return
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
