"""`gesturedb stats codes|code|usage`: code histograms, codebook usage and the mean pose of a code."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from gesturedb.cli.common import add_warehouse_option, at_least, existing_warehouse, output_file, print_result

DESCRIPTION = ("`stats codes --speaker 2 --top 15` prints a speaker's most frequent gesture codes (--plot draws the "
               "bar chart); `stats code 34 --plot pose.png` draws the mean pose of one code as a 3D stick figure; "
               "`stats usage` prints codebook usage, perplexity and dead codes per encoder.")


def add_parser(subparsers, command: str | None = None) -> None:
    p = subparsers.add_parser("stats", help="code statistics: histograms, usage, mean pose of a code",
                              description=DESCRIPTION)
    stats = p.add_subparsers(dest="stats_command", required=True, metavar="WHAT")
    q = stats.add_parser("codes", help="a speaker's most frequent codes")
    add_warehouse_option(q)
    q.add_argument("--speaker", type=int, required=True, help="speaker id whose codes are counted")
    q.add_argument("--top", type=int, default=15, help="how many of the most frequent codes (default 15)")
    q.add_argument("--encoder", help="gesture encoder_id (default: newest)")
    q.add_argument("--plot", type=Path, help="write the bar chart to this PNG")
    q.set_defaults(run=run_codes, command_name="stats codes")
    q = stats.add_parser("code", help="the mean pose of one code")
    q.add_argument("code", type=int, help="the codebook index")
    add_warehouse_option(q)
    q.add_argument("--speaker", type=int, help="skeleton to draw on (default: the speaker using the code most)")
    q.add_argument("--encoder", help="gesture encoder_id (default: newest)")
    q.add_argument("--plot", type=Path, help="write the 3D stick figure to this PNG")
    q.set_defaults(run=run_code, command_name="stats code")
    q = stats.add_parser("usage", help="codebook and audio-unit usage per encoder")
    add_warehouse_option(q)
    q.set_defaults(run=run_usage, command_name="stats usage")


def run_usage(args: argparse.Namespace) -> int:
    """`stats usage`: codebook usage, perplexity and dead codes; audio-unit usage."""
    from warehouse.catalog import query

    wh = existing_warehouse(args.warehouse)
    print_result(query(wh, "SELECT * FROM codebook_usage ORDER BY encoder_id"), "table", 50)
    print_result(query(wh, "SELECT * FROM audio_unit_usage"), "table", 50)
    return 0


def run_codes(args: argparse.Namespace) -> int:
    """`stats codes`: a speaker's most frequent gesture codes, optionally as a bar chart."""
    from warehouse.catalog import query
    from warehouse.models import find_encoder

    at_least("--top", args.top, 1)
    output_file("--plot", args.plot)
    wh = existing_warehouse(args.warehouse)
    encoder = find_encoder(wh, "gesture", args.encoder)
    table = query(wh, f"SELECT code, n, round(frac * 100, 2) AS percent, rank FROM top_codes_of("
                      f"'{encoder.encoder_id}', {int(args.speaker)}, {int(args.top)})")
    if table.num_rows == 0:
        raise ValueError(f"no gesture codes for speaker {args.speaker} from encoder {encoder.encoder_id}: "
                         "run `gesturedb encode` first")
    print(f"speaker {args.speaker}, encoder {encoder.encoder_id}: top {args.top} of {encoder.n_codes} codes")
    print_result(table, "table", args.top)
    if args.plot:
        from gesturedb.plots import code_bar_chart

        code_bar_chart(table.column("code").to_pylist(), [p / 100 for p in table.column("percent").to_pylist()],
                       f"speaker {args.speaker}: {args.top} most frequent codes ({encoder.encoder_id})", args.plot)
        print(f"wrote {args.plot}", file=sys.stderr)
    return 0


def _busiest_speaker(wh, encoder_id: str, code: int) -> int:
    """The speaker using a code most, else the lowest speaker id."""
    from warehouse.catalog import query

    top = query(wh, f"SELECT speaker_id FROM code_histogram WHERE encoder_id = '{encoder_id}' "
                    f"AND code = {int(code)} ORDER BY n DESC LIMIT 1")
    if top.num_rows:
        return top.column(0)[0].as_py()
    return query(wh, "SELECT min(speaker_id) FROM takes").column(0)[0].as_py()


def run_code(args: argparse.Namespace) -> int:
    """`stats code N`: which speakers use a code, optionally its mean pose as a 3D stick figure."""
    from warehouse.catalog import query
    from warehouse.models import find_encoder

    at_least("code", args.code, 0)
    output_file("--plot", args.plot)
    wh = existing_warehouse(args.warehouse)
    encoder = find_encoder(wh, "gesture", args.encoder)
    if encoder.n_codes is not None and args.code >= encoder.n_codes:
        raise ValueError(f"code {args.code} is out of range: encoder {encoder.encoder_id} has codes "
                         f"0 to {encoder.n_codes - 1}")
    speaker = args.speaker if args.speaker is not None else _busiest_speaker(wh, encoder.encoder_id, args.code)
    usage = query(wh, f"SELECT speaker_id, n, round(frac * 100, 2) AS percent, rank FROM code_histogram "
                      f"WHERE encoder_id = '{encoder.encoder_id}' AND code = {int(args.code)} ORDER BY speaker_id")
    print(f"code {args.code} of encoder {encoder.encoder_id}")
    print_result(usage, "table", 50)
    if args.plot:
        from gesturedb.plots import stick_figure

        points, parents, highlight = code_pose_positions(wh, encoder.encoder_id, args.code, speaker)
        stick_figure(points, parents, highlight, f"code {args.code} mean pose (speaker {speaker})", args.plot)
        print(f"wrote {args.plot}", file=sys.stderr)
    return 0


def code_pose_positions(wh, encoder_id: str, code: int, speaker_id: int):
    """World joint positions (J+E, 3), stick parents and upper-body indices of one code's signature pose."""
    import numpy as np

    from pipeline.encoders.gesture_vqvae import signatures_as_features
    from pipeline.motion.kinematics import end_site_positions, forward_kinematics
    from pipeline.motion.upper_body import rotmat_to_motion
    from warehouse.catalog import query
    from warehouse.features import speaker_skeleton
    from warehouse.models import load_encoder

    sig = query(wh, f"SELECT signature FROM code_signatures WHERE encoder_id = '{encoder_id}' AND code = {int(code)}")
    if sig.num_rows == 0:
        raise ValueError(f"encoder {encoder_id} has no code {code}")
    # signatures live in the encoder's signature space (normalised by default, as released): draw features
    model = load_encoder(wh, "gesture", encoder_id).model
    signature = signatures_as_features(model, np.asarray(sig.column(0)[0].as_py(), np.float32)[None])
    skel = speaker_skeleton(wh, speaker_id)
    motion = rotmat_to_motion(signature, skel.names, skel.channels, skel.reference_row, joint_map=skel.joint_map)
    pos, rot = forward_kinematics(skel.parents, skel.offsets, skel.channels, motion, return_rotations=True)
    ends = end_site_positions(skel.end_site_parents, skel.end_site_offsets, pos, rot)
    points = np.concatenate([pos[0], ends[0]])
    parents = np.concatenate([skel.parents, skel.end_site_parents]).astype(int)
    highlight = {skel.names.index(j) for j in skel.joint_map.source_joints}
    return points, parents, highlight
