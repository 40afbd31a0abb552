"""Table definitions: Arrow schemas, versions and column docs for every Parquet table."""
from __future__ import annotations

from dataclasses import dataclass

import pyarrow as pa

from pipeline.contract import AUDIO_CHUNK_SAMPLES, PHASE_CHANNELS, POSE_DIM, TEXT_DIM

LAYOUTS = ("take", "derived", "global")  # TableSpec.layout


@dataclass(frozen=True)
class TableSpec:
    """One table: the columns stored in its Parquet files, its version and its layout."""

    name: str
    version: int
    doc: str
    columns: tuple[tuple[str, pa.DataType, str], ...]  # (name, type, doc); the partition column excluded
    partition: str | None = "speaker_id"  # hive key, from the folder name, never inside the files
    # take: rows of one take commit, replaced with it; derived: rows an encoder made from one take commit,
    # deleted when the take's commit changes; global: rows that belong to no take commit (skeletons, errors,
    # encoders). One of LAYOUTS.
    layout: str = "take"
    # a derived table that sums up another one per take (`summary_of`), written with it in one commit so that
    # the code-statistics views read a few rows per take instead of every frame
    summary_of: str | None = None

    def __post_init__(self) -> None:
        # a misspelt layout would leave the table out of the per-take and derived lists: its stale rows would stay
        if self.layout not in LAYOUTS:
            raise ValueError(f"table {self.name}: layout {self.layout!r} is not one of {', '.join(LAYOUTS)}")
        if self.summary_of and self.layout != "derived":
            raise ValueError(f"table {self.name}: a summary of {self.summary_of} is derived from its take commits")

    @property
    def per_take(self) -> bool:
        """Rows of one take commit, replaced with it."""
        return self.layout == "take"

    @property
    def derived(self) -> bool:
        """Rows made from one take commit (an encoder's, or their summary), stale once the take's commit changes."""
        return self.layout == "derived"

    @property
    def schema(self) -> pa.Schema:
        meta = {b"gesturedb.table": self.name.encode(), b"gesturedb.version": str(self.version).encode()}
        return pa.schema([pa.field(n, t) for n, t, _ in self.columns], metadata=meta)

    @property
    def column_names(self) -> list[str]:
        return [n for n, _, _ in self.columns]


_ts = pa.timestamp("us", tz="UTC")

TAKES = TableSpec("takes", 3, "One row per committed take: identity, timing and source fingerprints (v2: the "
                  "dataset, its joint map, the alignment of motion, audio and words, and the overlap rule; v3: "
                  "the source files' stat record).", (
    ("take_id", pa.string(), "take name: BEAT's 2_scott_0_1_1, GENEA's trn_2023_v0_000_main-agent, ZEGGS's file stem"),
    ("speaker_name", pa.string(), "speaker name (BEAT: from the take name; GENEA: ID_<n>; ZEGGS: zeggs)"),
    ("recording_type", pa.int8(), "BEAT: 0/1 English speech/conversation, 2/3 Chinese, 4/5 Spanish, 6/7 Japanese"),
    ("language", pa.string(), "language of the recording"),
    ("is_conversation", pa.bool_(), "BEAT's odd recording types; every GENEA take"),
    ("start_id", pa.int16(), "BEAT: first sequence id in the take name"),
    ("end_id", pa.int16(), "BEAT: last sequence id in the take name"),
    ("emotion", pa.string(), "BEAT: emotion by speech take id (conversations neutral); ZEGGS: the style"),
    ("source_fps", pa.int16(), "motion file frame rate, round(1 / frame time)"),
    ("source_frames", pa.int32(), "complete frames in the motion file"),
    ("header_frames", pa.int32(), "the BVH's Frames: header value (the frame count of an SMPL-X archive)"),
    ("fps", pa.int16(), "frame rate of poses (60)"),
    ("n_frames", pa.int32(), "frames in poses: the overlap the take is cut to, at 60 fps"),
    ("duration_s", pa.float64(), "n_frames / fps"),
    ("audio_duration_s", pa.float64(), "decoded audio length, before the cut"),
    ("audio_motion_diff_s", pa.float64(), "audio_duration_s - source motion duration"),
    ("audio_mismatch", pa.bool_(), "audio and motion lengths differ by more than 1 s"),
    ("rotation_convention", pa.string(), "physical (channel-order Euler) or qpgesture (scipy ZXY on XYZ triples)"),
    ("split_rule", pa.string(), "beat or qpgesture (BEAT), csv (BEAT2), folders (GENEA 2023), style (ZEGGS)"),
    ("skeleton_id", pa.string(), "skeletons.skeleton_id of this take's hierarchy"),
    ("bvh_path", pa.string(), "absolute path of the source motion file at ingest (BVH, or BEAT2's .npz)"),
    ("bvh_sha256", pa.string(), "sha256 of the motion file"),
    ("wav_sha256", pa.string(), "sha256 of the audio file"),
    ("textgrid_sha256", pa.string(), "sha256 of the words file (TextGrid or GENEA tsv), null without one"),
    ("semantic_sha256", pa.string(), "sha256 of the semantic .txt, null when absent"),
    ("emotion_sha256", pa.string(), "sha256 of the emotion .csv, null when absent"),
    ("pipeline_version", pa.string(), "gesturedb pipeline version that wrote the take"),
    ("commit_id", pa.string(), "hash of sources, options and pipeline version; rows of other tables carry it"),
    ("ingested_at", _ts, "commit time"),
    ("dataset", pa.string(), "recipe that read the take: beat, beat2, genea2023, zeggs (v2; null: beat)"),
    ("joint_map", pa.string(), "joint_maps.joint_map of its poses: which joints, so how wide (v2; null: beat)"),
    ("has_positions", pa.bool_(), "false when the skeleton has no bone lengths (BEAT2 without --smplx-model)"),
    ("source_frame_time", pa.float64(), "the motion file's frame time, seconds (BVH Frame Time:)"),
    ("motion_s", pa.float64(), "source_frames x source_frame_time"),
    ("header_motion_s", pa.float64(), "header_frames x source_frame_time"),
    ("words_duration_s", pa.float64(), "end of the last word before the cut, null without words"),
    ("overlap", pa.string(), "rule that cut the take: trim, pad or refuse (README: Lengths that don't match)"),
    ("source_stat", pa.string(), ("JSON {role: [absolute path, size, mtime_ns, sha256]} of the source files (v3): "
                                  "a re-run skips hashing a file whose path, size and mtime are unchanged")),
))

