"""Recipes check their folder and say what they found: the layout detected, the files that are not takes, one
clear line for a folder that is not the layout. No flow runs here: `prepare`, `detect` and `process` directly.

The metadata fixtures are written in the published formats, checked column by column against:
- ZEGGS: ubisoft/ubisoft-laforge-ZeroEGGS `data/info.csv` (header audio_filename, ..., style, capture_session,
  acting_start_time, acting_end_time, anim_bvh, validation; TRUE/FALSE; `001_Neutral_0.wav`,
  `001_Neutral_0_mirror.bvh`) and its `ZEGGS/data_pipeline.py` (validation -> valid, clean names
  `<anim_bvh stem>_x_1_0`);
- GENEA 2023: genea_challenge_2023 `dataset/README.md` ("Files": prefix, main-agent_id, main-agent_has_fingers,
  interloctr_id, interloctr_has_fingers) and genea-workshop/2023_ivi_baseline `process_data.py` (a header line,
  the same order, `finger_incl`);
- BEAT2: PantoMatrix's loaders of `train_test_split.csv` (columns id, type; train, val, test, additional).
"""
from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from gesturedb.cli import dataset_options
from pipeline.datasets import detect_recipe, detection_scores, recipe, recipes
from pipeline.datasets.genea2023 import read_metadata
from pipeline.datasets.options import IngestOptions
from pipeline.datasets.zeggs import read_info
from pipeline.demo.corpus import DemoTake, write_demo_corpus
from pipeline.errors import DatasetError
from pipeline.formats.fingerprints import source_hashes
from tests.conftest import shared_path
from tests.datasets.layouts import (
    GENEA_METADATA_HEADER,
    ZEGGS_INFO_HEADER,
    write_beat2,
    write_genea2023,
    write_zeggs,
    zeggs_info_row,
)


def _names(prepared, root: Path) -> list[str]:
    return [str(p.relative_to(root)) for p in prepared.skipped]


def test_the_cli_lists_the_recipes_datasets_and_split_rules():
    # gesturedb/cli/dataset_options.py reads them from the registry when asked; they are the recipes' own
    assert tuple(dataset_options.dataset_names()) == tuple(recipes())
    assert set(dataset_options.split_rule_names()) == {r for rec in recipes().values() for r in rec.split_rules}
    assert recipe("zeggs").split_rules == ("info", "style")  # ZEGGS' own split first: the default


@pytest.fixture(scope="module")
def layouts(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("layouts")
    write_demo_corpus(root / "beat", (DemoTake("2_scott_0_1_1", 2, 1.5, 1),))
    write_beat2(root / "beat2", takes=(("2_scott_0_1_1", 1.0, "train"),))
    write_genea2023(root / "genea", prefixes=(("trn", "trn_2023_v0_000", 1.0),))
    write_zeggs(root / "zeggs" / "data", takes=(("001_Neutral_0_x_1_0", 1.0), ("002_Neutral_1_x_1_0", 1.0)))
    return root


def test_each_layout_is_detected_as_its_dataset(layouts):
    expected = {"beat": "beat", "beat2": "beat2", "beat2/beat_english_v2.0.0": "beat2", "genea": "genea2023",
                "genea/trn": "genea2023", "zeggs/data": "zeggs", "zeggs/data/clean": "zeggs"}
    assert {d: detect_recipe(layouts / d).name for d in expected} == expected
    # speaker folders of BEAT-named takes are BEAT's mark; BEAT2's wave16k/ holds BEAT names too, but its
    # smplxflame_30/ says more
    assert detection_scores(layouts / "beat") == {"beat": 2, "beat2": 0, "genea2023": 0, "zeggs": 0}
    assert detection_scores(layouts / "beat2/beat_english_v2.0.0") == {"beat": 1, "beat2": 2, "genea2023": 0,
                                                                        "zeggs": 0}
    # data/clean/ is read with the info.csv beside it, as the dataset unpacks
    clean = recipe("zeggs").prepare(layouts / "zeggs/data/clean", None)[0]
    assert clean.path("metadata") == layouts / "zeggs/data/info.csv"


def test_a_folder_that_fits_no_layout_or_two_asks_for_dataset(tmp_path):
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "README.md").write_text("my notes\n")
    with pytest.raises(DatasetError, match=r"cannot tell which dataset .* give --dataset NAME"):
        detect_recipe(tmp_path / "notes")
    both = tmp_path / "both"
    (both / "smplxflame_30").mkdir(parents=True)
    (both / "trn" / "main-agent").mkdir(parents=True)
    with pytest.raises(DatasetError, match=r"fits the layouts of beat2 and genea2023 equally well: give "
                                           r"--dataset beat2 or --dataset genea2023"):
        detect_recipe(both)


