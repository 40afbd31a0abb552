"""A memory-mapped cache of a window index's fields: one .npy file per field, per take segment, not per window.

The first time a split's windows are read with a set of options, `open_cache` writes every field the index
asks for into `<warehouse>/cache/windows/<key>/<field>.npy` and afterwards memory-maps those files
(`np.load(mmap_mode="r")`), so that a batch is one `np.take` per field from the page cache: no query, no
decode, no per-window Python.

  * **Values.** The cache is filled by `WindowReader.read` itself (a subset of the index's own windows that
    together cover every frame and sample any window reads), so each field holds exactly what the reader
    gives, wherever the reader gets it from (the audio included).
  * **Layout.** A field stores each segment's rows once, from its first window's start to its last window's
    end, so overlapping windows share storage and a window is a slice. The rows are grouped in blocks of
    `block` rows, the largest size that divides every window's offset in its segment and the window's
    length: a file is (blocks, block, *row shape), and a window is `blocks_per_window` whole blocks.
  * **Key.** A hash of the snapshot, split, speakers, fields, window, stride, words_per, the encoder ids, the
    vocabulary, the takes (with their commit ids; the snapshot pins their audio), the window grid and CACHE_VERSION. Nothing
    else invalidates a cache; deleting the folder is always safe (the next use builds it again).
  * **Atomic.** A cache is built in a temporary folder beside its final one and renamed into place when
    complete, so a killed build never leaves a cache that is used; leftovers of dead builds are removed.
  * **Where.** Local lakes keep caches in `<warehouse>/cache/windows/`. A lake on S3 gets none unless given a
    local folder (`cache_root`); its key then also names the lake.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.contract import FPS, FRAMES_PER_CODE, SAMPLE_RATE
from warehouse.window_index import WindowIndex
from warehouse.window_reader import WindowReader

CACHE_VERSION = 1  # bump when what a field holds changes at the same key (e.g. how audio is decoded)
BUILD_BYTES = 64 << 20  # about this much of windows read per WindowReader.read while building
META = "meta.json"


def cache_folder(index: WindowIndex, cache_root: str | Path | None = None) -> Path | None:
    """The folder holding `index`'s caches: `cache_root`, else the local warehouse's cache/windows/; None for
    a remote lake without a `cache_root`."""
    if cache_root is not None:
        return Path(cache_root)
    if not index.location.is_local:
        return None
    return Path(index.location.files) / "cache" / "windows"


def cache_key(index: WindowIndex, external: bool = False) -> str:
    """What the cache's contents depend on, hashed (the lake's location too when caches live outside it)."""
    digest = hashlib.sha256()
    spec = {"version": CACHE_VERSION, "snapshot": index.snapshot, "split": index.split,
            "speakers": sorted(index.speakers), "fields": list(index.fields), "window": index.window,
            "stride": index.stride, "words_per": index.words_per, "encoders": dict(sorted(index.encoders.items())),
            "pose_dim": index.pose_dim, "sample_rate": SAMPLE_RATE,
            "takes": [[t.take_id, t.commit_id] for t in index.takes],
            "vocabulary": (hashlib.sha256("\n".join(index.vocabulary.words).encode()).hexdigest()
                           if index.vocabulary is not None else None)}
    if external:
        spec["lake"] = [index.location.catalog, index.location.files]
    digest.update(json.dumps(spec, sort_keys=True).encode())
    for arr in (index.take, index.start, index.segment):
        digest.update(np.ascontiguousarray(arr, np.int64).tobytes())
    return digest.hexdigest()[:24]


@dataclass(frozen=True)
class FieldLayout:
    """Where one field's rows are: blocks of `block` rows; window w is blocks first[w] .. first[w] + per - 1."""

    name: str
    dtype: str
    shape: tuple[int, ...]  # of one row
    block: int  # rows per block
    per: int  # blocks per window
    blocks: int  # blocks in the file
    first: np.ndarray  # (W,) int64 first block of each window
    offset: np.ndarray  # (W,) int64 first row of each window in the file (first * block)