SPLITS = TableSpec("splits", 1, "Split membership as time ranges of takes (BEAT cuts some takes in halves).", (
    ("take_id", pa.string(), "take"),
    ("split", pa.string(), "train, val, test or excluded"),
    ("start_s", pa.float64(), "range start, seconds"),
    ("end_s", pa.float64(), "range end, seconds"),
    ("split_rule", pa.string(), "rule that assigned it"),
    ("commit_id", pa.string(), "take commit"),
))

SKELETONS = TableSpec("skeletons", 1, "Full BVH hierarchies, one row per joint, content-addressed by skeleton_id.", (
    ("skeleton_id", pa.string(), "hash of names, parents, offsets, channels and End Sites"),
    ("joint_index", pa.int16(), "joint position in BVH file order"),
    ("joint", pa.string(), "joint name"),
    ("parent_index", pa.int16(), "parent joint_index, -1 for the root"),
    ("offset", pa.list_(pa.float64(), 3), "OFFSET (cm)"),
    ("channels", pa.list_(pa.string()), "channel names in file order"),
    ("channel_start", pa.int16(), "first motion column of this joint"),
    ("end_site_offset", pa.list_(pa.float64(), 3), "End Site OFFSET of a leaf joint, else null"),
    ("reference_values", pa.list_(pa.float32()), "this joint's channel values in the reference frame"),
    ("frame_time", pa.float64(), "source frame time"),
    ("source_take_id", pa.string(), ("take whose data made the reference frame (per-channel median): the "
                                     "smallest take id that uses the skeleton, whatever the ingest order")),
), layout="global")

POSES = TableSpec("poses", 2, "Upper-body rotation matrices at 60 fps, one row per frame (v2: as wide as the "
                  "take's joint map).", (
    ("take_id", pa.string(), "take"),
    ("frame", pa.int32(), "frame index at 60 fps"),
    ("rotmat", pa.list_(pa.float32()),
     f"the joint map's joints x row-major 3x3 local rotation ({POSE_DIM} values for BEAT's 15, Spine..LeftHand)"),
    ("commit_id", pa.string(), "take commit"),
))

