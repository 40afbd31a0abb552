"""Large row sets written as Parquet by pyarrow and handed to DuckLake (`ducklake_add_data_files`).

DuckDB's INSERT of an Arrow table with a FLOAT[] column (a take's poses) converts every list into DuckDB's own
vectors before its Parquet writer sees them: measured at about 4x the time pyarrow takes to write the same
rows (bench/ingest.py prints both). For a local lake, a commit's large tables are therefore written here, one
file per table and commit in the table's folder, and registered in the same transaction: the file belongs to
the lake from then on (compaction, expiry and cleanup treat it as one of its own), and readers prune it by
its column statistics as they do DuckDB's own files. Remote files (S3) keep DuckDB's INSERT.
"""
from __future__ import annotations

import os
import uuid
from pathlib import Path

import duckdb
import pyarrow as pa
import pyarrow.parquet as pq

BULK_BYTES = 1 << 20  # below a MiB of rows, DuckDB's INSERT (or its inlining into the catalog) costs as little
ROW_GROUP_ROWS = 122_880  # DuckDB's own row-group size, so readers see the same layout either way
_METADATA = "__ducklake_metadata_{alias}"


def local_data_path(con: duckdb.DuckDBPyConnection, alias: str) -> Path | None:
    """The lake's data folder as this connection attached it, or None for remote (s3://) files."""
    path = con.execute(f"SELECT data_path FROM ducklake_settings('{alias}')").fetchone()[0]
    return None if "://" in path else Path(path)


def table_folder(con: duckdb.DuckDBPyConnection, alias: str, data_path: Path, table: str) -> Path:
    """The folder DuckLake keeps a table's files in (its schema's path, then the table's, under the data path)."""
    meta = _METADATA.format(alias=alias)
    row = con.execute(f"""
        SELECT s.path, s.path_is_relative, t.path, t.path_is_relative
        FROM {meta}.ducklake_table t JOIN {meta}.ducklake_schema s USING (schema_id)
        WHERE t.table_name = ? AND t.end_snapshot IS NULL AND s.end_snapshot IS NULL""", [table]).fetchone()
    if row is None:
        raise ValueError(f"the lake has no table {table}")
    schema_path, schema_relative, table_path, table_relative = row
    base = data_path / schema_path if schema_relative else Path(schema_path)
    return base / table_path if table_relative else Path(table_path)


def wants_files(rows: pa.Table) -> bool:
    """True for rows worth a file of their own."""
    return rows.nbytes >= BULK_BYTES and rows.num_rows > 0


def add_files(con: duckdb.DuckDBPyConnection, alias: str, folder: Path, table: str, rows: pa.Table,
              written: list[Path]) -> None:
    """Write `rows` as one Parquet file in `folder` and add it to `table`, inside the caller's transaction; the
    path goes to `written` first, so a transaction that fails can remove it."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"gesturedb-{uuid.uuid4()}.parquet"
    written.append(path)
    pq.write_table(rows, path, compression="snappy", row_group_size=ROW_GROUP_ROWS,
                   use_dictionary=_dictionary_columns(rows.schema))
    con.execute(f"CALL ducklake_add_data_files('{alias}', '{table}', ?)", [str(path)])


def _dictionary_columns(schema: pa.Schema) -> list[str]:
    # Ids repeat on every row and shrink to a dictionary; pose floats and PCM bytes do not, and pyarrow's
    # attempt at a dictionary for them before it falls back costs more than the rest of the write
    return [f.name for f in schema if pa.types.is_string(f.type)]


def remove_files(paths: list[Path]) -> None:
    """Delete files a failed transaction wrote (they were never part of the lake)."""
    for path in paths:
        try:
            os.unlink(path)
        except FileNotFoundError:
            pass
