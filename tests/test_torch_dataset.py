"""gesturedb.torch: the map-style and iterable window datasets through a DataLoader with workers, and a dataset
pinned to a snapshot while a take is ingested into (a copy of) its warehouse."""
from __future__ import annotations

import shutil

import pytest
import torch
from torch.utils.data import DataLoader

from flows.ingest import ingest_take
from gesturedb.torch import WindowDataset, WindowStream, loader
from pipeline.beat.take import IngestOptions
from pipeline.contract import CODES_PER_WINDOW, FRAMES_PER_WINDOW, POSE_DIM, WINDOW_SAMPLES
from pipeline.demo.corpus import DemoTake, write_demo_corpus
from pipeline.formats.sources import discover_takes
from warehouse.store import Warehouse
from warehouse.windows import build_index

FIELDS = ("poses", "audio", "codes")
TRAIN_WINDOWS = 13  # 720, 1200 and 1200 frames: 3 + 5 + 5 windows of 240 (tests/warehouse/test_windows.py)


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


def test_a_dataset_pinned_to_a_snapshot_does_not_see_a_later_take(encoded_warehouse, tmp_path):
    _, wh, _, _ = encoded_warehouse
    shutil.copytree(wh.root, tmp_path / "wh")  # never write into the shared fixture
    before = WindowDataset(tmp_path / "wh", fields=("poses",))
    first = before[0]["poses"]
    write_demo_corpus(tmp_path / "src", (DemoTake("2_scott_0_11_11", 2, 6.0, 11),))  # a train take: 360 frames
    (source,) = discover_takes(tmp_path / "src")
    assert ingest_take.fn(source, Warehouse(tmp_path / "wh"), IngestOptions(), {}, {}).status == "ok"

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
