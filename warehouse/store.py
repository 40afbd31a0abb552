"""The warehouse: every table of schemas/ in one DuckLake, written in one transaction per take or encoder.

A local warehouse folder holds `catalog.sqlite` (the DuckLake catalog) and `data/` (its Parquet files).
A take's rows in all its tables land in one transaction, so a reader sees a take whole or not at all; every
transaction is a snapshot that can be read again later (`AT (VERSION => n)`).
"""
from __future__ import annotations

import threading
from dataclasses import dataclass
from pathlib import Path

import duckdb
import numpy as np
import pyarrow as pa

from schemas import TABLES, table_spec
from schemas.tables import SUMMARY_TABLES
from warehouse.lake import Replace, commit, connect_lake
from warehouse.location import LakeLocation, read_lake_file, sql_list, sql_quote, write_lake_file
from warehouse.summaries import summaries_of

PER_TAKE_TABLES = tuple(n for n, t in TABLES.items() if t.per_take)
# encoders' rows and their summaries: made from a take commit, deleted when the take's commit changes
TAKE_DERIVED_TABLES = tuple(n for n, t in TABLES.items() if t.derived)
# The column that names one stored object of each global table: writing it again replaces it.
GLOBAL_KEYS = {"encoders": "encoder_id", "code_signatures": "encoder_id", "generations": "generation_id",
               "evaluations": "evaluation_id", "skeletons": "skeleton_id", "runs": "run_id",
               "joint_maps": "joint_map"}


@dataclass
class TakeRows:
    """One take's rows in every per-take table, ready to commit (a group commit holds several)."""

    speaker_id: int
    take_id: str
    commit_id: str
    tables: dict[str, pa.Table]
    skeleton: tuple[str, pa.Table] | None = None  # (skeleton_id, skeletons rows)
    joint_map: tuple[str, pa.Table] | None = None  # (name, joint_maps rows)
    errors: pa.Table | None = None  # ingest_errors rows (warnings) that land with the take

    @property
    def nbytes(self) -> int:
        """Arrow bytes of its rows (what a group's size is counted in)."""
        return sum(t.nbytes for t in self.tables.values())


def _concat(parts: list[pa.Table], empty: pa.Table) -> pa.Table:
    """The rows of several takes as one table."""
    full = [p for p in parts if p.num_rows]
    return pa.concat_tables(full) if full else empty


MISSING_HINT = "run `gesturedb ingest` or `gesturedb demo` with this --warehouse first"

# One connection per thread and lake: opening one loads extensions and attaches (~0.2 s), and a DuckDB
# connection must not be shared between threads.
_THREAD = threading.local()