def test_beat_skips_files_that_are_not_takes_and_keeps_label_files_of_takes(tmp_path):
    write_demo_corpus(tmp_path, (DemoTake("2_scott_0_1_1", 2, 1.5, 1, annotated=True),
                                 DemoTake("2_scott_0_2_2", 2, 1.5, 2)))
    for junk in ("README.md", ".DS_Store", "2/readme.txt", "2/notes.csv", ".git/config"):
        (tmp_path / junk).parent.mkdir(exist_ok=True)
        (tmp_path / junk).write_text("not a take\n")
    (tmp_path / "2" / "2_scott_0_1_1.json").write_text("{}")  # BEAT's blendshapes: a take's, not used
    found = recipe("beat").prepare(tmp_path, None)
    assert [t.take_id for t in found] == ["2_scott_0_1_1", "2_scott_0_2_2"]
    first = found[0]
    assert (first.path("semantic"), first.path("emotion")) == (tmp_path / "2/2_scott_0_1_1.txt",
                                                               tmp_path / "2/2_scott_0_1_1.csv")
    # hidden folders are not entered; a hidden file is counted like any other
    assert _names(found, tmp_path) == [".DS_Store", "2/notes.csv", "2/readme.txt", "README.md"]
    assert found.speakers == (2,)


def test_a_folder_without_one_beat_name_is_refused_as_beat(tmp_path):
    write_zeggs(tmp_path, takes=(("001_Neutral_0_x_1_0", 1.0),))
    with pytest.raises(DatasetError) as e:
        recipe("beat").prepare(tmp_path, None)
    assert str(e.value) == (f"{tmp_path}: not a BEAT folder: none of its 1 BVH/WAV/TextGrid file name(s) is a BEAT "
                            f"take name <speaker_id>_<name>_<type>_<start>_<end> (e.g. 2_scott_0_1_1), such as "
                            f"clean/001_Neutral_0_x_1_0.bvh")


def test_the_real_beat_fixture_folder_is_beat_with_three_files_that_are_not_takes():
    beat = shared_path("fixtures/beat")  # read in place: skips without ../shared, fails under CI=true
    assert detect_recipe(beat).name == "beat"
    found = recipe("beat").prepare(beat, None)
    # PROVENANCE.md, a split csv of its own and a derived json are not takes; every wav/TextGrid/bvh stem is
    assert _names(found, beat) == ["PROVENANCE.md", "derived/beat_skeleton_offsets_spk2_spk10.json", "test.csv"]
    assert {t.take_id for t in found} >= {"2_scott_0_1_1", "2_scott_0_2_2", "2_scott_0_3_3", "2_scott_0_4_4"}


# ---------------------------------------------------------------- ZEGGS


def test_zeggs_reads_its_published_info_csv_and_splits_by_validation(tmp_path):
    takes = (("001_Neutral_0_x_1_0", 1.0), ("001_Neutral_0_mirror_x_1_0", 1.0), ("002_Neutral_1_x_1_0", 1.0),
             ("003_Neutral_2_x_1_0", 1.0), ("006_Sad_0_x_1_0", 1.0))
    src = write_zeggs(tmp_path, takes=takes, validation=("003_Neutral_2",))
    info = read_info(src / "info.csv")
    assert sorted(info) == ["001_Neutral_0", "001_Neutral_0_mirror", "002_Neutral_1", "003_Neutral_2", "006_Sad_0"]
    assert (info["001_Neutral_0_mirror"].audio_filename, info["003_Neutral_2"].validation) == ("001_Neutral_0.wav",
                                                                                               True)
    found = recipe("zeggs").prepare(src, None)
    meta = {t.take_id: (t.meta["style"], t.meta["split_info"], t.meta["split_style"]) for t in found}
    # info: validation TRUE -> val, else train. style: per style the last recording test, the one before it
    # val (3 Neutral recordings: 001, 002, 003), and a mirror goes with its recording
    assert meta == {"001_Neutral_0_x_1_0": ("Neutral", "train", "train"),
                    "001_Neutral_0_mirror_x_1_0": ("Neutral", "train", "train"),
                    "002_Neutral_1_x_1_0": ("Neutral", "train", "val"),
                    "003_Neutral_2_x_1_0": ("Neutral", "val", "test"),
                    "006_Sad_0_x_1_0": ("Sad", "train", "train")}
    assert found.skipped == [] and found[0].path("metadata") == src / "info.csv"


