"""gesturedb.torch: the map-style and iterable window datasets through a DataLoader with workers, and a dataset
pinned to a snapshot while a take is ingested into (a copy of) its warehouse; the window cache (its values
against the uncached reader, its layout by hand count, its key and its atomic build), persistent workers and
the unguarded-script rule."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from flows.ingest import ingest_take
from gesturedb.torch import WindowDataset, WindowStream, loader
from pipeline.contract import CODES_PER_WINDOW, FRAMES_PER_WINDOW, POSE_DIM, WINDOW_SAMPLES
from pipeline.datasets.beat.layout import discover_takes
from pipeline.datasets.options import IngestOptions
from pipeline.demo.corpus import DemoTake, write_demo_corpus
from tests.conftest import ROOT
from warehouse.store import Warehouse
from warehouse.window_cache import META
from warehouse.window_index import build_index

FIELDS = ("poses", "audio", "codes")
TRAIN_WINDOWS = 13  # 720, 1200 and 1200 frames: 3 + 5 + 5 windows of 240 (tests/warehouse/test_window_index.py)


@pytest.fixture(scope="module")
def datasets(encoded_warehouse):
    _, wh, _, _ = encoded_warehouse
    return WindowDataset(wh.root, fields=FIELDS), WindowStream(wh.root, fields=FIELDS, shuffle=True, seed=3, buffer=4)


def _collect(loader) -> dict[str, torch.Tensor]:
    batches = list(loader)
    return {k: torch.cat([b[k] for b in batches]) for k in batches[0]}


def test_an_item_is_a_dict_of_tensors(datasets):
    ds, _ = datasets
    assert len(ds) == TRAIN_WINDOWS
    item = ds[-1]
    assert item["poses"].shape == (FRAMES_PER_WINDOW, POSE_DIM) and item["poses"].dtype == torch.float32
    assert item["audio"].shape == (WINDOW_SAMPLES,) and item["codes"].shape == (CODES_PER_WINDOW,)
    assert item["codes"].dtype == torch.int64
    assert int(item["window"]) == TRAIN_WINDOWS - 1 and item["window"].shape == ()
    assert ds.index.takes[int(item["take_index"])].take_id == "2_scott_0_9_9" and int(item["start_frame"]) == 960


def test_iterable_dataset_with_two_workers_yields_every_window_once(datasets):
    ds, stream = datasets
    got = _collect(loader(stream, batch_size=3, num_workers=2))
    assert sorted(got["window"].tolist()) == list(range(TRAIN_WINDOWS))  # none twice, none missing
    assert got["window"].tolist() != list(range(TRAIN_WINDOWS))  # shuffled
    expect = _collect(DataLoader(ds, batch_size=TRAIN_WINDOWS))
    order = torch.argsort(got["window"])
    for name in (*FIELDS, "start_frame", "take_index"):
        assert torch.equal(got[name][order], expect[name]), name


def test_map_dataset_with_workers_gives_the_tensors_it_gives_without(datasets):
    ds, _ = datasets
    alone = _collect(DataLoader(ds, batch_size=4))
    workers = _collect(loader(ds, batch_size=4, num_workers=2))
    assert alone["window"].tolist() == list(range(TRAIN_WINDOWS))
    for name in alone:
        assert torch.equal(alone[name], workers[name]), name


@pytest.mark.slow
def test_a_dataset_pinned_to_a_snapshot_does_not_see_a_later_take(encoded_copy, tmp_path):
    assert encoded_copy.root == tmp_path / "wh"  # never write into the shared fixture
    before = WindowDataset(tmp_path / "wh", fields=("poses",))
    first = before[0]["poses"]
    write_demo_corpus(tmp_path / "src", (DemoTake("2_scott_0_11_11", 2, 6.0, 11),))  # a train take: 360 frames
    (source,) = discover_takes(tmp_path / "src")
    got = ingest_take(source, Warehouse(tmp_path / "wh"), IngestOptions(), {}, {})
    if hasattr(got, "rows"):  # a prepared take: the flow commits it
        Warehouse(tmp_path / "wh").commit_takes([got.rows])
        got = got.outcome
    assert got.status == "ok"

    now = WindowDataset(tmp_path / "wh", fields=("poses",))
    assert now.snapshot > before.snapshot and len(now) == TRAIN_WINDOWS + 1
    assert "2_scott_0_11_11" in [t.take_id for t in now.index.takes]
    again = WindowDataset(tmp_path / "wh", fields=("poses",), snapshot=before.snapshot)
    assert len(before) == len(again) == TRAIN_WINDOWS
    assert "2_scott_0_11_11" not in [t.take_id for t in again.index.takes]
    assert torch.equal(before[0]["poses"], first) and torch.equal(again[0]["poses"], first)
    with pytest.raises(ValueError, match=r"gesture_codes lacks rows of encoder vq-\S+ for 1 of 4 takes .*"
                                         r"e\.g\. 2_scott_0_11_11.*gesturedb encode"):
        build_index(tmp_path / "wh", fields=("codes",), con=now.reader.con)  # not encoded yet


def test_bad_names_give_clear_errors(encoded_warehouse, tmp_path):
    _, wh, _, _ = encoded_warehouse
    with pytest.raises(ValueError, match="no split 'validation'.* it has test, train"):
        WindowStream(wh.root, split="validation")
    with pytest.raises(ValueError, match="unknown field 'mfcc'"):
        WindowDataset(wh.root, fields=("poses", "mfcc"))
    with pytest.raises(FileNotFoundError, match="no warehouse at"):
        WindowDataset(tmp_path / "nowhere")
    with pytest.raises(ValueError, match="buffer must be at least 1"):
        WindowStream(wh.root, buffer=0)


ALL = ("poses", "audio", "words", "text", "codes", "phase")


@pytest.fixture(scope="module")
def cached(encoded_warehouse, tmp_path_factory):
    """Every field at stride 120 (overlapping windows), cached in a folder of this module's own."""
    _, wh, _, _ = encoded_warehouse
    root = tmp_path_factory.mktemp("window-cache")
    return WindowDataset(wh.root, fields=ALL, stride=120, cache_root=root), root


