"""Per-take summaries of derived tables, computed in the commit that writes their source rows.

`phase_amplitude` and `audio_unit_usage` would otherwise scan every frame and step of every take (millions of
rows at full BEAT); their summaries hold a few rows per take, so the views stay fast as the warehouse grows.
"""
from __future__ import annotations

import duckdb
import pyarrow as pa

from pipeline.contract import PHASE_CHANNELS
from schemas.tables import SUMMARY_TABLES, table_spec

# summary table -> SQL over `source` (one take's rows of the table it sums up), in the summary's columns
SUMMARY_SQL = {
    "phase_stats": f"""
        SELECT take_id, CAST(ch AS SMALLINT) AS channel, count(*) AS frames,
               sum(amplitude[ch + 1]) AS amplitude_sum, sum(frequency[ch + 1]) AS frequency_sum,
               sum("offset"[ch + 1]) AS offset_sum, encoder_id, take_commit_id
        FROM source, range({PHASE_CHANNELS}) AS c(ch) GROUP BY take_id, ch, encoder_id, take_commit_id""",
    "audio_unit_counts": """
        SELECT take_id, CAST(0 AS TINYINT) AS "group", g0 AS unit, count(*) AS n, encoder_id, take_commit_id
        FROM source GROUP BY ALL
        UNION ALL
        SELECT take_id, CAST(1 AS TINYINT) AS "group", g1 AS unit, count(*) AS n, encoder_id, take_commit_id
        FROM source GROUP BY ALL""",
}
assert set(SUMMARY_SQL) == set(SUMMARY_TABLES), "every summary table of schemas/ needs its SQL here"


def summaries_of(tables: dict[str, pa.Table]) -> dict[str, pa.Table]:
    """The summary rows of every table in `tables` that has a summary (source rows without partition column)."""
    out = {}
    for name in SUMMARY_TABLES:
        source_name = table_spec(name).summary_of
        if source_name not in tables:
            continue
        con = duckdb.connect()
        con.register("source", tables[source_name])
        out[name] = con.sql(SUMMARY_SQL[name]).to_arrow_table().cast(table_spec(name).schema)
        con.close()
    return out