class Warehouse:
    """One warehouse: a DuckLake whose catalog and files live in the folder `root`, or where its lake.json says."""

    def __init__(self, root: str | Path, location: LakeLocation | None = None, run_id: str | None = None):
        self.root = Path(root).resolve()
        self.location = location or read_lake_file(self.root) or LakeLocation.local(self.root)
        self.run_id = run_id  # the flow run whose commits these are (snapshot metadata)

    @classmethod
    def open(cls, root: str | Path, catalog: str | None = None, data: str | None = None,
             create: bool = True) -> Warehouse:
        """The warehouse at `root`; `--catalog`/`--data` place a new one elsewhere and are written to lake.json
        (not with `create=False`: the same checks, nothing written).

        Naming a different catalog or files root than an existing warehouse's is refused."""
        wh = cls(root)
        if catalog is None and data is None:
            return wh
        wanted = LakeLocation.from_options(wh.root, catalog, data)
        if read_lake_file(wh.root) is None and not wh.catalog_path.is_file():
            if create:
                write_lake_file(wh.root, wanted)
            return cls(wh.root, wanted)
        if wanted != wh.location:
            raise ValueError(f"--warehouse {wh.root} is {wh.location.describe()}; --catalog/--data name "
                             f"{wanted.describe()}: leave them out, or give a new --warehouse folder")
        return wh

    def for_run(self, run_id: str | None) -> Warehouse:
        """This warehouse, with commits labelled as made by flow run `run_id`."""
        return Warehouse(self.root, self.location, run_id)

    @property
    def catalog_path(self) -> Path:
        """The SQLite catalog of a local warehouse."""
        return self.root / "catalog.sqlite"

    def exists(self) -> bool:
        """True when the warehouse has been created (by an ingest or a demo), or names a remote catalog."""
        sqlite = self.location.sqlite_file
        return sqlite.is_file() if sqlite is not None else True

    def check_layout(self) -> None:
        """Refuse a folder written by gesturedb before the DuckLake warehouse (Parquet files + catalog.duckdb)."""
        if (self.root / "catalog.duckdb").is_file() and not self.catalog_path.is_file():
            raise ValueError(f"{self.root} is a warehouse of the earlier layout (catalog.duckdb and Parquet folders, "
                             "before DuckLake); ingest its sources again into a new folder: "
                             "gesturedb ingest SOURCE --warehouse NEW_FOLDER")

    def require(self) -> Warehouse:
        """This warehouse, or the one "no warehouse" error every command and reader gives (what is missing,
        and how to make it)."""
        if not self.root.exists():
            raise FileNotFoundError(f"no warehouse at {self.root}: the folder does not exist; {MISSING_HINT}")
        if not self.root.is_dir():
            raise NotADirectoryError(f"--warehouse {self.root} is a file, not a warehouse folder")
        self.check_layout()
        if not self.exists():
            raise FileNotFoundError(f"no warehouse at {self.root} (no {self.catalog_path.name}); {MISSING_HINT}")
        return self

    def connection(self, create: bool = False) -> duckdb.DuckDBPyConnection:
        """This thread's connection to the lake; `create` makes the lake and its tables when absent."""
        self.check_layout()
        cache = _THREAD.__dict__.setdefault("connections", {})
        con = cache.get(self.location)
        if con is None or (create and not self.exists()):
            if not create:
                self.require()
            con = cache[self.location] = connect_lake(self.location, create=create)
        return con

    def close(self) -> None:
        """Close this thread's connection (a new one opens on the next use)."""
        con = _THREAD.__dict__.get("connections", {}).pop(self.location, None)
        if con is not None:
            con.close()

    def _commit(self, changes: list[Replace], message: str, create: bool = False) -> int:
        return commit(self.connection(create=create), changes, message, self.run_id)

    # --- writes -----------------------------------------------------------------------------------------
    def _rows(self, name: str, table: pa.Table, speaker_id: int | None) -> pa.Table:
        """Rows as stored: the spec's columns, plus the partition column."""
        spec = table_spec(name)
        if table.schema.remove_metadata() != spec.schema.remove_metadata():
            raise ValueError(f"table {name}: schema does not match schemas/{name} v{spec.version}:\n"
                             f"{table.schema.remove_metadata()}\nexpected\n{spec.schema.remove_metadata()}")
        if spec.partition:
            table = table.append_column(spec.partition, pa.array(np.full(table.num_rows, speaker_id or 0, np.int32))
                                        if speaker_id is not None else pa.nulls(table.num_rows, pa.int32()))
        return table

    def commit_take(self, speaker_id: int, take_id: str, commit_id: str, tables: dict[str, pa.Table],
                    skeleton: tuple[str, pa.Table] | None = None, joint_map: tuple[str, pa.Table] | None = None) -> int:
        """Replace one take's rows in every per-take table in one transaction; returns its snapshot."""
        return self.commit_takes([TakeRows(speaker_id, take_id, commit_id, tables, skeleton, joint_map)])

    def commit_takes(self, takes: list[TakeRows]) -> int:
        """Replace whole takes' rows in every per-take table, all in one transaction; returns its snapshot.

        A group commit: one statement per table for the lot, and a DELETE only where a take was stored
        before (decided inside the transaction), so a new take costs its INSERTs only. Encoder rows made
        from a take's earlier sources are removed with them: `encode` makes them anew. A reader, or a process
        killed mid-way, sees every take of the group or none of them.
        """
        if not takes:
            raise ValueError("a group commit needs at least one take")
        if len({t.take_id for t in takes}) != len(takes):
            raise ValueError("a group commit holds each take once")
        for t in takes:
            if "takes" not in t.tables:
                raise ValueError(f"take {t.take_id}: a take commit needs its takes row")
        rows = {name: _concat([self._rows(name, t.tables[name], t.speaker_id) for t in takes if name in t.tables],
                              self._rows(name, table_spec(name).schema.empty_table(), None))
                for name in PER_TAKE_TABLES}
        errors = [self._rows("ingest_errors", t.errors, t.speaker_id) for t in takes if t.errors is not None]
        con = self.connection(create=True)

        def decide() -> list[Replace]:
            ids = sql_list([t.take_id for t in takes])
            stored = {r[0] for r in con.execute(f"SELECT take_id FROM takes WHERE take_id IN ({ids})").fetchall()}
            again = [t for t in takes if t.take_id in stored]
            # rows of a take live in per-take tables only beside its takes row, and encoder rows only for a take
            # that was stored: a take that is not there yet has nothing to delete anywhere
            where = f"take_id IN ({sql_list([t.take_id for t in again])})" if again else None
            changes = [Replace(name, rows[name], where) for name in PER_TAKE_TABLES]
            if again:
                stale = " OR ".join(f"(take_id = '{sql_quote(t.take_id)}' AND take_commit_id <> '{sql_quote(t.commit_id)}')"
                                    for t in again)
                empty = {name: self._rows(name, table_spec(name).schema.empty_table(), None) for name in
                         TAKE_DERIVED_TABLES}
                changes += [Replace(name, empty[name], stale) for name in empty]
            changes += [Replace("ingest_errors", e) for e in errors]
            return self._shared_objects(con, takes) + changes

        each = ", ".join(f"{t.take_id} {t.commit_id}" for t in takes)  # the snapshot names every take it holds
        return commit(con, decide, f"ingest {each}" if len(takes) == 1 else f"ingest {len(takes)} takes: {each}",
                      self.run_id)

    def _shared_objects(self, con: duckdb.DuckDBPyConnection, takes: list[TakeRows]) -> list[Replace]:
        """The skeletons and joint maps of a group that the lake does not hold yet (or holds from a larger take)."""
        changes = []
        skeletons: dict[str, TakeRows] = {}
        for t in sorted((t for t in takes if t.skeleton is not None), key=lambda t: t.take_id):
            skeletons.setdefault(t.skeleton[0], t)  # the smallest take id of the group that uses each skeleton
        for skeleton_id, t in skeletons.items():
            stored = con.execute("SELECT min(source_take_id) FROM skeletons WHERE skeleton_id = ?",
                                 [skeleton_id]).fetchone()[0]
            # Content-addressed and stored once; its reference frame comes from the smallest take id that uses
            # it (as that take's sources are now), so that a warehouse holds the same skeleton rows whatever
            # order its takes were ingested in.
            if stored is None or t.take_id <= stored:
                changes.append(Replace("skeletons", self._rows("skeletons", t.skeleton[1], t.speaker_id),
                                       "skeleton_id = ?", (skeleton_id,), exclusive=True))
        maps = {t.joint_map[0]: t.joint_map[1] for t in takes if t.joint_map is not None}
        for name, map_rows in maps.items():  # a joint map is code, the same in every warehouse: stored once
            if not con.execute("SELECT count(*) FROM joint_maps WHERE joint_map = ?", [name]).fetchone()[0]:
                changes.append(Replace("joint_maps", self._rows("joint_maps", map_rows, None), "joint_map = ?",
                                       (name,), exclusive=True))
        return changes

    def record_errors(self, speaker_id: int, take_id: str, table: pa.Table) -> None:
        """Append ingest_errors rows of one take (history is never rewritten)."""
        self._commit([Replace("ingest_errors", self._rows("ingest_errors", table, speaker_id))],
                     f"ingest errors {take_id}", create=True)

    def has_derived(self, tables: tuple[str, ...], take_id: str, encoder_id: str, take_commit_id: str) -> bool:
        """True when an encoder's rows of one take commit are stored in every one of `tables`."""
        con = self.connection()
        return all(con.execute(f'SELECT count(*) > 0 FROM "{t}" WHERE take_id = ? AND encoder_id = ? '
                               "AND take_commit_id = ?", [take_id, encoder_id, take_commit_id]).fetchone()[0]
                   for t in tables)

    def derived_takes(self, tables: tuple[str, ...], encoder_id: str) -> set[tuple[str, str]]:
        """(take_id, take_commit_id) of every take an encoder's rows are stored for in all of `tables`: one
        query per table, so a run that has nothing to do finds that out without a task per take."""
        con = self.connection()
        found = None
        for t in tables:
            rows = set(con.execute(f'SELECT DISTINCT take_id, take_commit_id FROM "{t}" WHERE encoder_id = ?',
                                   [encoder_id]).fetchall())
            found = rows if found is None else found & rows
        return found or set()

    def commit_derived(self, speaker_id: int, take_id: str, encoder_id: str, tables: dict[str, pa.Table]) -> int:
        """Store an encoder's rows of one take in all its tables, and their summaries, in one transaction,
        replacing earlier ones."""
        for name in tables:
            if table_spec(name).layout != "derived" or table_spec(name).summary_of:
                raise ValueError(f"{name} is not a derived table an encoder writes")
        tables = {**tables, **summaries_of(tables)}
        changes = [Replace(name, self._rows(name, rows, speaker_id), "take_id = ? AND encoder_id = ?",
                           (take_id, encoder_id)) for name, rows in tables.items()]
        return self._commit(changes, f"encode {take_id} {encoder_id}")

    def commit_derived_many(self, items: list[tuple[int, str, str, dict[str, pa.Table]]]) -> int:
        """Store encoders' rows of many takes, (speaker_id, take_id, encoder_id, tables) each, in one
        transaction: one DELETE and one INSERT per table for the lot."""
        if not items:
            raise ValueError("a group commit needs at least one take")
        by_table: dict[str, list[pa.Table]] = {}
        for speaker_id, _, _, tables in items:
            for name in tables:
                if table_spec(name).layout != "derived" or table_spec(name).summary_of:
                    raise ValueError(f"{name} is not a derived table an encoder writes")
            for name, rows in {**tables, **summaries_of(tables)}.items():
                by_table.setdefault(name, []).append(self._rows(name, rows, speaker_id))
        pairs = " OR ".join(f"(take_id = '{sql_quote(t)}' AND encoder_id = '{sql_quote(e)}')" for _, t, e, _ in items)
        changes = [Replace(name, pa.concat_tables(parts), pairs) for name, parts in by_table.items()]
        return self._commit(changes, f"encode {len(items)} takes")

    def backfill_summaries(self) -> int:
        """Summaries for derived rows stored before their summary table existed; returns the takes done."""
        con, done = self.connection(), 0
        for name in SUMMARY_TABLES:
            source = table_spec(name).summary_of
            missing = con.execute(
                f'SELECT DISTINCT take_id, encoder_id, speaker_id FROM "{source}" s WHERE NOT EXISTS '
                f'(SELECT 1 FROM "{name}" x WHERE x.take_id = s.take_id AND x.encoder_id = s.encoder_id)').fetchall()
            for take_id, encoder_id, speaker_id in missing:  # once per older take: a migration, not a hot path
                rows = con.execute(f'SELECT * EXCLUDE (speaker_id) FROM "{source}" WHERE take_id = ? '
                                   "AND encoder_id = ?", [take_id, encoder_id]).to_arrow_table()
                summary = summaries_of({source: rows.cast(table_spec(source).schema)})[name]
                self._commit([Replace(name, self._rows(name, summary, speaker_id), "take_id = ? AND encoder_id = ?",
                                      (take_id, encoder_id))], f"summary {name} {take_id} {encoder_id}")
                done += 1
        return done

    def write_global(self, table: str, name: str, rows: pa.Table, speaker_id: int | None = None) -> int:
        """Store rows of a table that belongs to no take, replacing the object `name` (its key value)."""
        if table_spec(table).layout != "global":
            raise ValueError(f"{table} is not a global table")
        key = GLOBAL_KEYS[table]
        return self._commit([Replace(table, self._rows(table, rows, speaker_id), f'"{key}" = ?', (name,),
                                     exclusive=True)], f"{table} {name}", create=True)

    # --- reads ------------------------------------------------------------------------------------------
    def read(self, table: str, columns: list[str] | None = None) -> pa.Table:
        """A table's current rows (with its partition column)."""
        spec = table_spec(table)
        if not self.exists():
            schema = spec.schema
            if spec.partition:
                schema = schema.append(pa.field(spec.partition, pa.int32()))
            empty = schema.empty_table()
            return empty if columns is None else empty.select(columns)
        cols = ", ".join(f'"{c}"' for c in columns) if columns else "*"
        return self.connection().sql(f'SELECT {cols} FROM "{table}"').to_arrow_table()

    def datasets(self) -> list[str]:
        """The datasets whose takes the warehouse holds (takes from before datasets were recorded are BEAT's)."""
        t = self.read("takes", ["dataset"])
        return sorted({d or "beat" for d in t.column("dataset").to_pylist()})

    def committed_commits(self) -> dict[str, str]:
        """take_id -> commit_id of every committed take."""
        t = self.read("takes", ["take_id", "commit_id"])
        return dict(zip(t.column("take_id").to_pylist(), t.column("commit_id").to_pylist()))

    def source_stats(self) -> dict[str, str]:
        """take_id -> the stat record of its source files (takes v3), for takes that have one."""
        t = self.read("takes", ["take_id", "source_stat"]) if self.exists() else None
        if t is None or "source_stat" not in t.column_names:
            return {}
        return {k: v for k, v in zip(t.column("take_id").to_pylist(), t.column("source_stat").to_pylist()) if v}