AUDIO = TableSpec("audio", 1, "What each take's audio file held and what it decodes to (the samples: audio_pcm).", (
    ("take_id", pa.string(), "take"),
    ("source_path", pa.string(), "absolute path of the audio file at ingest (never read again: audio_pcm holds it)"),
    ("sha256", pa.string(), "sha256 of the file"),
    ("source_format", pa.string(), "real container sniffed from bytes (WAV, MP3, ...)"),
    ("source_subtype", pa.string(), "sample encoding (PCM_16, PCM_24, FLOAT, ...)"),
    ("source_sample_rate", pa.int32(), "rate in the file"),
    ("source_channels", pa.int16(), "channels in the file"),
    ("sample_rate", pa.int32(), "decoded rate (16000)"),
    ("n_samples", pa.int64(), "decoded mono samples (readers cut or pad them to the take's n_frames, v2 takes)"),
    ("duration_s", pa.float64(), "n_samples / sample_rate"),
    ("commit_id", pa.string(), "take commit"),
))

AUDIO_PCM = TableSpec("audio_pcm", 1, "Each take's decoded 16 kHz mono audio as int16 PCM, 4 s per row, versioned with "
                      "the take: every reader of audio reads it here, never the source file.", (
    ("take_id", pa.string(), "take"),
    ("chunk", pa.int32(), f"row k holds samples {AUDIO_CHUNK_SAMPLES} * k .. {AUDIO_CHUNK_SAMPLES} * (k + 1) - 1"),
    ("pcm", pa.binary(), ("int16 little-endian samples (value / 32768 is the decoded float; the last chunk is "
                          "shorter); all of audio.n_samples, before the overlap rule's cut")),
    ("commit_id", pa.string(), "take commit"),
))

WORDS = TableSpec("words", 1, "Word intervals from the TextGrid words tier (silences dropped).", (
    ("take_id", pa.string(), "take"),
    ("word_index", pa.int32(), "order within the take"),
    ("word", pa.string(), "the word"),
    ("start_s", pa.float64(), "start, seconds"),
    ("end_s", pa.float64(), "end, seconds"),
    ("commit_id", pa.string(), "take commit"),
))

ANNOTATIONS = TableSpec("annotations", 1, "BEAT semantic (.txt) and emotion (.csv) label intervals.", (
    ("take_id", pa.string(), "take"),
    ("kind", pa.string(), "semantic or emotion"),
    ("label_index", pa.int32(), "order within the file"),
    ("label", pa.string(), "semantic type or emotion name"),
    ("start_s", pa.float64(), "start, seconds"),
    ("end_s", pa.float64(), "end, seconds"),
    ("score", pa.float64(), "label score"),
    ("keywords", pa.string(), "semantic keywords, empty for emotion"),
    ("commit_id", pa.string(), "take commit"),
))

JOINT_MAPS = TableSpec("joint_maps", 1, "Each joint map's joints: the upper-body name, the dataset's own joint, "
                       "its place in a pose row.", (
    ("joint_map", pa.string(), "joint map name (takes.joint_map)"),
    ("joint_index", pa.int16(), "position in the pose row: values 9 * joint_index .. 9 * joint_index + 8"),
    ("joint", pa.string(), "upper-body joint name (BEAT's: Spine .. LeftHand)"),
    ("source_joint", pa.string(), "the dataset's name for it"),
    ("pose_dim", pa.int16(), "values per pose row of this joint map"),
), partition=None, layout="global")

INGEST_ERRORS = TableSpec("ingest_errors", 1, "Every take that failed or warned, append-only history.", (
    ("take_id", pa.string(), "take (file stem when the name is not a BEAT name)"),
    ("file", pa.string(), "the file at fault"),
    ("stage", pa.string(), "bvh, audio, textgrid, annotations, name, motion, alignment, dataset, take, io"),
    ("error_class", pa.string(), "exception class"),
    ("message", pa.string(), "what is wrong"),
    ("severity", pa.string(), "error (take not committed) or warning (committed, flagged)"),
    ("attempt_commit_id", pa.string(), "commit id the attempt would have had; unchanged failures are not retried"),
    ("pipeline_version", pa.string(), "pipeline version"),
    ("at", _ts, "when"),
), layout="global")