def test_zeggs_takes_the_style_from_info_csv_not_the_name(tmp_path):
    src = write_zeggs(tmp_path, takes=(("001_Neutral_0_x_1_0", 1.0),), info=False)
    row = list(zeggs_info_row("001_Neutral_0", True))
    row[ZEGGS_INFO_HEADER.split(",").index("style")] = "Pensive"
    (src / "info.csv").write_text(ZEGGS_INFO_HEADER + "\n" + ",".join(row) + "\n")
    take = recipe("zeggs").process(recipe("zeggs").prepare(src, None)[0], IngestOptions(split_rule="info"))
    assert (take.name.emotion, [s.split for s in take.splits], take.warnings) == ("pensive", ["val"], [])


def test_zeggs_refuses_a_folder_with_neither_info_csv_nor_style_names(tmp_path):
    # the observed bug: a BEAT folder ingested as ZEGGS landed its takes with style "scott"
    write_demo_corpus(tmp_path, (DemoTake("2_scott_0_1_1", 2, 1.5, 1),))
    with pytest.raises(DatasetError) as e:
        recipe("zeggs").prepare(tmp_path, None)
    assert str(e.value) == (f"{tmp_path}: not a ZEGGS folder: no info.csv in it or beside it, and no take name "
                            f"carries a ZEGGS style (<nnn>_<Style>_<k>, e.g. 001_Neutral_0_x_1_0), such as "
                            f"2_scott_0_1_1")


def test_zeggs_without_info_csv_lands_each_take_with_a_warning_split_by_style(tmp_path):
    src = write_zeggs(tmp_path, takes=(("001_Neutral_0_x_1_0", 1.0),), info=False)
    (source,) = recipe("zeggs").prepare(src, None)
    take = recipe("zeggs").process(source, IngestOptions(split_rule="info"))
    assert [s.split for s in take.splits] == ["train"]  # the style rule: a style's only recording is train
    assert take.options.split_rule == "style"  # the rule its split came from, in its takes and splits rows
    assert [(w.file, w.stage) for w in take.warnings] == [(str(src / "clean/001_Neutral_0_x_1_0.bvh"), "dataset")]
    assert "no info.csv" in take.warnings[0].message and "style 'Neutral' read from the take name" in \
        take.warnings[0].message


def test_a_zeggs_take_missing_from_info_csv_fails_under_info_and_warns_under_style(tmp_path):
    src = write_zeggs(tmp_path, takes=(("001_Neutral_0_x_1_0", 1.0), ("006_Sad_0_x_1_0", 1.0)))
    lines = (src / "info.csv").read_text().splitlines()
    (src / "info.csv").write_text("\n".join(lines[:2]) + "\n")  # 006_Sad_0's row dropped
    found = recipe("zeggs").prepare(src, None)
    sad = found[1]
    with pytest.raises(DatasetError) as e:
        recipe("zeggs").process(sad, IngestOptions(split_rule="info"))
    assert str(e.value).startswith(f"{src / 'info.csv'}: no row has anim_bvh 006_Sad_0.bvh (take 006_Sad_0_x_1_0)")
    take = recipe("zeggs").process(sad, IngestOptions(split_rule="style"))
    assert [w.message for w in take.warnings] == [(f"not listed in {src / 'info.csv'}: style 'Sad' read from the "
                                                   f"take name")]


