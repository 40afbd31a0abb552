"""QPGesture's released recipe end to end: `ingest --recipe qpgesture` and `train --released` on small warehouses."""
from __future__ import annotations

import json

import numpy as np
import pytest

from gesturedb.cli import main
from pipeline.demo.corpus import DemoTake, write_demo_corpus
from pipeline.encoders.gesture_vqvae import VQVAEConfig
from pipeline.encoders.phase_pae import PAEConfig
from tests.encoded_warehouse import copy_lake
from warehouse.catalog import query
from warehouse.features import all_poses
from warehouse.models import find_encoder, load_encoder
from warehouse.store import Warehouse

# Named for QPGesture's file-name rule (81_86 excluded, 103 test, 111 val) and the state-0 filter (type 1 dropped).
RECIPE_TAKES = (DemoTake("2_scott_0_103_103", 2, 3.0, 1), DemoTake("2_scott_0_111_111", 2, 3.0, 2),
                DemoTake("2_scott_0_9_9", 2, 3.0, 3), DemoTake("2_scott_0_81_86", 2, 3.0, 4),
                DemoTake("2_scott_1_2_2", 2, 3.0, 5))


def _rows(wh: Warehouse, sql: str) -> list[dict]:
    return query(wh, sql).to_pylist()


@pytest.mark.slow
def test_ingest_recipe_qpgesture_keeps_state_0_takes_with_the_name_rule_splits(tmp_path, prefect_harness, capsys):
    write_demo_corpus(tmp_path / "src", RECIPE_TAKES)
    assert main(["ingest", str(tmp_path / "src"), "--warehouse", str(tmp_path / "wh"), "--recipe", "qpgesture",
                 "--workers", "2", "--quiet"]) == 0
    wh = Warehouse(tmp_path / "wh")
    splits = {r["take_id"]: r["split"] for r in _rows(wh, "SELECT take_id, split FROM splits")}
    assert splits == {"2_scott_0_103_103": "test", "2_scott_0_111_111": "val", "2_scott_0_9_9": "train",
                      "2_scott_0_81_86": "excluded"}  # 2_scott_1_2_2 (conversation, type 1) is not ingested
    run, = _rows(wh, "SELECT parameters_json FROM runs WHERE flow = 'ingest'")
    params = json.loads(run["parameters_json"])
    assert params["split_rule"] == "qpgesture" and params["take_types"] == [0]
    # and the released rotation convention (scipy 'ZXY' on BEAT's XYZ triples), the default stays physical
    conventions = {r["rotation_convention"] for r in _rows(wh, "SELECT rotation_convention FROM takes")}
    assert conventions == {"qpgesture"} and params["rotation_convention"] == "qpgesture"

    # the preset is the two options; either alone is an option of its own, and a contradiction is refused
    capsys.readouterr()
    assert main(["ingest", str(tmp_path / "src"), "--warehouse", str(tmp_path / "wh2"), "--take-types", "1",
                 "--quiet"]) == 0
    assert [r["take_id"] for r in _rows(Warehouse(tmp_path / "wh2"), "SELECT take_id FROM takes")] == ["2_scott_1_2_2"]
    assert _rows(Warehouse(tmp_path / "wh2"), "SELECT rotation_convention FROM takes") == [
        {"rotation_convention": "physical"}]
    assert main(["ingest", str(tmp_path / "src"), "--warehouse", str(tmp_path / "wh3"), "--recipe", "qpgesture",
                 "--split-rule", "beat"]) == 2
    err = capsys.readouterr().err
    assert "--recipe qpgesture sets --split-rule qpgesture; you gave --split-rule beat" in err
    assert not (tmp_path / "wh3").exists()


@pytest.fixture(scope="module")
def released(encoded_warehouse, tmp_path_factory):
    """A copy of the encoded warehouse with gesture and phase encoders trained by `train --released`."""
    root, _, _, _ = encoded_warehouse
    dest = tmp_path_factory.mktemp("released") / "wh"
    copy_lake(root / "wh", dest)
    assert main(["train", "--warehouse", str(dest), "--released", "--profile", "small", "--kind", "gesture",
                 "--steps", "5", "--quiet"]) == 0
    assert main(["train", "--warehouse", str(dest), "--released", "--profile", "small", "--kind", "phase",
                 "--steps", "7", "--quiet"]) == 0
    return Warehouse(dest)


