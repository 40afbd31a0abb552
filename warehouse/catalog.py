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
from warehouse.views import CATALOG_TABLES, VIEWS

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
    parts += [f"{v}" for v in VIEWS.values()] + [str(CATALOG_TABLES)]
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
    for v in VIEWS.values():
        con.execute(f"CREATE OR REPLACE VIEW {ALIAS}.{v.name} AS {v.sql}")
        con.execute(f"COMMENT ON VIEW {ALIAS}.{v.name} IS '{sql_quote(v.doc)} (columns: column_docs)'")
    for name, (doc, columns) in CATALOG_TABLES.items():
        con.execute(f"CREATE OR REPLACE TABLE {ALIAS}.{name} ({', '.join(f'{c} {t}' for c, t, _ in columns)})")
        con.execute(f"COMMENT ON TABLE {ALIAS}.{name} IS '{sql_quote(doc)}'")
        for col, _, col_doc in columns:
            con.execute(f"COMMENT ON COLUMN {ALIAS}.{name}.{col} IS '{sql_quote(col_doc)}'")
    versions = pa.table({"table_name": list(TABLES), "version": pa.array([s.version for s in TABLES.values()],
                                                                           pa.int32()),
                         "doc": [s.doc for s in TABLES.values()]})
    docs = pa.Table.from_pylist([dict(zip(("object_name", "kind", "column_name", "doc"), r))
                                 for r in column_doc_rows(con)])
    con.register("new_schema_versions", versions)
    con.register("new_column_docs", docs)
    con.execute(f"INSERT INTO {ALIAS}.schema_versions SELECT * FROM new_schema_versions")
    con.execute(f"INSERT INTO {ALIAS}.column_docs SELECT * FROM new_column_docs")
    con.unregister("new_schema_versions")
    con.unregister("new_column_docs")
    con.execute(f"INSERT INTO {ALIAS}.catalog_digest VALUES (?)", [digest])
    con.execute(f"CALL {ALIAS}.set_commit_message('gesturedb', 'catalog {digest}')")


def table_column_docs() -> dict[str, dict[str, str]]:
    """table -> column -> doc, from the schemas (the partition key included) and the catalog's own tables."""
    docs = {}
    for name, spec in TABLES.items():
        docs[name] = {col: doc for col, _, doc in spec.columns}
        if spec.partition:
            docs[name][spec.partition] = PARTITION_DOCS[spec.partition]
    docs.update({name: {c: d for c, _, d in columns} for name, (_, columns) in CATALOG_TABLES.items()})
    return docs


def column_doc_rows(con: duckdb.DuckDBPyConnection) -> list[tuple[str, str, str, str | None]]:
    """(object, kind, column, doc) of every table column and of every view column as the view now reads."""
    docs = table_column_docs()
    rows = [(t, "table", c, d) for t, cols in docs.items() for c, d in cols.items()]
    for v in VIEWS.values():
        for (column,) in con.execute(f"SELECT column_name FROM (DESCRIBE {ALIAS}.{v.name})").fetchall():
            rows.append((v.name, "view", column, v.column_doc(column, docs)))
    return rows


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

    warehouse.require()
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
