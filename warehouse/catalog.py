"""The lake's catalog objects: table and column documentation, ready views, macros, schema versions.

Views live in the lake itself, so the plain `duckdb` CLI sees them after an ATTACH; macros cannot be
stored in a DuckLake and are created on every connection that `connect` opens.
"""
from __future__ import annotations

import hashlib
import threading

import duckdb
import pyarrow as pa

from schemas import TABLES
from warehouse.lake import ALIAS, ensure_tables, transaction, with_retry
from warehouse.location import sql_quote
from warehouse.store import Warehouse

# Ready-made views for the questions users ask first; documented in the README.
SUMMARY_VIEWS = {
    "split_minutes": """
        SELECT t.speaker_id, t.speaker_name, s.split, count(DISTINCT t.take_id) AS takes,
               round(sum(s.end_s - s.start_s) / 60, 3) AS minutes
        FROM takes t JOIN splits s USING (take_id)
        GROUP BY ALL ORDER BY t.speaker_id, s.split""",
    "speaker_minutes": """
        SELECT speaker_id, speaker_name, count(*) AS takes, round(sum(duration_s) / 60, 3) AS minutes,
               sum(n_frames) AS frames_60fps, count(*) FILTER (audio_mismatch) AS audio_mismatches
        FROM takes GROUP BY ALL ORDER BY speaker_id""",
    # Lengths that don't match: per take, what motion, audio and words last, what the BVH header says, and the cut
    "alignment": """
        SELECT t.take_id, t.speaker_id, coalesce(t.dataset, 'beat') AS dataset, t.source_fps,
               t.source_frame_time, t.source_frames, t.header_frames, t.header_frames - t.source_frames AS header_extra,
               round(t.motion_s, 4) AS motion_s, round(t.header_motion_s, 4) AS header_motion_s,
               round(t.audio_duration_s, 4) AS audio_s, round(t.words_duration_s, 4) AS words_s,
               round(t.audio_duration_s - t.motion_s, 4) AS audio_minus_motion_s,
               round(t.words_duration_s - t.motion_s, 4) AS words_minus_motion_s,
               round(t.source_frames / nullif(t.audio_duration_s, 0), 3) AS implied_fps,
               t.overlap, round(t.duration_s, 4) AS cut_s, t.audio_mismatch
        FROM takes t ORDER BY t.speaker_id, t.take_id""",
    "error_summary": """
        SELECT severity, stage, error_class, count(*) AS events, count(DISTINCT take_id) AS takes,
               max("at") AS last_at, any_value(message) AS example
        FROM ingest_errors GROUP BY ALL ORDER BY severity, events DESC""",
    "open_errors": """
        SELECT e.* FROM ingest_errors e
        WHERE e.severity = 'error'
          AND NOT EXISTS (SELECT 1 FROM takes t WHERE t.take_id = e.take_id AND t.ingested_at > e."at")
        ORDER BY e."at" DESC""",
}


