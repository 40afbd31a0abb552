"""The DuckDB catalog: one view per table over its Parquet files, with relative paths."""
from __future__ import annotations

from pathlib import Path

import duckdb
import pyarrow as pa

from schemas import TABLES, TableSpec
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
    "audio_unit_histogram": """
        SELECT encoder_id, 0 AS "group", g0 AS unit, count(*) AS n FROM audio_units GROUP BY encoder_id, g0
        UNION ALL
        SELECT encoder_id, 1 AS "group", g1 AS unit, count(*) AS n FROM audio_units GROUP BY encoder_id, g1""",
    "audio_unit_usage": """
        WITH h AS (SELECT encoder_id, "group", unit, n, n / sum(n) OVER (PARTITION BY encoder_id, "group") AS p
                   FROM audio_unit_histogram)
        SELECT encoder_id, "group", count(*) AS used_units, round(exp(-sum(p * ln(p))), 3) AS perplexity
        FROM h GROUP BY encoder_id, "group"
        ORDER BY encoder_id, "group" """,
    "phase_amplitude": """
        SELECT speaker_id, encoder_id, ch AS channel, avg(amplitude[ch + 1]) AS mean_amplitude,
               avg(frequency[ch + 1]) AS mean_frequency_hz, avg("offset"[ch + 1]) AS mean_offset
        FROM phase, range(8) AS c(ch) GROUP BY speaker_id, encoder_id, ch
        ORDER BY speaker_id, encoder_id, channel""",
}

STATS_MACROS = (
    # top_codes(2, 15): a speaker's most frequent codes under the newest gesture VQ-VAE.
    """CREATE OR REPLACE MACRO top_codes(spk, k) AS TABLE
       SELECT h.* FROM code_histogram h
       WHERE h.speaker_id = spk AND h.rank <= k
         AND h.encoder_id = (SELECT encoder_id FROM latest_encoders WHERE kind = 'gesture_vqvae')
       ORDER BY h.rank""",
    """CREATE OR REPLACE MACRO top_codes_of(enc, spk, k) AS TABLE
       SELECT * FROM code_histogram WHERE encoder_id = enc AND speaker_id = spk AND rank <= k ORDER BY rank""",
    """CREATE OR REPLACE MACRO code_sequence(tid, enc) AS TABLE
       SELECT code_index, start_frame, code FROM gesture_codes
       WHERE take_id = tid AND encoder_id = enc ORDER BY code_index""",
)


def _sql_type(t: pa.DataType) -> str:
    if pa.types.is_fixed_size_list(t):
        return f"{_sql_type(t.value_type)}[{t.list_size}]"
    if pa.types.is_list(t):
        return f"{_sql_type(t.value_type)}[]"
    if pa.types.is_timestamp(t):
        return "TIMESTAMPTZ" if t.tz else "TIMESTAMP"
    simple = {pa.string(): "VARCHAR", pa.bool_(): "BOOLEAN", pa.int8(): "TINYINT", pa.int16(): "SMALLINT",
              pa.int32(): "INTEGER", pa.int64(): "BIGINT", pa.float32(): "FLOAT", pa.float64(): "DOUBLE"}
    return simple[t]


def _source_sql(spec: TableSpec, has_files: bool) -> str:
    part = spec.partition
    if not has_files:
        # A typed empty relation keeps queries valid before the first file of a table exists.
        cols = ", ".join(f'CAST(NULL AS {_sql_type(t)}) AS "{n}"' for n, t, _ in spec.columns)
        extra = f", CAST(NULL AS INTEGER) AS {part}" if part else ""
        return f"SELECT {cols}{extra} WHERE false"
    if part is None:
        return f"SELECT * FROM read_parquet('{spec.name}/*.parquet', union_by_name = true)"
    return (f"SELECT * FROM read_parquet('{spec.name}/*/*.parquet', hive_partitioning = true, "
            f"hive_types = {{'{part}': INTEGER}}, union_by_name = true)")


def _view_sql(spec: TableSpec, has_files: bool) -> str:
    source = _source_sql(spec, has_files)
    # Only rows of the take commit the takes row names: a take is visible whole or not at all, and
    # encoder output of a take's earlier sources is hidden until it is encoded again.
    key = {"take": "commit_id", "derived": "take_commit_id"}.get(spec.layout)
    if key is None or spec.name == "takes":
        return source
    return (f"SELECT r.* FROM ({source}) r SEMI JOIN takes t "
            f"ON r.take_id = t.take_id AND r.{key} = t.commit_id")


def build_catalog(warehouse: Warehouse) -> Path:
    """(Re)create catalog.duckdb's views and macros; paths are relative to the warehouse folder."""
    root = warehouse.root
    root.mkdir(parents=True, exist_ok=True)
    con = duckdb.connect(str(warehouse.catalog_path))
    try:
        con.execute(f"SET file_search_path = '{_quote(str(root))}'")
        for name, spec in TABLES.items():
            has_files = bool(warehouse.files(name))
            if spec.layout in ("take", "derived") and name != "takes":
                con.execute(f"CREATE OR REPLACE VIEW {name}_all_commits AS {_source_sql(spec, has_files)}")
            con.execute(f"CREATE OR REPLACE VIEW {name} AS {_view_sql(spec, has_files)}")
            con.execute(f"COMMENT ON VIEW {name} IS '{_quote(f'{spec.doc} (schema v{spec.version})')}'")
            for col, _, doc in spec.columns:
                con.execute(f"COMMENT ON COLUMN {name}.\"{col}\" IS '{_quote(doc)}'")
        for name, sql in {**SUMMARY_VIEWS, **STATS_VIEWS}.items():
            con.execute(f"CREATE OR REPLACE VIEW {name} AS {sql}")
        for sql in STATS_MACROS:
            con.execute(sql)
        con.execute("CREATE OR REPLACE TABLE schema_versions (table_name VARCHAR, version INTEGER, doc VARCHAR)")
        con.executemany("INSERT INTO schema_versions VALUES (?, ?, ?)",
                        [(n, s.version, s.doc) for n, s in TABLES.items()])
    finally:
        con.close()
    return warehouse.catalog_path


def connect(warehouse: Warehouse, read_only: bool = True) -> duckdb.DuckDBPyConnection:
    """Open the catalog with its relative paths resolved against the warehouse folder."""
    if not warehouse.catalog_path.exists():
        raise FileNotFoundError(f"no catalog at {warehouse.catalog_path}: run `gesturedb ingest` "
                                "or `gesturedb demo` with this --warehouse first")
    con = duckdb.connect(str(warehouse.catalog_path), read_only=read_only)
    con.execute(f"SET file_search_path = '{_quote(str(warehouse.root))}'")
    return con


def query(warehouse: Warehouse, sql: str) -> pa.Table:
    """Run one SQL statement against the catalog and return its result as Arrow."""
    con = connect(warehouse)
    try:
        rel = con.sql(sql) if sql.strip() else None
        return rel.to_arrow_table() if rel is not None else pa.table({})  # statements without rows give None
    finally:
        con.close()


def _quote(s: str) -> str:
    return s.replace("'", "''")
