"""Encoders loaded once per process: what encode's tasks get by id, on threads and on Dask workers."""
from __future__ import annotations

from dataclasses import replace

from warehouse import models
from warehouse.models import forget_loaded, keep_loaded, load_encoder, loaded_encoder


def test_a_task_gets_the_flows_loaded_encoder_and_a_fresh_process_loads_it_once(encoded_warehouse, monkeypatch):
    _, wh, ids = encoded_warehouse[:3]
    monkeypatch.setattr(models, "_LOADED", {})
    loads = []
    real = models.load_encoder
    monkeypatch.setattr(models, "load_encoder", lambda *a, **k: loads.append(a[2]) or real(*a, **k))
    flow_side = keep_loaded(wh, load_encoder(wh, "phase"))  # what the flow loaded (not counted: the name was bound)
    assert loaded_encoder(wh, flow_side.encoder_id) is flow_side and loads == []  # threads: the flow's object
    # a worker that has none loads the one it is asked for, once for all its tasks
    gesture = loaded_encoder(wh, ids["gesture"])
    assert loaded_encoder(wh, ids["gesture"]) is gesture and loads == [ids["gesture"]]
    assert gesture.encoder_id == ids["gesture"] and gesture.kind.name == "gesture_vqvae"
    forget_loaded(wh, [flow_side.encoder_id])  # the flow's, at the end of its run: the worker's stays
    assert [key[2] for key in models._LOADED] == [ids["gesture"]]


def test_at_most_a_few_encoders_stay_loaded_the_oldest_go_first(encoded_warehouse, monkeypatch):
    wh = encoded_warehouse[1]
    monkeypatch.setattr(models, "_LOADED", {})
    first = keep_loaded(wh, load_encoder(wh, "phase"))
    for k in range(models._LOADED_MOST):  # stand-ins under other ids fill the rest, and one more
        keep_loaded(wh, replace(first, record=replace(first.record, encoder_id=f"pae-stand-in-{k}")))
    kept = {key[2] for key in models._LOADED}
    assert len(kept) == models._LOADED_MOST and first.encoder_id not in kept and "pae-stand-in-0" in kept