# Code statistics (issue: SQL inspection of encoders). Every view keeps encoder_id so versions sit side by side.
STATS_VIEWS = {
    "latest_encoders": """
        SELECT * FROM encoders QUALIFY row_number() OVER (PARTITION BY kind ORDER BY created_at DESC) = 1""",
    "code_histogram": """
        SELECT speaker_id, encoder_id, code, count(*) AS n,
               count(*) / sum(count(*)) OVER (PARTITION BY speaker_id, encoder_id) AS frac,
               row_number() OVER (PARTITION BY speaker_id, encoder_id ORDER BY count(*) DESC, code) AS rank
        FROM gesture_codes GROUP BY speaker_id, encoder_id, code""",
    "codebook_usage": """
        WITH counts AS (SELECT encoder_id, code, count(*) AS n FROM gesture_codes GROUP BY encoder_id, code),
             p AS (SELECT encoder_id, code, n, n / sum(n) OVER (PARTITION BY encoder_id) AS p FROM counts)
        SELECT p.encoder_id, any_value(e.n_codes) AS n_codes, count(*) AS used_codes,
               any_value(e.n_codes) - count(*) AS dead_codes, round(count(*) / any_value(e.n_codes), 4) AS usage,
               round(exp(-sum(p * ln(p))), 3) AS perplexity, CAST(sum(n) AS BIGINT) AS units
        FROM p JOIN encoders e USING (encoder_id) GROUP BY p.encoder_id""",
    # from the per-take counts (audio_unit_counts), not from every 10 ms step of audio_units
    "audio_unit_histogram": """
        SELECT encoder_id, CAST("group" AS INTEGER) AS "group", unit, sum(n) AS n
        FROM audio_unit_counts GROUP BY encoder_id, "group", unit""",
    "audio_unit_usage": """
        WITH h AS (SELECT encoder_id, "group", unit, n, n / sum(n) OVER (PARTITION BY encoder_id, "group") AS p
                   FROM audio_unit_histogram)
        SELECT encoder_id, "group", count(*) AS used_units, round(exp(-sum(p * ln(p))), 3) AS perplexity
        FROM h GROUP BY encoder_id, "group"
        ORDER BY encoder_id, "group" """,
    # from the per-take sums (phase_stats), not from every frame of phase
    "phase_amplitude": """
        SELECT speaker_id, encoder_id, CAST(channel AS BIGINT) AS channel,
               sum(amplitude_sum) / sum(frames) AS mean_amplitude,
               sum(frequency_sum) / sum(frames) AS mean_frequency_hz, sum(offset_sum) / sum(frames) AS mean_offset
        FROM phase_stats GROUP BY speaker_id, encoder_id, channel
        ORDER BY speaker_id, encoder_id, channel""",
}

STATS_MACROS = (
    # top_codes(2, 15): a speaker's most frequent codes under the newest gesture VQ-VAE.
    """CREATE OR REPLACE TEMP MACRO top_codes(spk, k) AS TABLE
       SELECT h.* FROM code_histogram h
       WHERE h.speaker_id = spk AND h.rank <= k
         AND h.encoder_id = (SELECT encoder_id FROM latest_encoders WHERE kind = 'gesture_vqvae')
       ORDER BY h.rank""",
    """CREATE OR REPLACE TEMP MACRO top_codes_of(enc, spk, k) AS TABLE
       SELECT * FROM code_histogram WHERE encoder_id = enc AND speaker_id = spk AND rank <= k ORDER BY rank""",
    """CREATE OR REPLACE TEMP MACRO code_sequence(tid, enc) AS TABLE
       SELECT code_index, start_frame, code FROM gesture_codes
       WHERE take_id = tid AND encoder_id = enc ORDER BY code_index""",
)



# The partition key of per-take tables is no column of their specs (it is each Parquet file's folder)
PARTITION_DOCS = {"speaker_id": "speaker id (BEAT: the take name's first number; GENEA and ZEGGS: the recipe's); "
                                "the partition key of the table's Parquet files"}

_THREAD = threading.local()  # read-only connections that `query` keeps, one per thread and lake


def _catalog_digest() -> str:
    """What the catalog objects are: a new gesturedb version with other views or docs rebuilds them once."""
    parts = [f"{n}:{s.version}:{s.doc}:{s.columns}" for n, s in TABLES.items()] + [str(PARTITION_DOCS)]
    parts += [f"{n}:{sql}" for n, sql in {**SUMMARY_VIEWS, **STATS_VIEWS}.items()]
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:16]


def build_catalog(warehouse: Warehouse) -> None:
    """Create the lake's tables, docs, views and schema_versions unless they are current (no new snapshot then)."""
    con = warehouse.connection(create=True)
    digest = _catalog_digest()
    try:
        stored = con.execute("SELECT digest FROM catalog_digest").fetchone()
    except duckdb.CatalogException:
        stored = None
    if stored is not None and stored[0] == digest:
        return
    with_retry(lambda: transaction(con, lambda: _create_objects(con, digest)))
    warehouse.backfill_summaries()  # a warehouse encoded before a summary table existed gets its rows once


