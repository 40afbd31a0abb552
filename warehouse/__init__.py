"""Parquet and DuckDB I/O: the warehouse, its catalog, and the search layer queries."""
