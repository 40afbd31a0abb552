"""The lake's ready views: their SQL, what each answers, and a doc for every column it shows.

DuckDB keeps no comments on a view's columns, so `build_catalog` writes every column's doc, of tables and
views, to the table `column_docs`. A view column that passes a source column through takes that column's doc;
the columns a view computes carry their own.
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class View:
    """One ready view: its SQL, the tables it reads (whose docs its passed-through columns take), its own docs."""

    name: str
    doc: str
    sql: str
    sources: tuple[str, ...]
    columns: tuple[tuple[str, str], ...] = ()  # the docs of the columns it computes

    def column_doc(self, column: str, source_docs: dict[str, dict[str, str]]) -> str | None:
        """The doc of one of its columns: its own, else the first source table's column of that name."""
        own = dict(self.columns)
        if column in own:
            return own[column]
        return next((source_docs[s][column] for s in self.sources if column in source_docs.get(s, {})), None)


VIEWS: dict[str, View] = {}  # in the order `gesturedb sql --help` lists them


def _view(name: str, doc: str, sql: str, sources: tuple[str, ...], **columns: str) -> None:
    VIEWS[name] = View(name, doc, sql, sources, tuple(columns.items()))


# --- what was ingested (the questions users ask first) -------------------------------------------------
_view("split_minutes", "Takes and minutes per speaker and split.", """
        SELECT t.speaker_id, t.speaker_name, s.split, count(DISTINCT t.take_id) AS takes,
               round(sum(s.end_s - s.start_s) / 60, 3) AS minutes
        FROM takes t JOIN splits s USING (take_id)
        GROUP BY ALL ORDER BY t.speaker_id, s.split""", ("takes", "splits"),
      takes="takes with time in this split", minutes="minutes of this split's time ranges")
_view("speaker_minutes", "Takes, minutes and frames per speaker.", """
        SELECT speaker_id, speaker_name, count(*) AS takes, round(sum(duration_s) / 60, 3) AS minutes,
               sum(n_frames) AS frames_60fps, count(*) FILTER (audio_mismatch) AS audio_mismatches
        FROM takes GROUP BY ALL ORDER BY speaker_id""", ("takes",),
      takes="committed takes", minutes="minutes of stored motion (after the cut)",
      frames_60fps="stored frames at 60 fps", audio_mismatches="takes whose audio and motion lengths differ")
# Lengths that don't match: per take, what motion, audio and words last, what the BVH header says, and the cut
_view("alignment", "Per take: how long motion, audio and words last, what the BVH header says, and the cut.", """
        SELECT t.take_id, t.speaker_id, coalesce(t.dataset, 'beat') AS dataset, t.source_fps,
               t.source_frame_time, t.source_frames, t.header_frames, t.header_frames - t.source_frames AS header_extra,
               round(t.motion_s, 4) AS motion_s, round(t.header_motion_s, 4) AS header_motion_s,
               round(t.audio_duration_s, 4) AS audio_s, round(t.words_duration_s, 4) AS words_s,
               round(t.audio_duration_s - t.motion_s, 4) AS audio_minus_motion_s,
               round(t.words_duration_s - t.motion_s, 4) AS words_minus_motion_s,
               round(t.source_frames / nullif(t.audio_duration_s, 0), 3) AS implied_fps,
               t.overlap, round(t.duration_s, 4) AS cut_s, t.audio_mismatch
        FROM takes t ORDER BY t.speaker_id, t.take_id""", ("takes",),
      dataset="the recipe that ingested the take (takes before v2: beat)",
      header_extra="frames the BVH header claims beyond the data lines read (negative: fewer claimed)",
      audio_s="seconds of decoded audio", words_s="seconds the words tier spans (null without words)",
      audio_minus_motion_s="audio seconds minus motion seconds", words_minus_motion_s="words seconds minus motion seconds",
      implied_fps="the motion's frame rate if it lasted as long as its audio", cut_s="seconds stored (the --overlap cut)")
_view("error_summary", "Ingest errors and warnings grouped by severity, stage and class.", """
        SELECT severity, stage, error_class, count(*) AS events, count(DISTINCT take_id) AS takes,
               max("at") AS last_at, any_value(message) AS example
        FROM ingest_errors GROUP BY ALL ORDER BY severity, events DESC""", ("ingest_errors",),
      events="error rows (one per failed attempt or warning)", takes="distinct takes they concern",
      last_at="when the latest of them happened", example="the message of one of them")
_view("open_errors", "Errors of takes not committed since they failed (newest first).", """
        SELECT e.* FROM ingest_errors e
        WHERE e.severity = 'error'
          AND NOT EXISTS (SELECT 1 FROM takes t WHERE t.take_id = e.take_id AND t.ingested_at > e."at")
        ORDER BY e."at" DESC""", ("ingest_errors",))