def _create_objects(con: duckdb.DuckDBPyConnection, digest: str) -> None:
    ensure_tables(con)  # a new schema version's columns: ALTER TABLE ... ADD COLUMN
    for name, spec in TABLES.items():
        con.execute(f"COMMENT ON TABLE {ALIAS}.\"{name}\" IS '{sql_quote(f'{spec.doc} (schema v{spec.version})')}'")
        for col, _, doc in spec.columns:
            con.execute(f"COMMENT ON COLUMN {ALIAS}.\"{name}\".\"{col}\" IS '{sql_quote(doc)}'")
        if spec.partition:  # a real column in the lake, documented with the rest
            con.execute(f"COMMENT ON COLUMN {ALIAS}.\"{name}\".\"{spec.partition}\" IS "
                        f"'{sql_quote(PARTITION_DOCS[spec.partition])}'")
    for name, sql in {**SUMMARY_VIEWS, **STATS_VIEWS}.items():
        con.execute(f"CREATE OR REPLACE VIEW {ALIAS}.{name} AS {sql}")
    con.execute(f"CREATE OR REPLACE TABLE {ALIAS}.schema_versions (table_name VARCHAR, version INTEGER, doc VARCHAR)")
    con.executemany(f"INSERT INTO {ALIAS}.schema_versions VALUES (?, ?, ?)",
                    [(n, s.version, s.doc) for n, s in TABLES.items()])
    con.execute(f"CREATE OR REPLACE TABLE {ALIAS}.catalog_digest (digest VARCHAR)")
    con.execute(f"INSERT INTO {ALIAS}.catalog_digest VALUES (?)", [digest])
    con.execute(f"CALL {ALIAS}.set_commit_message('gesturedb', 'catalog {digest}')")


def add_macros(con: duckdb.DuckDBPyConnection) -> bool:
    """The code-statistics macros (top_codes, ...), which a DuckLake cannot store, on this connection."""
    for sql in STATS_MACROS:
        try:
            con.execute(sql)
        except duckdb.CatalogException:  # a lake no ingest has finished yet: its views come with build_catalog
            return False
    return True


def connect(warehouse: Warehouse, read_only: bool = True, snapshot: int | None = None,
            at: str | None = None) -> duckdb.DuckDBPyConnection:
    """A new connection with the warehouse attached (read-only unless asked), its views and macros ready.

    With `snapshot` (an id) or `at` (a timestamp) every table reads as it was then.
    """
    from warehouse.lake import check_snapshot, connect_lake

    warehouse.check_layout()
    if not warehouse.exists():
        raise FileNotFoundError(f"no warehouse at {warehouse.root}: run `gesturedb ingest` "
                                "or `gesturedb demo` with this --warehouse first")
    if snapshot is not None:
        check_snapshot(warehouse.connection(), snapshot)
    con = connect_lake(warehouse.location, read_only=read_only or snapshot is not None or at is not None,
                       snapshot=snapshot, at=at)
    add_macros(con)
    return con


def reader(warehouse: Warehouse, snapshot: int | None = None, at: str | None = None) -> duckdb.DuckDBPyConnection:
    """This thread's read-only connection to the warehouse (now, or at a snapshot), with views and macros.

    Kept open (opening one costs ~0.2 s); every query on it still sees the newest snapshot, or the one named.
    """
    key = (warehouse.location, snapshot, at)
    cache = _THREAD.__dict__.setdefault("readers", {})
    con = cache.get(key) if warehouse.exists() else None
    if con is None:
        con = connect(warehouse, snapshot=snapshot, at=at)
        if add_macros(con):  # keep it only once the catalog (views, macros) is complete
            cache[key] = con
    return con


def query(warehouse: Warehouse, sql: str, snapshot: int | None = None, at: str | None = None) -> pa.Table:
    """Run one SQL statement against the warehouse (read-only, now or at a past snapshot) as Arrow."""
    con = reader(warehouse, snapshot, at)
    rel = con.sql(sql) if sql.strip() else None
    return rel.to_arrow_table() if rel is not None else pa.table({})  # statements without rows give None
