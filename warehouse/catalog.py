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
    if not has_files:
        # A typed empty relation keeps queries valid before the first file of a table exists.
        cols = ", ".join(f'CAST(NULL AS {_sql_type(t)}) AS "{n}"' for n, t, _ in spec.columns)
        return f"SELECT {cols}, CAST(NULL AS INTEGER) AS speaker_id WHERE false"
    return (f"SELECT * FROM read_parquet('{spec.name}/*/*.parquet', hive_partitioning = true, "
            f"hive_types = {{'speaker_id': INTEGER}}, union_by_name = true)")


def build_catalog(warehouse: Warehouse) -> Path:
    """(Re)create catalog.duckdb's views; paths are relative to the warehouse folder."""
    root = warehouse.root
    root.mkdir(parents=True, exist_ok=True)
    con = duckdb.connect(str(warehouse.catalog_path))
    try:
        con.execute(f"SET file_search_path = '{_quote(str(root))}'")
        for name, spec in TABLES.items():
            has_files = any(warehouse.table_dir(name).glob("speaker_id=*/*.parquet"))
            source = _source_sql(spec, has_files)
            if spec.per_take and name != "takes":
                # Only rows of the commit the takes row names: a take is visible whole or not at all.
                source = (f"SELECT r.* FROM ({source}) r SEMI JOIN takes t "
                          f"ON r.take_id = t.take_id AND r.commit_id = t.commit_id")
                con.execute(f"CREATE OR REPLACE VIEW {name}_all_commits AS {_source_sql(spec, has_files)}")
            con.execute(f"CREATE OR REPLACE VIEW {name} AS {source}")
            con.execute(f"COMMENT ON VIEW {name} IS '{_quote(f'{spec.doc} (schema v{spec.version})')}'")
            for col, _, doc in spec.columns:
                con.execute(f"COMMENT ON COLUMN {name}.\"{col}\" IS '{_quote(doc)}'")
        for name, sql in SUMMARY_VIEWS.items():
            con.execute(f"CREATE OR REPLACE VIEW {name} AS {sql}")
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
        return con.sql(sql).to_arrow_table() if sql.strip() else pa.table({})
    finally:
        con.close()


def _quote(s: str) -> str:
    return s.replace("'", "''")