ENCODERS = TableSpec("encoders", 2, "Every trained or loaded encoder; derived rows carry its encoder_id.", (
    ("encoder_id", pa.string(), "content hash of kind, config and weights (prefixed by kind)"),
    ("kind", pa.string(), "gesture_vqvae, phase_pae, audio_units_mfcc, audio_units_vqwav2vec, text_minilm"),
    ("profile", pa.string(), "small, paper or loaded"),
    ("config_json", pa.string(), "the encoder's full configuration"),
    ("n_codes", pa.int32(), "codebook size (units per group for audio), null when not a quantiser"),
    ("model_id", pa.string(), "external model name for loaded models (text, vq-wav2vec)"),
    ("weights_sha256", pa.string(), "sha256 of the loaded weights file, for loaded models"),
    ("train_fingerprint", pa.string(), "hash of the (take_id, commit_id) pairs, split and speakers trained on"),
    ("train_speakers", pa.list_(pa.int32()), "speakers trained on"),
    ("train_split", pa.string(), "split trained on"),
    ("train_takes", pa.int32(), "takes trained on"),
    ("train_frames", pa.int64(), "frames (or audio samples) trained on"),
    ("metrics_json", pa.string(), "training metrics (final losses, usage, timing)"),
    ("checkpoint", pa.string(),
     ("checkpoint path, relative to the warehouse files (absolute: a user's vq-wav2vec file registered by an "
      "older gesturedb)")),
    ("pipeline_version", pa.string(), "pipeline version"),
    ("created_at", _ts, "when it was trained or registered"),
    ("train_snapshot", pa.int64(), "the lake snapshot it was trained on (v2); train --snapshot N retrains on it"),
), partition=None, layout="global")

GESTURE_CODES = TableSpec("gesture_codes", 1, "One VQ-VAE code per 8 frames of 60 fps motion.", (
    ("take_id", pa.string(), "take"),
    ("code_index", pa.int32(), "unit index j; covers frames 8j .. 8j+7"),
    ("start_frame", pa.int32(), "8 * code_index"),
    ("code", pa.int16(), "codebook index"),
    ("encoder_id", pa.string(), "gesture VQ-VAE"),
    ("take_commit_id", pa.string(), "takes.commit_id of the poses encoded"),
), layout="derived")

CODE_SIGNATURES = TableSpec("code_signatures", 2, "Per code: mean decoded pose of 30 copies; pose distance = L2.", (
    ("encoder_id", pa.string(), "gesture VQ-VAE"),
    ("code", pa.int16(), "codebook index"),
    ("signature", pa.list_(pa.float32()),
     ("pose (v2: as wide as the poses trained on; 135 for BEAT) in the encoder's signature_space: normalised features (default, as released) or "
      "de-normalised rotation-matrix features")),
), partition=None, layout="global")

PHASE = TableSpec("phase", 1, "DeepPhase periodic parameters per 60 fps frame, 8 channels.", (
    ("take_id", pa.string(), "take"),
    ("frame", pa.int32(), "frame index at 60 fps"),
    ("phase", pa.list_(pa.float32(), PHASE_CHANNELS), "phase in cycles"),
    ("frequency", pa.list_(pa.float32(), PHASE_CHANNELS), "Hz"),
    ("amplitude", pa.list_(pa.float32(), PHASE_CHANNELS), "amplitude"),
    ("offset", pa.list_(pa.float32(), PHASE_CHANNELS), "offset"),
    ("encoder_id", pa.string(), "phase PAE"),
    ("take_commit_id", pa.string(), "takes.commit_id of the poses encoded"),
), layout="derived")

AUDIO_UNITS = TableSpec("audio_units", 1, "Two quantised audio units per 10 ms step, on 4 s windows (398 steps).", (
    ("take_id", pa.string(), "take"),
    ("window", pa.int32(), "4 s window index (64,000 samples, last one zero-padded)"),
    ("step", pa.int16(), "step within the window, 0 .. 397"),
    ("g0", pa.int16(), "group 0 unit, 0 .. 319"),
    ("g1", pa.int16(), "group 1 unit, 0 .. 319"),
    ("encoder_id", pa.string(), "audio unit encoder"),
    ("take_commit_id", pa.string(), "takes.commit_id of the audio encoded"),
), layout="derived")

PHASE_STATS = TableSpec("phase_stats", 1, "Per take, encoder and channel: sums of phase's parameters over its frames.", (
    ("take_id", pa.string(), "take"),
    ("channel", pa.int16(), "phase channel, 0 .. 7"),
    ("frames", pa.int64(), "frames summed"),
    ("amplitude_sum", pa.float64(), "sum of amplitude[channel]"),
    ("frequency_sum", pa.float64(), "sum of frequency[channel], Hz"),
    ("offset_sum", pa.float64(), "sum of offset[channel]"),
    ("encoder_id", pa.string(), "phase PAE"),
    ("take_commit_id", pa.string(), "takes.commit_id of the poses encoded"),
), layout="derived", summary_of="phase")

