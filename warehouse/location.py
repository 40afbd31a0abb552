"""Where a warehouse lives: its catalog (SQLite file or PostgreSQL) and its files (a folder or an S3 prefix).

A local warehouse is a folder: `catalog.sqlite`, `data/` (the lake's Parquet files) and `models/`
(checkpoints). With `--catalog postgresql://...` and/or `--data s3://bucket/prefix`, the folder keeps only
`lake.json`, which names them, so every later command finds them from `--warehouse` alone; the files root
holds `data/` and `models/` just as the folder does. S3 settings are the usual AWS ones (AWS_ACCESS_KEY_ID,
AWS_SECRET_ACCESS_KEY, AWS_REGION, AWS_ENDPOINT_URL for S3-compatible stores), read when a connection opens,
so secrets never reach `lake.json`.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import urlsplit

LAKE_FILE = "lake.json"
REMOTE_SCHEMES = ("s3://",)


@dataclass(frozen=True)
class LakeLocation:
    """A lake's catalog and the root of its files."""

    catalog: str  # 'sqlite:<file>' or 'postgres:<libpq URI>', as DuckLake's ATTACH takes it
    files: str  # a folder or an s3:// prefix, ending in '/': holds data/ and models/

    @classmethod
    def local(cls, root: str | Path) -> LakeLocation:
        """The embedded default: `<root>/catalog.sqlite`, `<root>/data/` and `<root>/models/`."""
        root = Path(root)
        return cls(f"sqlite:{root / 'catalog.sqlite'}", f"{root}/")

    @classmethod
    def from_options(cls, root: str | Path, catalog: str | None, data: str | None) -> LakeLocation:
        """The location that `--catalog` and `--data` name, the local default for what they leave out."""
        default = cls.local(root)
        return cls(parse_catalog(catalog) if catalog else default.catalog,
                   parse_files(data) if data else default.files)

    @property
    def data_path(self) -> str:
        """The lake's DATA_PATH: Parquet files of every table."""
        return self.files + "data/"

    @property
    def models_path(self) -> str:
        """Where checkpoints go."""
        return self.files + "models/"

    @property
    def is_local(self) -> bool:
        """True when the files are on this machine's disk."""
        return not self.files.startswith(REMOTE_SCHEMES)

    @property
    def sqlite_file(self) -> Path | None:
        """The catalog file of a SQLite catalog, else None."""
        return Path(self.catalog[len("sqlite:"):]) if self.catalog.startswith("sqlite:") else None

    @property
    def extensions(self) -> tuple[str, ...]:
        """DuckDB extensions this location needs."""
        needed = ["ducklake", "sqlite_scanner" if self.sqlite_file else "postgres_scanner"]
        if not self.is_local:
            needed.append("httpfs")
        return tuple(needed)

    def describe(self) -> str:
        """Catalog and files, with any password masked, for messages."""
        return f"catalog {_mask(self.catalog)}, files {self.files}"


def parse_catalog(text: str) -> str:
    """`--catalog`: postgresql://user:pass@host:port/db (or postgres://), or a SQLite file path."""
    if text.startswith(("postgresql://", "postgres://")):
        parts = urlsplit(text)
        if not parts.path.strip("/") and "dbname=" not in parts.query:
            raise ValueError(f"--catalog {_mask(text)} names no database: postgresql://USER@HOST:PORT/DATABASE")
        return f"postgres:{text}"
    if "://" in text:
        raise ValueError(f"--catalog {text!r}: give postgresql://USER:PASSWORD@HOST:PORT/DATABASE or a "
                         ".sqlite file path")
    return f"sqlite:{Path(text.removeprefix('sqlite:')).resolve()}"


def parse_files(text: str) -> str:
    """`--data`: s3://bucket/prefix or a local folder; always ends in '/'."""
    if text.startswith("s3://"):
        if not urlsplit(text).netloc:
            raise ValueError(f"--data {text!r} names no bucket: s3://BUCKET/PREFIX")
        return text.rstrip("/") + "/"
    if "://" in text:
        raise ValueError(f"--data {text!r}: give s3://BUCKET/PREFIX or a local folder")
    return f"{Path(text).resolve()}/"