def _field_unit(index: WindowIndex, name: str) -> tuple[int, str, tuple[int, ...]]:
    """Frames per row, dtype and row shape of a field (audio: rows are samples, unit 0 marks it)."""
    if name == "audio":
        return 0, "float32", ()
    if name == "words":
        return (1 if index.words_per == "frame" else FRAMES_PER_CODE), "int64", ()
    spec = index.spec(name)
    return spec.unit, spec.dtype, spec.shape


def layout(index: WindowIndex) -> dict[str, FieldLayout]:
    """Each field's block layout: per segment, from its first window's start to its last window's end."""
    seg = index.segment
    nseg = len(index.segments)
    lo = np.searchsorted(seg, np.arange(nseg))  # first window of each segment (empty ones: the next one's)
    hi = np.searchsorted(seg, np.arange(nseg), side="right")
    has = hi > lo
    first_start = np.zeros(nseg, np.int64)
    first_start[has] = index.start[lo[has]]

    def samples(frames: np.ndarray) -> np.ndarray:  # contract.frame_to_sample, over arrays
        return np.asarray(frames, np.int64) * SAMPLE_RATE // FPS

    out = {}
    for name in index.fields:
        unit, dtype, shape = _field_unit(index, name)
        if unit == 0:  # samples: a window's audio starts at frame_to_sample(its start), as the reader reads it
            per_rows = index.audio_samples
            off = samples(index.start) - samples(first_start)[seg]
        else:
            per_rows = index.window // unit
            off = (index.start - first_start[seg]) // unit
        block = int(np.gcd.reduce(np.append(off, per_rows)))
        per = per_rows // block
        span = np.zeros(nseg, np.int64)  # blocks of each segment: its last window's offset plus a window
        span[has] = off[hi[has] - 1] // block + per
        base = np.cumsum(span) - span
        first = base[seg] + off // block
        out[name] = FieldLayout(name, dtype, shape, block, int(per), int(span.sum()), first, first * block)
    return out


