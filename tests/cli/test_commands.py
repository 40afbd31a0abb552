"""train, encode, generate and evaluate through the command line, on copies of the small encoded warehouse."""
from __future__ import annotations

import contextlib
import io
import json
import math
import re

import pytest

from gesturedb.cli import main
from tests.encoded_warehouse import copy_lake

# BEAT's split of the fixture's takes: speaker 2 takes 1-8 are test, speaker 10 takes 1-4; 9 and up train.
SPLIT = {"2_scott_0_1_1": "test", "2_scott_0_9_9": "train", "2_scott_0_10_10": "train", "10_kieks_0_9_9": "train"}
METHODS = ("qpgesture", "random", "audio_only", "text_only", "no_phase")


def sql_json(wh, query: str, capsys) -> list[dict]:
    """Rows of a query, as `gesturedb sql --format json` prints them."""
    capsys.readouterr()
    assert main(["sql", "--warehouse", str(wh), "--format", "json", query]) == 0
    return json.loads(capsys.readouterr().out)


def source_takes(root) -> dict[str, tuple[int, float]]:
    """take_id -> (speaker, seconds) of the fixture's source corpus, read from its WAV files."""
    import soundfile as sf

    takes = {}
    for wav in sorted((root / "src").glob("*/*.wav")):
        info = sf.info(str(wav))
        takes[wav.stem] = (int(wav.parent.name), info.frames / info.samplerate)
    assert set(takes) == set(SPLIT)
    return takes


def _copy(encoded_warehouse, tmp_path_factory, name: str):
    root = encoded_warehouse[0]
    dest = tmp_path_factory.mktemp(name) / "wh"
    copy_lake(root / "wh", dest)
    return root, dest


@pytest.fixture(scope="module")
def trained(encoded_warehouse, tmp_path_factory):
    """A copy of the warehouse with one more gesture encoder, trained through `gesturedb train`: the warehouse,
    the source folder, the fixture's encoder ids, and what the command returned and printed."""
    root, wh = _copy(encoded_warehouse, tmp_path_factory, "cli_train")
    with contextlib.redirect_stdout(io.StringIO()) as out:
        code = main(["train", "--warehouse", str(wh), "--kind", "gesture", "--steps", "2", "--seed", "3", "--quiet",
                     "--option", "encode_scope=take"])
    return root, wh, encoded_warehouse[2], code, out.getvalue()


@pytest.fixture(scope="module")
def searchable(encoded_warehouse, tmp_path_factory):
    """A copy of the warehouse for generate and evaluate, which write generations and evaluations rows."""
    return _copy(encoded_warehouse, tmp_path_factory, "cli_generate")


@pytest.mark.slow
def test_train_prints_the_new_encoder_and_records_it(trained, capsys):
    root, wh, fixture_ids, code, printed = trained
    takes = source_takes(root)
    assert code == 0
    out = printed.splitlines()
    assert len(out) == 1 and re.fullmatch(r"gesture\tvq-[0-9a-f]{12}", out[0]), out
    new_id = out[0].split("\t")[1]
    assert new_id != fixture_ids["gesture"]  # another seed and step count: another content hash
    row, = sql_json(wh, f"SELECT * FROM encoders WHERE encoder_id = '{new_id}'", capsys)
    assert row["kind"] == "gesture_vqvae" and row["train_split"] == "train" and row["profile"] == "small"
    train_takes = [takes[t] for t in takes if SPLIT[t] == "train"]
    assert row["train_takes"] == len(train_takes) == 3
    assert row["train_speakers"] == sorted({speaker for speaker, _ in train_takes})
    assert row["train_frames"] == sum(round(seconds * 60) for _, seconds in train_takes)  # 60 fps poses
    config = json.loads(row["config_json"])
    assert config["steps"] == 2 and config["seed"] == 3
    assert config["encode_scope"] == "take" and config["signature_space"] == "normalised"  # one option, one field
    assert (wh / row["checkpoint"]).is_file()


def test_train_refuses_options_it_cannot_apply(encoded_copy, capsys):
    wh = encoded_copy.root  # a copy: a refusal that did not refuse would train into it
    capsys.readouterr()
    assert main(["train", "--warehouse", str(wh), "--option", "encode_scope=take", "--quiet"]) == 2
    assert "one --kind" in capsys.readouterr().err
    assert main(["train", "--warehouse", str(wh), "--kind", "phase", "--option", "latent_norm=false"]) == 2
    err = capsys.readouterr().err
    assert "latent_norm" in err and "latent_batchnorm" in err  # the unknown field, and the fields there are
    assert main(["train", "--warehouse", str(wh), "--kind", "phase", "--option", "latent_batchnorm=maybe"]) == 2
    assert "expected a bool" in capsys.readouterr().err