@pytest.mark.parametrize("group, config_type, steps", [("gesture", VQVAEConfig, 5), ("phase", PAEConfig, 7)])
@pytest.mark.slow
def test_train_released_records_every_released_field(released, group, config_type, steps):
    record = find_encoder(released, group)
    expected = config_type.released_options("small", steps)
    expected = {**expected, "mirror": "x"}  # "auto" resolved from the BEAT skeleton (physical convention)
    assert {k: record.config[k] for k in config_type.RELEASED_FIELDS} == {
        k: list(v) if isinstance(v, tuple) else v for k, v in expected.items()}
    assert record.profile == "small" and record.metrics["normalizer_takes"] == 4  # train and test takes
    run = _rows(released, "SELECT parameters_json FROM runs WHERE flow = 'train' ORDER BY started_at DESC LIMIT 1")[0]
    assert json.loads(run["parameters_json"])["released"] is True


@pytest.mark.slow
def test_the_released_normaliser_is_every_takes_mean_and_std(released):
    frames = np.concatenate(all_poses(released)).astype(np.float64)
    assert len(frames) == find_encoder(released, "gesture").metrics["normalizer_frames"]
    splits = {r["split"] for r in _rows(released, "SELECT split FROM splits")}
    assert splits == {"train", "test"}  # the fixture's takes: three train takes and one test take
    for group in ("gesture", "phase"):
        model = load_encoder(released, group).model
        np.testing.assert_allclose(model.mean, frames.mean(0), rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(model.std, np.maximum(frames.std(0), 0.01), rtol=1e-4, atol=1e-6)


@pytest.mark.slow
def test_demo_released_says_what_a_cpu_could_not_match(released):
    from flows.demo import released_gaps
    from warehouse.models import list_encoders

    small = {e.kind: e.encoder_id for e in list_encoders(released) if e.config.get("normalizer_scope") == "all"}
    encoders = {"gesture": small["gesture_vqvae"], "phase": small["phase_pae"]}
    lines = released_gaps(released.root, encoders, None)
    assert "VQ-VAE: 5 steps, lr x0.1 after steps 1 and 2" in lines[0]
    assert "PAE: 7 steps in warm-restart cycles of 1, 2, 4 steps" in lines[0]
    assert lines[-1] == "paraphrase-MiniLM-L6-v2 is not installed: used all-MiniLM-L6-v2 (give --text-model FOLDER)"
    assert not any("paraphrase" in line for line in released_gaps(released.root, encoders, "/some/folder"))


@pytest.mark.slow
def test_demo_released_names_its_takes_for_the_name_rule(tmp_path, prefect_harness):
    from flows.demo import demo_takes, run_demo

    assert [t.take_id for t in demo_takes(2, 8.0, released=True)] == ["2_scott_0_103_103", "2_scott_0_9_9",
                                                                     "2_scott_1_2_2"]
    run_demo(tmp_path / "wh", workers=2, quiet=True, train=False, takes=2, seconds=8.0, released=True)
    splits = {r["take_id"]: r["split"] for r in _rows(Warehouse(tmp_path / "wh"), "SELECT take_id, split FROM splits")}
    assert splits == {"2_scott_0_103_103": "test", "2_scott_0_9_9": "train"}  # the conversation take left out


@pytest.mark.slow
def test_train_released_at_the_paper_profile_is_profile_released(released, capsys):
    # the paper profile's preset, with sizes cut down by --option so that it trains in a second on a CPU
    tiny = ["n_codes=8", "code_dim=8", "width=8", "batch_size=4", "epochs=0"]
    capsys.readouterr()
    assert main(["train", "--warehouse", str(released.root), "--released", "--kind", "gesture", "--steps", "2",
                 "--quiet", *[a for o in tiny for a in ("--option", o)]]) == 0
    record = find_encoder(released, "gesture", capsys.readouterr().out.split()[1])
    assert record.profile == "released"
    assert record.config["lr_milestones"] == [100, 200] and record.config["epochs"] == 0  # --option wins
    assert record.config["window"] == 240 and record.config["restart_reset"] is False