def test_zeggs_original_captures_pair_a_mirror_with_its_capture_wav(tmp_path):
    original = tmp_path / "original"
    original.mkdir()
    for name in ("001_Neutral_0.bvh", "001_Neutral_0.wav", "001_Neutral_0.csv", "001_Neutral_0_mirror.bvh"):
        (original / name).write_bytes(b"")  # prepare reads names only
    rows = [zeggs_info_row("001_Neutral_0", False), zeggs_info_row("001_Neutral_0_mirror", False)]
    (tmp_path / "info.csv").write_text(ZEGGS_INFO_HEADER + "\n" + "\n".join(",".join(r) for r in rows) + "\n")
    found = recipe("zeggs").prepare(original, None)
    assert {t.take_id: t.path("wav").name for t in found} == {"001_Neutral_0": "001_Neutral_0.wav",
                                                               "001_Neutral_0_mirror": "001_Neutral_0.wav"}
    assert found.skipped == []  # 001_Neutral_0.csv (its speaker timings) is the capture's own file


@pytest.mark.parametrize(("edit", "message"), [
    (lambda text: "file,style\n001_Neutral_0_x_1_0,Neutral\n",
     ("not ZEGGS' info.csv: it has no audio_filename, anim_bvh, validation column (expected audio_filename, "
      "anim_bvh, style, validation; header: file,style)")),
    (lambda text: text.replace(",FALSE", ",maybe", 1), ":2: validation 'maybe': expected TRUE or FALSE"),
    (lambda text: text + text.splitlines()[1] + "\n", ":3: anim_bvh 001_Neutral_0.bvh has a second row (line 2)"),
])
def test_a_bad_info_csv_is_one_line_naming_it(tmp_path, edit, message):
    src = write_zeggs(tmp_path, takes=(("001_Neutral_0_x_1_0", 1.0),))
    info = src / "info.csv"
    info.write_text(edit(info.read_text()))
    with pytest.raises(DatasetError) as e:
        recipe("zeggs").prepare(src, None)
    assert str(e.value).startswith(str(info)) and str(e.value).endswith(message) and "\n" not in str(e.value)


def test_adding_info_csv_changes_the_takes_commit(tmp_path):
    src = write_zeggs(tmp_path, takes=(("001_Neutral_0_x_1_0", 1.0),), info=False)
    before, _ = source_hashes(recipe("zeggs").prepare(src, None)[0])
    write_zeggs(tmp_path, takes=(("001_Neutral_0_x_1_0", 1.0),))
    after, _ = source_hashes(recipe("zeggs").prepare(src, None)[0])
    assert before["metadata"] is None and after["metadata"] is not None
    assert {k: v for k, v in before.items() if k != "metadata"} == {k: v for k, v in after.items() if k != "metadata"}


# ---------------------------------------------------------------- GENEA 2023


def test_genea_reads_metadata_by_its_published_header(layouts, tmp_path):
    src = layouts / "genea"
    assert (src / "trn" / "metadata.csv").read_text().splitlines()[0] == GENEA_METADATA_HEADER
    meta = read_metadata(src / "trn" / "metadata.csv")
    assert {r: (a.speaker_id, a.has_fingers) for r, a in meta["trn_2023_v0_000"].items()} == {
        "main-agent": (2, True), "interloctr": (7, True)}
    found = recipe("genea2023").prepare(src, None)
    assert {t.take_id: (t.speaker_id, t.meta["has_fingers"]) for t in found} == {
        "trn_2023_v0_000_interloctr": (7, True), "trn_2023_v0_000_main-agent": (2, True)}
    # the README's spelling fingers_excl reads too
    other = tmp_path / "metadata.csv"
    other.write_text(GENEA_METADATA_HEADER + "\nval_2023_v0_000,17,fingers_excl,4,finger_incl\n")
    assert read_metadata(other)["val_2023_v0_000"]["main-agent"].has_fingers is False