AUDIO_UNIT_COUNTS = TableSpec("audio_unit_counts", 1, "Per take, encoder, group and unit: how many steps carry it.", (
    ("take_id", pa.string(), "take"),
    ("group", pa.int8(), "unit group, 0 (g0) or 1 (g1)"),
    ("unit", pa.int16(), "unit, 0 .. 319"),
    ("n", pa.int64(), "steps of the take with this unit"),
    ("encoder_id", pa.string(), "audio unit encoder"),
    ("take_commit_id", pa.string(), "takes.commit_id of the audio encoded"),
), layout="derived", summary_of="audio_units")

TEXT_CONTEXT = TableSpec("text_context", 1, "Per gesture unit: the words of units j-3 .. j+3 and their embedding.", (
    ("take_id", pa.string(), "take"),
    ("code_index", pa.int32(), "unit index j"),
    ("text", pa.string(), "words whose midpoint falls in units j-3 .. j+3, space-joined"),
    ("embedding", pa.list_(pa.float32(), TEXT_DIM), "sentence embedding"),
    ("encoder_id", pa.string(), "text encoder"),
    ("take_commit_id", pa.string(), "takes.commit_id of the words encoded"),
), layout="derived")

GENERATIONS = TableSpec("generations", 1, "Every search run: query, parameters, encoders, emitted codes and their sources.", (
    ("generation_id", pa.string(), "hash of query audio, words, parameters and encoders"),
    ("created_at", _ts, "when"),
    ("query_audio_path", pa.string(), "query WAV as given"),
    ("query_audio_sha256", pa.string(), "sha256 of the query audio"),
    ("query_textgrid_sha256", pa.string(), "sha256 of the query TextGrid, null without text"),
    ("query_duration_s", pa.float64(), "query audio length"),
    ("split", pa.string(), "database split searched"),
    ("mode", pa.string(), "full, audio_only, text_only, no_phase or random"),
    ("params_json", pa.string(), "search options (masks, substitutions, seed, weights)"),
    ("gesture_encoder_id", pa.string(), "VQ-VAE of codes, signatures and decoding"),
    ("phase_encoder_id", pa.string(), "phase PAE"),
    ("audio_encoder_id", pa.string(), "audio units"),
    ("text_encoder_id", pa.string(), "text encoder, null without text"),
    ("database_windows", pa.int32(), "usable database windows"),
    ("codes", pa.list_(pa.int16()), "emitted codes, after substitution"),
    ("source_take_ids", pa.list_(pa.string()), "database take of each emitted code"),
    ("source_code_index", pa.list_(pa.int32()), "code index in that take of each emitted code"),
    ("step_choice", pa.list_(pa.string()), "audio, text, first or random per step"),
    ("output_bvh", pa.string(), "BVH written, null when none"),
    ("n_frames", pa.int32(), "frames at 60 fps in the output"),
    ("search_seconds", pa.float64(), "search time"),
), layout="global")

