"""The lake holds every take's audio: readers never open a source file after ingest.

Expected samples come from soundfile reading the source WAV as int16 (a second reader of the same file),
before the files are moved or deleted.
"""
from __future__ import annotations

import shutil

import numpy as np
import pytest
import soundfile as sf

from pipeline.contract import AUDIO_CHUNK_SAMPLES, SAMPLE_RATE, frame_to_sample

TAKES_SPEC = (("2_scott_0_9_9", 2, 9.0, 1), ("2_scott_0_10_10", 2, 5.0, 2), ("2_scott_0_1_1", 2, 4.5, 3))


@pytest.fixture(scope="module")
def ingested(tmp_path_factory, prefect_harness):
    """A small corpus ingested; its sources' int16 samples read by soundfile, kept for comparison."""
    from flows.ingest import run_ingest
    from pipeline.demo.corpus import DemoTake, write_demo_corpus

    root = tmp_path_factory.mktemp("audio_lake")
    write_demo_corpus(root / "src", tuple(DemoTake(*t) for t in TAKES_SPEC))
    summary = run_ingest(root / "src", root / "wh", workers=2, quiet=True)
    assert summary.count("ok") == len(TAKES_SPEC), summary.line
    pcm = {}
    for take_id, speaker, _, _ in TAKES_SPEC:
        path = root / "src" / str(speaker) / f"{take_id}.wav"
        info = sf.info(path)
        assert (info.samplerate, info.channels, info.subtype) == (SAMPLE_RATE, 1, "PCM_16")
        pcm[take_id] = sf.read(path, dtype="int16")[0]
    return root, pcm


def _copy(ingested, tmp_path, name="moved"):
    root, _ = ingested
    shutil.copytree(root / "wh", tmp_path / name)
    from warehouse.store import Warehouse

    return Warehouse(tmp_path / name)