def _mask(catalog: str) -> str:
    """A catalog string with its password replaced by ***."""
    head, sep, tail = catalog.partition("://")
    if not sep or "@" not in tail:
        return catalog
    creds, _, rest = tail.partition("@")
    user, colon, _password = creds.partition(":")
    return f"{head}://{user}{':***' if colon else ''}@{rest}"


# --- lake.json: the folder that names a remote lake ----------------------------------------------------
def read_lake_file(root: Path) -> LakeLocation | None:
    """The location a warehouse folder's lake.json names, or None for a plain local warehouse."""
    path = root / LAKE_FILE
    if not path.is_file():
        return None
    try:
        spec = json.loads(path.read_text())
        return LakeLocation(spec["catalog"], spec["files"])
    except (ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"{path} is not a gesturedb lake file ({exc}); it must hold "
                         '{"catalog": ..., "files": ...}') from None


def write_lake_file(root: Path, location: LakeLocation) -> None:
    """Record where a warehouse's catalog and files are, atomically."""
    root.mkdir(parents=True, exist_ok=True)
    tmp = root / (LAKE_FILE + ".tmp")
    tmp.write_text(json.dumps({"catalog": location.catalog, "files": location.files}, indent=1) + "\n")
    tmp.replace(root / LAKE_FILE)


# --- S3 ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class S3Settings:
    """Credentials and endpoint for S3 or an S3-compatible store, from the usual AWS variables."""

    key_id: str | None
    secret: str | None
    region: str
    endpoint_url: str | None  # e.g. http://127.0.0.1:5000 for a local store

    @classmethod
    def from_env(cls) -> S3Settings:
        """AWS_ACCESS_KEY_ID, AWS_SECRET_ACCESS_KEY, AWS_REGION (or AWS_DEFAULT_REGION), AWS_ENDPOINT_URL."""
        env = os.environ
        return cls(env.get("AWS_ACCESS_KEY_ID"), env.get("AWS_SECRET_ACCESS_KEY"),
                   env.get("AWS_REGION") or env.get("AWS_DEFAULT_REGION") or "us-east-1",
                   env.get("AWS_ENDPOINT_URL_S3") or env.get("AWS_ENDPOINT_URL"))

    def duckdb_secret(self) -> str:
        """CREATE SECRET for httpfs; an endpoint means an S3-compatible store: path-style URLs."""
        parts = ["TYPE s3", f"REGION '{sql_quote(self.region)}'"]
        if self.key_id:
            parts += [f"KEY_ID '{sql_quote(self.key_id)}'", f"SECRET '{sql_quote(self.secret or '')}'"]
        if self.endpoint_url:
            url = urlsplit(self.endpoint_url)
            parts += [f"ENDPOINT '{sql_quote(url.netloc)}'", "URL_STYLE 'path'",
                      f"USE_SSL {'true' if url.scheme == 'https' else 'false'}"]
        return f"CREATE OR REPLACE SECRET gesturedb_s3 ({', '.join(parts)})"

    def fsspec_options(self) -> dict:
        """The same settings for s3fs (checkpoints)."""
        options: dict = {"client_kwargs": {"region_name": self.region}}
        if self.key_id:
            options.update(key=self.key_id, secret=self.secret)
        if self.endpoint_url:
            options["client_kwargs"]["endpoint_url"] = self.endpoint_url
        return options


def sql_quote(text: str) -> str:
    """Text for inside a single-quoted SQL string."""
    return text.replace("'", "''")


def sql_list(values) -> str:
    """Quoted SQL string literals, comma-separated: a literal IN list lets DuckLake skip files and row groups
    by their statistics, where a bound list parameter does not."""
    return ", ".join(f"'{sql_quote(str(v))}'" for v in values)