def test_the_cache_gives_what_the_lake_gives_and_stores_each_frame_once(cached):
    ds, _ = cached
    assert ds.cache is not None and ds.cache.built_s is not None
    # train takes of 720, 1200 and 1200 frames, windows every 120: 5 + 9 + 9
    assert len(ds) == 23
    ids = np.arange(len(ds))
    lake, cache = ds.reader.read(ids), ds.cache.read(ids)
    for name in lake:
        assert cache[name].dtype == lake[name].dtype and np.array_equal(cache[name], lake[name]), name
    # each take stored once from its first window to its last one's end: 720 + 1200 + 1200 frames, not 23 x 240
    poses = ds.cache.array("poses")
    assert poses.shape[0] * poses.shape[1] == 3120 and poses.shape[1] == 120  # blocks of gcd(120, 240) frames
    assert ds.cache.array("codes").shape[0] * ds.cache.array("codes").shape[1] == 3120 // 8
    assert ds.cache.array("audio").size == 3120 * 16000 // 60
    batch = _collect(loader(ds, batch_size=7))  # the cached batches through the loader equal the lake's too
    for name in ALL:
        assert torch.equal(batch[name], torch.from_numpy(lake[name])), name


def test_a_float_index_is_refused(cached):
    ds, _ = cached
    with pytest.raises(TypeError, match="window indices must be integers, not float"):
        ds[1.0]
    with pytest.raises(TypeError, match="must be integers"):
        ds.__getitems__([0.0, 1.0])
    assert int(ds[np.int64(2)]["window"]) == 2 and int(ds[torch.tensor(3)]["window"]) == 3


@pytest.mark.slow
def test_the_cache_is_keyed_atomic_and_rebuilt_when_deleted(encoded_warehouse, cached):
    _, wh, _, _ = encoded_warehouse
    ds, root = cached
    first = ds[5]["poses"].clone()
    again = WindowDataset(wh.root, fields=ALL, stride=120, cache_root=root)
    assert again.cache.path == ds.cache.path and again.cache.built_s is None  # the same key: used, not built
    other = WindowDataset(wh.root, fields=("poses",), stride=120, cache_root=root)
    assert other.cache.path != ds.cache.path
    # a killed build leaves a temporary folder: never used, removed by the next build
    dead = root / f".{other.cache.path.name}.tmp-00000000-999999999"
    dead.mkdir()
    shutil.rmtree(other.cache.path)
    (other.cache.path).mkdir()  # a folder without its meta file is not a cache
    shutil.rmtree(other.cache.path)
    rebuilt = WindowDataset(wh.root, fields=("poses",), stride=120, cache_root=root)
    assert rebuilt.cache.built_s is not None and (rebuilt.cache.path / META).is_file() and not dead.exists()
    assert torch.equal(rebuilt[5]["poses"], first)
    assert WindowDataset(wh.root, fields=("poses",), stride=120, cache=False).cache is None


@pytest.mark.slow
def test_persistent_workers_get_each_epoch_of_a_cached_stream(encoded_warehouse, cached):
    _, wh, _, _ = encoded_warehouse
    _, root = cached
    stream = WindowStream(wh.root, fields=("poses", "codes"), stride=120, shuffle=True, seed=1, cache_root=root)
    dl = loader(stream, batch_size=4, num_workers=2)
    assert dl.persistent_workers
    orders = []
    for epoch in range(2):
        stream.set_epoch(epoch)
        got = _collect(dl)
        assert sorted(got["window"].tolist()) == list(range(23))
        orders.append(got["window"].tolist())
    assert orders[0] != orders[1]  # set_epoch reached the workers that persisted
    plain = WindowDataset(wh.root, fields=("poses", "codes"), stride=120, cache=False)
    expect = plain.reader.read(np.array(orders[1]))
    assert np.array_equal(got["poses"].numpy(), expect["poses"]) and np.array_equal(got["codes"].numpy(), expect["codes"])


@pytest.mark.slow
def test_an_unguarded_script_works_cached_and_gets_one_line_uncached(encoded_warehouse, cached, tmp_path):
    _, wh, _, _ = encoded_warehouse
    _, root = cached
    script = tmp_path / "train.py"
    script.write_text(
        "from gesturedb.torch import WindowDataset, loader\n"
        f"ds = WindowDataset({str(wh.root)!r}, stride=120, cache_root={str(root)!r})\n"
        "print('cached', sum(len(b['window']) for b in loader(ds, batch_size=5, num_workers=2)))\n"
        f"plain = WindowDataset({str(wh.root)!r}, cache=False)\n"
        "loader(plain, batch_size=5, num_workers=1)\n")
    env = dict(os.environ, PYTHONPATH=str(ROOT), PREFECT_SERVER_ANALYTICS_ENABLED="false", DO_NOT_TRACK="1")
    proc = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, env=env, timeout=120)
    assert "cached 23" in proc.stdout, proc.stderr[-2000:]
    assert proc.returncode != 0
    assert f"RuntimeError: {script}:5 starts DataLoader workers by forkserver at the script's top level: put the " \
           'code that iterates the loader under `if __name__ == "__main__":`' in proc.stderr