@pytest.mark.slow
def test_encode_writes_codes_of_the_newest_encoder_once(trained, capsys):
    root, wh, fixture_ids, _, printed = trained
    newest, = sql_json(wh, "SELECT encoder_id FROM encoders WHERE kind = 'gesture_vqvae' "
                           f"AND encoder_id <> '{fixture_ids['gesture']}'", capsys)
    assert newest["encoder_id"] == printed.split()[-1]  # the one the fixture's `gesturedb train` made
    assert main(["encode", "--warehouse", str(wh), "--kind", "gesture", "--workers", "2"]) == 0
    # one progress line per take, counted 1..N whatever order the takes finish in and however they are grouped
    shown = re.findall(r"^\[\s*(\d+)/(\d+)\] ok +gesture +(\S+) ", capsys.readouterr().err, re.M)
    query = (f"SELECT take_id, count(*) AS n FROM gesture_codes WHERE encoder_id = '{newest['encoder_id']}' "
             "GROUP BY take_id ORDER BY take_id")
    counts = {r["take_id"]: r["n"] for r in sql_json(wh, query, capsys)}
    # one code per 8 frames at 60 fps of every take, whatever its split
    assert counts == {take: round(seconds * 60) // 8 for take, (_, seconds) in source_takes(root).items()}
    assert sorted(int(n) for n, _, _ in shown) == list(range(1, len(counts) + 1)), shown
    assert {int(total) for _, total, _ in shown} == {len(counts)} and sorted(t for _, _, t in shown) == sorted(counts)
    # only the gesture encoder ran: the other kinds still have just the fixture's rows
    phase = sql_json(wh, "SELECT DISTINCT encoder_id FROM phase", capsys)
    assert phase == [{"encoder_id": fixture_ids["phase"]}]
    assert main(["encode", "--warehouse", str(wh), "--kind", "gesture", "--quiet"]) == 0  # nothing left to do
    assert {r["take_id"]: r["n"] for r in sql_json(wh, query, capsys)} == counts


@pytest.mark.slow
def test_generate_writes_a_60_fps_bvh_of_the_speech_length_and_a_gif(searchable, tmp_path, capsys):
    import soundfile as sf
    from PIL import Image

    from pipeline.formats.bvh import read_bvh

    root, wh = searchable
    take = root / "src" / "2" / "2_scott_0_1_1"
    info = sf.info(str(take.with_suffix(".wav")))
    frames = math.ceil(info.frames / info.samplerate * 60)
    out, gif = tmp_path / "talk.bvh", tmp_path / "talk.gif"
    capsys.readouterr()
    assert main(["generate", "--warehouse", str(wh), "--audio", str(take.with_suffix(".wav")),
                 "--textgrid", str(take.with_suffix(".TextGrid")), "--speaker", "2", "--out", str(out),
                 "--preview", str(gif)]) == 0
    line = capsys.readouterr().out.strip()
    assert line.endswith(f": {math.ceil(frames / 8)} codes, {frames} frames -> {out}"), line
    bvh, source = read_bvh(out), read_bvh(take.with_suffix(".bvh"))
    assert bvh.fps == 60 and bvh.n_frames == frames
    assert bvh.names == source.names and bvh.n_channels == source.n_channels  # speaker 2's whole skeleton
    with Image.open(gif) as im:
        assert im.format == "GIF" and im.n_frames > 1
    generation_id = line.split()[1].rstrip(":")
    row, = sql_json(wh, f"SELECT output_bvh, n_frames, query_duration_s FROM generations "
                        f"WHERE generation_id = '{generation_id}'", capsys)
    assert row["output_bvh"] == str(out) and row["n_frames"] == frames
    assert row["query_duration_s"] == pytest.approx(info.frames / info.samplerate)


@pytest.mark.slow
def test_evaluate_prints_table_3_and_writes_evaluations(searchable, capsys):
    root, wh = searchable
    takes = source_takes(root)
    # the session's warehouse may hold evaluations of other tests (it is copied here): look at the new one
    earlier = {r["evaluation_id"] for r in sql_json(wh, "SELECT DISTINCT evaluation_id FROM evaluations", capsys)}
    capsys.readouterr()
    assert main(["evaluate", "--warehouse", str(wh), "--split", "test", "--max-seconds", "8.5"]) == 0
    table = capsys.readouterr().out
    names = [line.split("|")[0].strip() for line in table.splitlines() if "|" in line]
    # one table per protocol (genea, repr, beat); the fixture's encoders are the CPU `small` profiles with
    # vq-wav2vec units, so the full method is `qpgesture[small]`, not the paper's `qpgesture`
    assert names == ["Name", "Ground Truth", "qpgesture[small]", *METHODS[1:]] * 3
    rows = [r for r in sql_json(wh, "SELECT evaluation_id, speaker_id, method, protocol, n_sequences, jerk_mean, "
                                    "audio_encoder_kind FROM evaluations ORDER BY method", capsys)
            if r["evaluation_id"] not in earlier]
    test_takes = [takes[t] for t in takes if SPLIT[t] == "test"]
    assert sorted((r["method"], r["protocol"]) for r in rows) == sorted(
        (m, p) for m in ["ground_truth", "qpgesture[small]", *METHODS[1:]] for p in ("genea", "repr", "beat"))
    assert {r["audio_encoder_kind"] for r in rows} == {"audio_units_vqwav2vec"}
    assert {r["speaker_id"] for r in rows} == {speaker for speaker, _ in test_takes} == {2}
    assert all(r["n_sequences"] == len(test_takes) for r in rows)
    assert all(r["jerk_mean"] > 0 for r in rows if r["protocol"] != "beat")
    assert all(r["jerk_mean"] is None for r in rows if r["protocol"] == "beat")  # not a BEAT metric
