"""gesturedb: BEAT ingest, Parquet warehouse and DuckDB catalog for QPGesture-style gesture search."""

__version__ = "0.1.0"
# Bumped whenever a stage changes what it writes; takes ingested by another version are re-ingested.
PIPELINE_VERSION = "2"
