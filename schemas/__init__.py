"""Every warehouse table and column, defined once, with a version per table."""
from schemas.tables import TABLES, TableSpec, table_spec

__all__ = ["TABLES", "TableSpec", "table_spec"]