@pytest.mark.slow
def test_stored_samples_are_the_source_pcm_exactly(ingested):
    from warehouse.audio import take_samples
    from warehouse.store import Warehouse

    root, pcm = ingested
    wh = Warehouse(root / "wh")
    con = wh.connection()
    chunks = dict(con.execute("SELECT take_id, count(*) FROM audio_pcm GROUP BY 1").fetchall())
    got = take_samples(con, list(pcm))
    for take_id, expect in pcm.items():
        assert chunks[take_id] == -(-len(expect) // AUDIO_CHUNK_SAMPLES)  # 4 s a row, the last one shorter
        np.testing.assert_array_equal(got[take_id] * 32768, expect.astype(np.float32))
    paths = con.execute("SELECT source_path FROM audio").fetchall() + con.execute("SELECT bvh_path FROM takes").fetchall()
    assert all(p[0].startswith("/") for p in paths)  # recorded sources are absolute


@pytest.mark.slow
def test_moved_warehouse_without_sources_trains_encodes_exports_and_feeds_audio(ingested, tmp_path):
    from flows.encode import run_encode
    from flows.train import run_train
    from gesturedb.torch import WindowDataset
    from warehouse.exports import export_warehouse
    from warehouse.features import take_audio

    root, pcm = ingested
    wh = _copy(ingested, tmp_path)
    hidden = tmp_path / "src_gone"
    shutil.move(root / "src", hidden)  # the corpus is gone while the moved warehouse works
    try:
        ids = run_train(wh.root, kinds=["audio_units_mfcc"], steps=2, quiet=True)
        summary = run_encode(wh.root, kinds=["audio_units_mfcc"], workers=1, quiet=True)
        assert summary.count("ok") == len(TAKES_SPEC) and summary.count("failed") == 0, summary.line
        units = wh.connection().execute("SELECT count(DISTINCT take_id) FROM audio_units WHERE encoder_id = ?",
                                        [ids["audio_units_mfcc"]]).fetchone()[0]
        assert units == len(TAKES_SPEC)

        n = wh.connection().execute("SELECT n_frames FROM takes WHERE take_id = '2_scott_0_9_9'").fetchone()[0]
        audio = take_audio(wh, "2_scott_0_9_9")
        np.testing.assert_array_equal(audio * 32768, pcm["2_scott_0_9_9"][:frame_to_sample(n)].astype(np.float32))

        export_warehouse(wh, "npz", tmp_path / "exp", split="train", encoded=False)
        exported = {p.stem: np.load(p) for p in (tmp_path / "exp").glob("*.npz")}
        assert exported and all("audio" in e.files for e in exported.values())

        ds = WindowDataset(wh.root, split="train", fields=("poses", "audio"))
        item = ds[0]
        take = ds.index.takes[ds.index.take[0]].take_id
        start = frame_to_sample(int(ds.index.start[0]))
        np.testing.assert_array_equal(item["audio"].numpy() * 32768,
                                      pcm[take][start:start + 64000].astype(np.float32))
    finally:
        shutil.move(hidden, root / "src")


@pytest.mark.slow
def test_train_at_a_snapshot_ignores_a_changed_source_wav(ingested, tmp_path):
    from flows.ingest import run_ingest
    from flows.train import run_train
    from warehouse.lake import current_snapshot

    root, _ = ingested
    wh = _copy(ingested, tmp_path, "snap")
    src = tmp_path / "src"
    shutil.copytree(root / "src", src)
    snapshot = current_snapshot(wh.connection())
    first = run_train(wh.root, kinds=["audio"], steps=2, quiet=True)["audio"]
    wav = src / "2" / "2_scott_0_9_9.wav"
    samples, rate = sf.read(wav, dtype="int16")
    sf.write(wav, (samples[::-1] // 2).astype(np.int16), rate, subtype="PCM_16")  # different audio, same length
    assert run_ingest(src, wh.root, workers=1, quiet=True).count("ok") == 1  # the changed take lands again
    again = run_train(wh.root, kinds=["audio"], steps=2, snapshot=snapshot, quiet=True)["audio"]
    assert again == first
    now = run_train(wh.root, kinds=["audio"], steps=2, quiet=True)["audio"]
    assert now != first  # trained on the new audio, it is another encoder


@pytest.mark.slow
def test_a_take_without_stored_audio_says_how_to_store_it_and_ingest_fills_it(ingested, tmp_path):
    import pyarrow as pa

    from flows.ingest import run_ingest
    from schemas import table_spec
    from warehouse.audio import AudioNotStored
    from warehouse.features import take_audio
    from warehouse.lake import Replace, commit

    root, pcm = ingested
    wh = _copy(ingested, tmp_path, "old")
    # a take as an older gesturedb stored it: its audio row names a file, no samples in the lake
    empty = table_spec("audio_pcm").schema.empty_table().append_column("speaker_id", pa.array([], pa.int32()))
    commit(wh.connection(), [Replace("audio_pcm", empty, "take_id = ?", ("2_scott_0_10_10",))])
    with pytest.raises(AudioNotStored, match=r"take 2_scott_0_10_10 has no audio in the lake .* run `gesturedb ingest"):
        take_audio(wh, "2_scott_0_10_10")
    summary = run_ingest(root / "src", wh.root, workers=1, quiet=True)
    assert (summary.count("ok"), summary.count("skipped")) == (1, len(TAKES_SPEC) - 1), summary.line
    np.testing.assert_array_equal(take_audio(wh, "2_scott_0_10_10")[:1000] * 32768,
                                  pcm["2_scott_0_10_10"][:1000].astype(np.float32))
    assert run_ingest(root / "src", wh.root, workers=1, quiet=True).count("skipped") == len(TAKES_SPEC)


@pytest.mark.slow
def test_range_reads_cross_chunk_edges_and_pad_past_the_end(ingested):
    from warehouse.audio import range_samples
    from warehouse.store import Warehouse

    root, pcm = ingested
    con = Warehouse(root / "wh").connection()
    take = "2_scott_0_9_9"
    n = len(pcm[take])
    starts = np.array([0, AUDIO_CHUNK_SAMPLES - 10, n - 100, n + 5])
    got = range_samples(con, [take] * 4, starts, 300)
    padded = np.concatenate([pcm[take], np.zeros(1000, np.int16)]).astype(np.float32)
    for row, s in zip(got, starts):
        np.testing.assert_array_equal(row * 32768, padded[s:s + 300])


@pytest.mark.parametrize("n, rows", [(0, 1), (5, 1), (AUDIO_CHUNK_SAMPLES, 1), (AUDIO_CHUNK_SAMPLES + 1, 2)])
def test_pcm_rows_round_trip_16_bit_values_exactly(n, rows):
    from pipeline.formats.pcm import binary_pcm16_samples
    from warehouse.rows import pcm_chunks

    ints = np.random.default_rng(n).integers(-32768, 32768, n).astype(np.int16)
    chunks = pcm_chunks(ints.astype(np.float32) / 32768)  # what soundfile gives for a 16-bit file
    assert len(chunks) == rows  # no samples still stores one (empty) row: the take's audio is there
    assert [len(c.as_py()) for c in chunks] == [2 * min(AUDIO_CHUNK_SAMPLES, n - i * AUDIO_CHUNK_SAMPLES)
                                                for i in range(rows)]
    np.testing.assert_array_equal(binary_pcm16_samples(chunks) * 32768, ints.astype(np.float32))