# --- code statistics (SQL inspection of encoders): every view keeps encoder_id so versions sit side by side
_view("latest_encoders", "The newest encoder of each kind.", """
        SELECT * FROM encoders QUALIFY row_number() OVER (PARTITION BY kind ORDER BY created_at DESC) = 1""",
      ("encoders",))
_view("code_histogram", "How often each gesture code occurs, per speaker and encoder, ranked.", """
        SELECT speaker_id, encoder_id, code, count(*) AS n,
               count(*) / sum(count(*)) OVER (PARTITION BY speaker_id, encoder_id) AS frac,
               row_number() OVER (PARTITION BY speaker_id, encoder_id ORDER BY count(*) DESC, code) AS rank
        FROM gesture_codes GROUP BY speaker_id, encoder_id, code""", ("gesture_codes",),
      n="gesture units with this code", frac="share of the speaker's units under this encoder",
      rank="1 for the most frequent code (ties by code)")
_view("codebook_usage", "Per gesture encoder: codes used, dead codes, usage and perplexity.", """
        WITH counts AS (SELECT encoder_id, code, count(*) AS n FROM gesture_codes GROUP BY encoder_id, code),
             p AS (SELECT encoder_id, code, n, n / sum(n) OVER (PARTITION BY encoder_id) AS p FROM counts)
        SELECT p.encoder_id, any_value(e.n_codes) AS n_codes, count(*) AS used_codes,
               any_value(e.n_codes) - count(*) AS dead_codes, round(count(*) / any_value(e.n_codes), 4) AS usage,
               round(exp(-sum(p * ln(p))), 3) AS perplexity, CAST(sum(n) AS BIGINT) AS units
        FROM p JOIN encoders e USING (encoder_id) GROUP BY p.encoder_id""", ("gesture_codes", "encoders"),
      used_codes="codes that occur at least once", dead_codes="codes that never occur",
      usage="used_codes / n_codes", perplexity="exp of the entropy of the code distribution (n_codes at best)",
      units="gesture units encoded")
# from the per-take counts (audio_unit_counts), not from every 10 ms step of audio_units
_view("audio_unit_histogram", "How often each audio unit occurs, per encoder and group.", """
        SELECT encoder_id, CAST("group" AS INTEGER) AS "group", unit, sum(n) AS n
        FROM audio_unit_counts GROUP BY encoder_id, "group", unit""", ("audio_unit_counts",),
      n="10 ms steps with this unit")
_view("audio_unit_usage", "Per audio encoder and group: units used and perplexity.", """
        WITH h AS (SELECT encoder_id, "group", unit, n, n / sum(n) OVER (PARTITION BY encoder_id, "group") AS p
                   FROM audio_unit_histogram)
        SELECT encoder_id, "group", count(*) AS used_units, round(exp(-sum(p * ln(p))), 3) AS perplexity
        FROM h GROUP BY encoder_id, "group"
        ORDER BY encoder_id, "group" """, ("audio_unit_counts",),
      used_units="units that occur at least once", perplexity="exp of the entropy of the unit distribution")
# from the per-take sums (phase_stats), not from every frame of phase
_view("phase_amplitude", "Mean phase amplitude, frequency and offset per speaker, encoder and channel.", """
        SELECT speaker_id, encoder_id, CAST(channel AS BIGINT) AS channel,
               sum(amplitude_sum) / sum(frames) AS mean_amplitude,
               sum(frequency_sum) / sum(frames) AS mean_frequency_hz, sum(offset_sum) / sum(frames) AS mean_offset
        FROM phase_stats GROUP BY speaker_id, encoder_id, channel
        ORDER BY speaker_id, encoder_id, channel""", ("phase_stats",),
      mean_amplitude="mean amplitude over the speaker's frames", mean_frequency_hz="mean frequency (Hz)",
      mean_offset="mean offset")

# Tables of the catalog itself (not in schemas: they describe the schemas), with their columns' docs
CATALOG_TABLES: dict[str, tuple[str, tuple[tuple[str, str, str], ...]]] = {
    "schema_versions": ("Each table's schema version and doc.", (
        ("table_name", "VARCHAR", "table"), ("version", "INTEGER", "its schema version"),
        ("doc", "VARCHAR", "what it holds"))),
    "column_docs": ("What every column of every table and ready view holds (DuckDB keeps no comments on a "
                    "view's columns).", (
        ("object_name", "VARCHAR", "table or view"), ("kind", "VARCHAR", "table or view"),
        ("column_name", "VARCHAR", "column"), ("doc", "VARCHAR", "what it holds"))),
    "catalog_digest": ("Which version of these catalog objects the lake holds (a new one rebuilds them once).", (
        ("digest", "VARCHAR", "hash of the table specs, docs and view SQL"),)),
}