EVALUATIONS = TableSpec("evaluations", 3, "Objective metrics per evaluation run, speaker, method and protocol (v2: the "
                        "protocol, its parameters and every encoder; v1 rows have no protocol; v3: the encoders' "
                        "profiles, method names that carry them, L1div in metres).", (
    ("evaluation_id", pa.string(), "evaluation run"),
    ("created_at", _ts, "when"),
    ("split", pa.string(), "split of the query takes"),
    ("speaker_id", pa.int32(), "speaker of the queries and the database (metrics never pool speakers)"),
    ("method", pa.string(), "ground_truth, qpgesture (v3: only with paper or loaded gesture, phase and audio "
                            + "encoders and vq-wav2vec units; else the profiles and units in brackets: "
                            + "qpgesture[small], qpgesture[mfcc], qpgesture[small,mfcc], ...), random, "
                            + "audio_only, text_only, no_phase"),
    ("n_sequences", pa.int32(), "query sequences scored"),
    ("gesture_encoder_id", pa.string(), "VQ-VAE"),
    ("jerk_mean", pa.float64(), "cm/s^3 (at the protocol's derivative_fps)"), ("jerk_std", pa.float64(), "over sequences"),
    ("acceleration_mean", pa.float64(), "cm/s^2"), ("acceleration_std", pa.float64(), "over sequences"),
    ("global_cca", pa.float64(), "CCA of all frames against ground truth"),
    ("cca_mean", pa.float64(), "per-sequence CCA"), ("cca_std", pa.float64(), "over sequences"),
    ("diversity", pa.float64(), "mean L2 between clips, raw position space"),
    ("beat_align", pa.float64(), "beat-align score by the row's protocol (Bailando's for repr, BEAT's for beat)"),
    ("hellinger", pa.float64(), "Hellinger distance of speed histograms to ground truth"),
    ("protocol", pa.string(), "genea, repr or beat (v2); null in v1 rows"),
    ("protocol_json", pa.string(), "every parameter of the protocol (fps, joints, bins, sigma, trimming, window, stride)"),
    ("search_mode", pa.string(), "search mode of the method (full, random, ...); null for ground truth"),
    ("phase_encoder_id", pa.string(), "phase PAE of the database"),
    ("audio_encoder_id", pa.string(), "audio units of the database"),
    ("audio_encoder_kind", pa.string(), "which units: audio_units_vqwav2vec or audio_units_mfcc"),
    ("text_encoder_id", pa.string(), "text encoder, null without one"),
    ("fgd_encoder_id", pa.string(), "FGD autoencoder, null without one"),
    ("run_json", pa.string(), "the run's parameters: database split, seed, max_seconds, segment_seconds"),
    ("n_frames", pa.int64(), "60 fps frames scored"),
    ("fgd", pa.float64(), "Frechet gesture distance in the autoencoder's feature space"),
    ("fgd_raw", pa.float64(), "Frechet distance of the autoencoder's normalised input windows"),
    ("diversity_feature", pa.float64(), "mean L2 between clips' kinetic features, normalised by ground truth"),
    ("l1div", pa.float64(), ("BEAT's L1 divergence from each sequence's mean pose: v3 metres over every joint "
                             "the positions hold (protocol_json l1div_joints); v2 rows cm over the 14 joints")),
    ("srgr", pa.float64(), "BEAT's semantic-relevant gesture recall"),
    ("encoder_profiles_json", pa.string(),
     ("v3: the profile each encoder ran at, {gesture, phase, audio, text, fgd}: small, paper, loaded, "
      "default (MFCC), custom (a paper row trained with other settings) or null")),
), partition=None, layout="global")

RUNS = TableSpec("runs", 1, "Every ingest, train and encode run that changed the lake; its snapshots name it.", (
    ("run_id", pa.string(), "Prefect flow run id; commit_extra_info.run_id of the run's snapshots"),
    ("flow", pa.string(), "ingest, train or encode"),
    ("started_at", _ts, "when the run started"),
    ("finished_at", _ts, "when it wrote this row"),
    ("parameters_json", pa.string(), "the run's parameters"),
    ("runner", pa.string(), "threads, dask-local:N or dask://HOST:PORT"),
    ("summary", pa.string(), "the run's summary line"),
    ("first_snapshot", pa.int64(), "its first snapshot"),
    ("last_snapshot", pa.int64(), "its last snapshot before this row's"),
    ("snapshots", pa.int64(), "how many snapshots it made before this row's"),
    ("pipeline_version", pa.string(), "gesturedb pipeline version"),
), partition=None, layout="global")

COMMIT_LOCK = TableSpec("commit_lock", 1, "One row that every commit replacing a shared object bumps, so that two such "
                        "commits at once conflict and one retries (a catalog without file locks, e.g. PostgreSQL).", (
    ("n", pa.int64(), "how many such commits there were"),
), partition=None, layout="global")

TABLES: dict[str, TableSpec] = {t.name: t for t in
                                (TAKES, SPLITS, SKELETONS, POSES, AUDIO, AUDIO_PCM, WORDS, ANNOTATIONS, JOINT_MAPS, INGEST_ERRORS,
                                 ENCODERS, GESTURE_CODES, CODE_SIGNATURES, PHASE, PHASE_STATS, AUDIO_UNITS,
                                 AUDIO_UNIT_COUNTS, TEXT_CONTEXT, GENERATIONS, EVALUATIONS, RUNS, COMMIT_LOCK)}
# what encoders write, a take's rows at a time (the registry's kinds name these tables)
DERIVED_TABLES = tuple(name for name, t in TABLES.items() if t.derived and not t.summary_of)
# the per-take summaries of derived tables, written by the warehouse with their source table
SUMMARY_TABLES = tuple(name for name, t in TABLES.items() if t.summary_of)


def table_spec(name: str) -> TableSpec:
    """The spec of a table by name."""
    try:
        return TABLES[name]
    except KeyError:
        raise KeyError(f"no table {name!r}; tables are {', '.join(TABLES)}") from None