@pytest.mark.parametrize(("text", "message"), [
    ("trn_2023_v0_000,2,finger_incl,7,finger_incl\n",
     ("not GENEA 2023's metadata.csv: it has no prefix, main-agent_id, main-agent_has_fingers, interloctr_id, "
      "interloctr_has_fingers column (expected prefix, main-agent_id, main-agent_has_fingers, interloctr_id, "
      "interloctr_has_fingers; header: trn_2023_v0_000,2,finger_incl,7,finger_incl)")),
    (GENEA_METADATA_HEADER + "\ntrn_2023_v0_000,ID_2,finger_incl,7,finger_incl\n",
     ":2: main-agent_id 'ID_2' is not a numeric speaker id"),
    (GENEA_METADATA_HEADER + "\ntrn_2023_v0_000,2,finger_incl,7,yes\n",
     ":2: interloctr_has_fingers 'yes': expected finger_incl or finger_excl"),
])
def test_a_bad_metadata_csv_is_one_line_naming_it(tmp_path, text, message):
    path = tmp_path / "metadata.csv"
    path.write_text(text)
    with pytest.raises(DatasetError) as e:
        read_metadata(path)
    assert str(e.value).startswith(str(path)) and str(e.value).endswith(message)


def test_genea_counts_what_is_not_a_take_and_refuses_a_split_without_agents(layouts, tmp_path):
    src = tmp_path / "genea"
    shutil.copytree(layouts / "genea", src)
    (src / "trn" / "main-agent" / "bvh" / ".DS_Store").write_bytes(b"\0")
    (src / "trn" / "main-agent" / "bvh" / "notes.txt").write_text("x")
    found = recipe("genea2023").prepare(src, None)
    assert len(found) == 2 and _names(found, src) == ["trn/main-agent/bvh/.DS_Store", "trn/main-agent/bvh/notes.txt"]
    (src / "val").mkdir()
    (src / "val" / "metadata.csv").write_text(GENEA_METADATA_HEADER + "\n")
    with pytest.raises(DatasetError, match=r"/val: not a GENEA 2023 split: no main-agent/ or interloctr/ folder$"):
        recipe("genea2023").prepare(src, None)


# ---------------------------------------------------------------- BEAT2


def test_beat2_keeps_additional_rows_counts_strays_and_notes_takes_without_archives(tmp_path):
    base = write_beat2(tmp_path, takes=(("2_scott_0_1_1", 1.0, "train"), ("2_scott_0_4_4", 1.0, "additional")))
    with open(base / "train_test_split.csv", "a") as f:
        f.write("2_scott_0_9_9,test\n")  # listed, but its archive is not there
    (base / "smplxflame_30" / ".DS_Store").write_bytes(b"\0")
    found = recipe("beat2").prepare(tmp_path, None)
    assert {t.take_id: t.meta["split"] for t in found} == {"2_scott_0_1_1": "train", "2_scott_0_4_4": "additional"}
    assert _names(found, base) == ["smplxflame_30/.DS_Store"]
    assert found.notes == [(f"1 take(s) listed in {base / 'train_test_split.csv'} have no smplxflame_30/ archive "
                            f"(e.g. 2_scott_0_9_9): not ingested")]


@pytest.mark.parametrize(("text", "message"), [
    ("take,split\n2_scott_0_1_1,train\n", ": expected the header id,type, got take,split"),
    ("id,type\n2_scott_0_1_1,training\n", (":2: take 2_scott_0_1_1: unknown split type 'training'; BEAT2's are "
                                           "train, val, test, additional")),
    ("id,type\n2_scott_0_1_1,train\n2_scott_0_1_1,test\n", ":3: take 2_scott_0_1_1 is listed as train and as test"),
])
def test_a_bad_split_csv_is_one_line_naming_it(tmp_path, text, message):
    base = write_beat2(tmp_path, takes=(("2_scott_0_1_1", 1.0, "train"),))
    (base / "train_test_split.csv").write_text(text)
    with pytest.raises(DatasetError) as e:
        recipe("beat2").prepare(tmp_path, None)
    assert str(e.value) == f"{base / 'train_test_split.csv'}{message}"


def test_a_beat2_folder_without_its_audio_folder_is_refused(tmp_path):
    base = write_beat2(tmp_path, takes=(("2_scott_0_1_1", 1.0, "train"),))
    shutil.rmtree(base / "wave16k")
    with pytest.raises(DatasetError) as e:
        recipe("beat2").prepare(tmp_path, None)
    assert str(e.value) == f"{base}: not a BEAT2 folder: no wave16k/ (the takes' 16 kHz WAVs) beside smplxflame_30/"