def _covering_windows(index: WindowIndex) -> np.ndarray:
    """A subset of the windows whose reads cover every row and sample any window reads (each segment's last
    window, and every k-th before it with k windows spanning at most a window, less a frame where the
    window's audio is not a whole number of samples)."""
    window, stride = index.window, index.stride
    whole = (window * SAMPLE_RATE) % FPS == 0
    k = max(1, (window if whole else window - 1) // stride)
    ids = np.arange(len(index))
    seg_first = np.searchsorted(index.segment, index.segment)
    last = np.append(index.segment[1:] != index.segment[:-1], True)
    return ids[((ids - seg_first) % k == 0) | last]


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class WindowCache:
    """The memory-mapped fields of one index's windows (opened lazily in each process)."""

    def __init__(self, index: WindowIndex, path: Path, built_s: float | None = None):
        self.index, self.path, self.built_s = index, Path(path), built_s
        self.layout = layout(index)
        self._maps: dict[str, np.ndarray] = {}
        self._pid = None
        meta = json.loads((self.path / META).read_text())
        for name, lay in self.layout.items():
            want = [lay.blocks, lay.block, *lay.shape]
            if meta["fields"].get(name, {}).get("shape") != want:
                raise ValueError(f"window cache {self.path} does not match its index (field {name}); delete it")

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_maps": {}, "_pid": None}  # maps are reopened in each process

    def array(self, name: str) -> np.ndarray:
        """The field's memory-mapped file, (blocks, block, *row shape)."""
        if self._pid != os.getpid():
            self._maps, self._pid = {}, os.getpid()
        arr = self._maps.get(name)
        if arr is None:
            arr = self._maps[name] = np.load(self.path / f"{name}.npy", mmap_mode="r")
        return arr

    def window_shape(self, name: str) -> tuple[int, ...]:
        lay = self.layout[name]
        return (lay.per * lay.block, *lay.shape)

    def read(self, ids, out: dict[str, np.ndarray] | None = None) -> dict[str, np.ndarray]:
        """Fields of windows `ids` as WindowReader.read gives them, one np.take per field (into `out`'s arrays
        when given: (len(ids), *window shape) of the field's dtype, C-contiguous)."""
        ix = self.index
        ids = np.asarray(ids, np.int64).reshape(-1)
        if len(ids) and (ids.min() < 0 or ids.max() >= len(ix)):
            raise IndexError(f"window {int(ids.min() if ids.min() < 0 else ids.max())} is outside 0..{len(ix) - 1}")
        result: dict[str, np.ndarray] = {}
        for name in ix.fields:
            lay = self.layout[name]
            blocks = (lay.first[ids][:, None] + np.arange(lay.per)[None, :]).reshape(-1)
            dest = out[name] if out is not None and name in out else \
                np.empty((len(ids), *self.window_shape(name)), lay.dtype)
            np.take(self.array(name), blocks, axis=0, out=dest.reshape(len(blocks), lay.block, *lay.shape),
                    mode="clip")  # ids are checked above; clip avoids the buffered copy of mode="raise"
            result[name] = dest
        result.update(window=ids, take_index=ix.take[ids], start_frame=ix.start[ids])
        return result


def build(index: WindowIndex, reader: WindowReader, path: Path) -> float:
    """Write the cache of `index` to `path` atomically (a temporary folder beside it, then a rename)."""
    t0 = time.perf_counter()
    path.parent.mkdir(parents=True, exist_ok=True)
    for old in path.parent.glob(f".{path.name}.tmp-*"):  # leftovers of builds that were killed
        try:
            pid = int(old.name.rsplit("-", 1)[1])
        except ValueError:
            continue
        if not _pid_alive(pid):
            shutil.rmtree(old, ignore_errors=True)
    tmp = path.parent / f".{path.name}.tmp-{os.urandom(4).hex()}-{os.getpid()}"
    tmp.mkdir()
    try:
        lay = layout(index)
        files = {name: np.lib.format.open_memmap(tmp / f"{name}.npy", mode="w+", dtype=l.dtype,
                                                 shape=(l.blocks, l.block, *l.shape)) for name, l in lay.items()}
        cover = _covering_windows(index)
        bytes_per = sum(l.per * l.block * int(np.prod(l.shape, dtype=np.int64)) * np.dtype(l.dtype).itemsize
                        for l in lay.values())
        step = max(1, BUILD_BYTES // max(1, bytes_per))
        for lo in range(0, len(cover), step):  # batches of windows, each one WindowReader.read
            ids = cover[lo: lo + step]
            got = reader.read(ids)
            for name, l in lay.items():
                flat = files[name].reshape(l.blocks * l.block, *l.shape)
                rows = (l.offset[ids][:, None] + np.arange(l.per * l.block)[None, :]).reshape(-1)
                flat[rows] = got[name].reshape(len(rows), *l.shape)
        for arr in files.values():
            arr.flush()
        del files
        meta = {"format": "gesturedb.window_cache", "version": CACHE_VERSION, "snapshot": index.snapshot,
                "split": index.split, "speakers": index.speakers, "fields": {
                    name: {"dtype": l.dtype, "shape": [l.blocks, l.block, *l.shape]} for name, l in lay.items()},
                "window": index.window, "stride": index.stride, "words_per": index.words_per,
                "encoders": index.encoders, "windows": len(index), "created": time.time()}
        (tmp / META).write_text(json.dumps(meta, indent=1))
        try:
            os.rename(tmp, path)
        except OSError:  # another process finished the same cache first: its copy is as good
            if not (path / META).is_file():
                raise
            shutil.rmtree(tmp, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return time.perf_counter() - t0


def open_cache(index: WindowIndex, reader: WindowReader, cache_root: str | Path | None = None) -> WindowCache | None:
    """The cache of `index`, built now if it is not there yet; None where the lake gets no cache."""
    folder = cache_folder(index, cache_root)
    if folder is None:
        return None
    path = folder / cache_key(index, external=cache_root is not None)
    built = None
    if not (path / META).is_file():
        built = build(index, reader, path)
    return WindowCache(index, path, built)
