"""BVH reader and writer: any per-joint channel layout in, BEAT-layout text out."""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.errors import BvhError
from pipeline.formats.atomic import atomic_output

_AXES = "XYZ"
# Frame rates a capture can plausibly have: a Frame Time outside them (1e-30, 0.0000001, 5 s) is a corrupt
# header, and would give a take of absurd length or a frame rate nothing downstream can resample.
MIN_FPS, MAX_FPS = 1.0, 1000.0
WRITE_CHUNK_FRAMES = 4096  # frames write_bvh formats at once, so a long take's text never sits in memory whole
# Channel names are matched case-insensitively but stored as written in the file.
_CHANNEL_KINDS = {f"{a}{kind}".lower(): (kind, a) for a in _AXES for kind in ("position", "rotation")}

_MOTION_RE = re.compile(rb"(?m)^[ \t]*MOTION[ \t]*\r?$")
_FRAMES_RE = re.compile(r"^Frames\s*:\s*(.*?)\s*$", re.IGNORECASE)
_FRAME_TIME_RE = re.compile(r"^Frame\s+Time\s*:\s*(.*?)\s*$", re.IGNORECASE)
_NUMBER_RE = re.compile(rb"[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?|[+-]?(nan|inf|infinity)", re.IGNORECASE)
_TAB_TO_SPACE = bytes.maketrans(b"\t", b" ")
_WHITESPACE = np.zeros(256, dtype=bool)
_WHITESPACE[[9, 10, 11, 12, 13, 32]] = True  # what np.fromstring's sep=" " skips


@dataclass
class Bvh:
    """A parsed BVH file: hierarchy in DFS order plus the motion matrix."""

    names: list[str]
    parents: np.ndarray
    offsets: np.ndarray
    channels: list[tuple[str, ...]]
    end_site_parents: np.ndarray
    end_site_offsets: np.ndarray
    frame_time: float
    header_frames: int
    motion: np.ndarray
    incomplete_tail: bool = False

    def __post_init__(self) -> None:
        self.names = list(self.names)
        self.channels = [tuple(c) for c in self.channels]
        self.parents = np.asarray(self.parents, dtype=np.int32).reshape(-1)
        self.offsets = np.asarray(self.offsets, dtype=np.float64).reshape(-1, 3)
        self.end_site_parents = np.asarray(self.end_site_parents, dtype=np.int32).reshape(-1)
        self.end_site_offsets = np.asarray(self.end_site_offsets, dtype=np.float64).reshape(-1, 3)
        self.motion = np.asarray(self.motion, dtype=np.float32)
        if self.motion.ndim != 2:
            raise ValueError(f"motion must be 2-D (frames, channels), got shape {self.motion.shape}")
        j = len(self.names)
        if not (len(self.parents) == len(self.offsets) == len(self.channels) == j):
            raise ValueError("names, parents, offsets and channels must all have one entry per joint")
        if len(self.end_site_parents) != len(self.end_site_offsets):
            raise ValueError("end_site_parents and end_site_offsets must have the same length")
        if self.motion.shape[1] != self.n_channels:
            raise ValueError(f"motion has {self.motion.shape[1]} columns but the channels sum to {self.n_channels}")

    @property
    def fps(self) -> int:
        """Frame rate rounded to the nearest integer (1/0.0083333 -> 120, never ceil)."""
        return int(round(1.0 / self.frame_time))

    @property
    def n_frames(self) -> int:
        """Number of complete motion frames."""
        return int(self.motion.shape[0])

    @property
    def n_joints(self) -> int:
        """Number of joints (End Sites excluded)."""
        return len(self.names)

    @property
    def n_channels(self) -> int:
        """Values per frame."""
        return sum(len(c) for c in self.channels)

    @property
    def channel_start(self) -> np.ndarray:
        """(J,) first motion column of each joint."""
        counts = np.array([len(c) for c in self.channels], dtype=np.int64)
        return np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64) if len(counts) else counts

    @property
    def channel_slices(self) -> list[slice]:
        """Per joint, the slice of motion columns it owns."""
        starts = self.channel_start
        return [slice(int(s), int(s) + len(c)) for s, c in zip(starts, self.channels)]

    def joint_index(self, name: str) -> int:
        """Index of the joint called `name` (ValueError if absent)."""
        try:
            return self.names.index(name)
        except ValueError:
            raise ValueError(f"no joint named {name!r} in this BVH") from None

    def _joint(self, j: int | str) -> int:
        return self.joint_index(j) if isinstance(j, str) else int(j)

    def rotation_order(self, j: int | str) -> str:
        """Axes of the joint's rotation channels in channel order, e.g. 'ZXY' ('' if none)."""
        return "".join(axis for kind, axis in _kinds(self.channels[self._joint(j)]) if kind == "rotation")

    def position_order(self, j: int | str) -> str:
        """Axes of the joint's position channels in channel order, e.g. 'XYZ' ('' if none)."""
        return "".join(axis for kind, axis in _kinds(self.channels[self._joint(j)]) if kind == "position")

    def rotation_columns(self, j: int | str) -> list[int]:
        """Motion columns of the joint's rotation channels, in channel order."""
        return _columns_of(self, self._joint(j), "rotation")

    def position_columns(self, j: int | str) -> list[int]:
        """Motion columns of the joint's position channels, in channel order."""
        return _columns_of(self, self._joint(j), "position")


def _kinds(channels: tuple[str, ...]) -> list[tuple[str, str]]:
    return [_CHANNEL_KINDS[c.lower()] for c in channels]


def _columns_of(bvh: Bvh, j: int, kind: str) -> list[int]:
    start = int(bvh.channel_start[j])
    return [start + i for i, (k, _) in enumerate(_kinds(bvh.channels[j])) if k == kind]


# ---------------------------------------------------------------- hierarchy


@dataclass
class _Header:
    names: list[str]
    parents: list[int]
    offsets: list[tuple[float, float, float]]
    channels: list[tuple[str, ...]]
    end_site_parents: list[int]
    end_site_offsets: list[tuple[float, float, float]]


class _Tokens:
    """Whitespace tokens of the hierarchy text, each with its 1-based line number."""

    def __init__(self, lines: list[str], source: str):
        self.source = source
        self.items: list[tuple[str, int]] = []
        for no, line in enumerate(lines, start=1):
            toks = line.split()
            self.items.extend((t, no) for t in toks)
        self.pos = 0
        self.last_line = max(len(lines), 1)

    def peek(self) -> tuple[str, int] | None:
        return self.items[self.pos] if self.pos < len(self.items) else None

    def take(self, what: str) -> tuple[str, int]:
        if self.pos >= len(self.items):
            raise BvhError(self.source, f"file truncated inside the hierarchy while expecting {what}",
                           line=self.last_line)
        item = self.items[self.pos]
        self.pos += 1
        return item

    def expect(self, word: str) -> int:
        tok, line = self.take(repr(word))
        if tok.lower() != word.lower():
            raise BvhError(self.source, f"expected {word!r}, found {tok!r}", line=line)
        return line

    def number(self, what: str) -> float:
        tok, line = self.take(what)
        try:
            value = float(tok)
        except ValueError:
            raise BvhError(self.source, f"{what}: {tok!r} is not a number", line=line) from None
        if not math.isfinite(value):
            raise BvhError(self.source, f"{what}: non-finite value {tok!r}", line=line)
        return value

    def name_on_line(self, line: int) -> str:
        """The remaining tokens of `line` up to an optional '{' (names may hold ':' or spaces)."""
        parts = []
        while (item := self.peek()) is not None and item[1] == line and item[0] != "{":
            parts.append(item[0])
            self.pos += 1
        return " ".join(parts)


# Open joints as (joint index, line of its ROOT/JOINT keyword), innermost last, for "not closed" errors.
_Stack = list[tuple[int, int]]


def _parse_hierarchy(lines: list[str], source: str, motion_found: bool) -> _Header:
    toks = _Tokens(lines, source)
    h = _Header([], [], [], [], [], [])
    if toks.peek() is None:
        raise BvhError(source, "empty file: no HIERARCHY", line=1)
    toks.expect("HIERARCHY")
    stack: _Stack = []
    while (item := toks.peek()) is not None:
        tok, line = item
        handler = _HIERARCHY_KEYWORDS.get(tok.lower())
        if handler is None:
            raise BvhError(source, f"unexpected token {tok!r} in the hierarchy", line=line)
        handler(toks, h, stack, tok, line)
    _check_hierarchy_closed(toks, h, stack, motion_found)
    return h


def _check_hierarchy_closed(toks: _Tokens, h: _Header, stack: _Stack, motion_found: bool) -> None:
    """At the end of the hierarchy text: every joint closed, and at least one ROOT."""
    if stack:
        j, opened = stack[-1]
        where = "before MOTION" if motion_found else "(file truncated inside the hierarchy)"
        raise BvhError(toks.source, f"joint {h.names[j]!r} opened at line {opened} is not closed {where}",
                       line=toks.last_line)
    if not h.names:
        raise BvhError(toks.source, "hierarchy has no ROOT joint", line=toks.last_line)


def _enclosing_joint(toks: _Tokens, stack: _Stack, what: str, line: int) -> int:
    """Index of the innermost open joint, for a keyword that must sit inside one."""
    if not stack:
        raise BvhError(toks.source, f"{what} outside a joint", line=line)
    return stack[-1][0]


def _open_joint(toks: _Tokens, h: _Header, stack: _Stack, tok: str, line: int) -> None:
    """ROOT name { or JOINT name {: a new joint whose OFFSET and CHANNELS follow."""
    low = tok.lower()
    if (low == "root") != (not stack):
        why = "ROOT must be top-level" if low == "root" else "JOINT outside any ROOT"
        raise BvhError(toks.source, f"unexpected {tok!r} ({why})", line=line)
    toks.pos += 1
    name = toks.name_on_line(line)
    if not name:
        raise BvhError(toks.source, f"{tok} without a name", line=line)
    toks.expect("{")
    h.names.append(name)
    h.parents.append(stack[-1][0] if stack else -1)
    h.offsets.append(None)  # type: ignore[arg-type]
    h.channels.append(())
    stack.append((len(h.names) - 1, line))


def _end_site(toks: _Tokens, h: _Header, stack: _Stack, tok: str, line: int) -> None:
    """End Site { OFFSET x y z }: an end point of the innermost joint."""
    toks.pos += 1
    parent = _enclosing_joint(toks, stack, "End Site", line)
    toks.expect("Site")
    toks.expect("{")
    toks.expect("OFFSET")
    off = tuple(toks.number("End Site OFFSET") for _ in range(3))
    toks.expect("}")
    h.end_site_parents.append(parent)
    h.end_site_offsets.append(off)  # type: ignore[arg-type]


def _offset(toks: _Tokens, h: _Header, stack: _Stack, tok: str, line: int) -> None:
    """OFFSET x y z of the innermost joint (once)."""
    toks.pos += 1
    j = _enclosing_joint(toks, stack, "OFFSET", line)
    if h.offsets[j] is not None:
        raise BvhError(toks.source, f"second OFFSET for joint {h.names[j]!r}", line=line)
    h.offsets[j] = tuple(toks.number(f"OFFSET of {h.names[j]!r}") for _ in range(3))  # type: ignore[assignment]


def _channels(toks: _Tokens, h: _Header, stack: _Stack, tok: str, line: int) -> None:
    """CHANNELS n name...: the innermost joint's channels, any count and order (once)."""
    toks.pos += 1
    j = _enclosing_joint(toks, stack, "CHANNELS", line)
    count_tok, count_line = toks.take("channel count")
    if not count_tok.isdigit():
        raise BvhError(toks.source, f"CHANNELS count {count_tok!r} is not a non-negative integer", line=count_line)
    chans = []
    for _ in range(int(count_tok)):
        c, cl = toks.take(f"channel names of {h.names[j]!r}")
        if c.lower() not in _CHANNEL_KINDS:
            raise BvhError(toks.source, f"unknown channel {c!r} for joint {h.names[j]!r} (CHANNELS says {count_tok})",
                           line=cl)
        chans.append(c)
    if h.channels[j]:
        raise BvhError(toks.source, f"second CHANNELS for joint {h.names[j]!r}", line=line)
    h.channels[j] = tuple(chans)


def _close_joint(toks: _Tokens, h: _Header, stack: _Stack, tok: str, line: int) -> None:
    """}: closes the innermost joint, which must have had its OFFSET."""
    toks.pos += 1
    if not stack:
        raise BvhError(toks.source, "unmatched '}'", line=line)
    j, _ = stack.pop()
    if h.offsets[j] is None:
        raise BvhError(toks.source, f"joint {h.names[j]!r} has no OFFSET", line=line)


# Hierarchy keywords (matched case-insensitively) and the parser of each; anything else is an error.
_HIERARCHY_KEYWORDS = {"root": _open_joint, "joint": _open_joint, "end": _end_site, "offset": _offset,
                       "channels": _channels, "}": _close_joint}


# ---------------------------------------------------------------- motion


def _decode(raw: bytes) -> str:
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        return raw.decode("latin-1")


def _next_line(data: bytes, pos: int) -> tuple[bytes, int]:
    """The line starting at pos (without its newline) and where the next line starts."""
    nl = data.find(b"\n", pos)
    if nl < 0:
        return data[pos:], len(data)
    return data[pos:nl], nl + 1


def _fast_parse(data: bytes, start: int, end: int, n_channels: int) -> np.ndarray | None:
    """Parse data[start:end] with pyarrow's multi-threaded CSV reader; None if the layout is not one it can take.

    Works on offsets into `data` so the common case copies the ~20 MB text zero times.
    """
    try:
        import pyarrow as pa
        import pyarrow.csv
    except ImportError:  # pyarrow is a project dependency, but the numpy path still works without it
        return None
    if data.find(b"\t", start, end) >= 0:
        data, start, end = data[start:end].translate(_TAB_TO_SPACE), 0, end - start
    first_end = data.find(b"\n", start, end)
    first = data[start:end if first_end < 0 else first_end]
    # A uniform trailing space (common in exporters) shows up as one extra, empty column.
    trailing = first.rstrip(b"\r").endswith(b" ")
    n_cols = n_channels + trailing
    names = [f"c{i}" for i in range(n_cols)]
    # float64 then cast: same rounding as the numpy path, and pyarrow parses doubles slightly faster.
    types = {n: pa.float64() for n in names[:n_channels]}
    if trailing:
        types[names[-1]] = pa.binary()
    try:
        table = _read_space_separated(memoryview(data)[start:end], names, types)
    except pa.ArrowException:  # any layout pyarrow rejects goes to the numpy path, which names the bad line
        return None
    # With empty lines refused, rows == LF lines unless a lone CR (a row break to pyarrow, not to us) exists.
    if data.find(b"\r", start, end) >= 0 and data.count(b"\r", start, end) != data.count(b"\r\n", start, end):
        return None
    if trailing:
        import pyarrow.compute as pc

        extra = table.column(n_cols - 1)
        if len(extra) and pc.max(pc.binary_length(extra)).as_py() != 0:
            return None
    return _float32_columns(table, n_channels)


def _read_space_separated(buffer: memoryview, names: list[str], types: dict):
    """pyarrow's CSV reader on single-space-separated text: no quoting, no nulls, empty lines kept."""
    import pyarrow as pa
    import pyarrow.csv as pacsv

    return pacsv.read_csv(
        pa.py_buffer(buffer),
        read_options=pacsv.ReadOptions(column_names=names, block_size=1 << 22),
        parse_options=pacsv.ParseOptions(delimiter=" ", quote_char=False, double_quote=False,
                                         escape_char=False, ignore_empty_lines=False),
        convert_options=pacsv.ConvertOptions(column_types=types, null_values=[], strings_can_be_null=False,
                                             quoted_strings_can_be_null=False),
    )


def _float32_columns(table, n_channels: int) -> np.ndarray:
    """The first n_channels columns of a float64 Arrow table as one (rows, n_channels) float32 array."""
    out = np.empty((table.num_rows, n_channels), dtype=np.float32)
    row = 0
    with np.errstate(over="ignore"):  # out-of-range values become inf and are reported by the caller
        for batch in table.to_batches():  # a handful of ~4 MB blocks
            stop = row + batch.num_rows
            for i in range(n_channels):  # loop over channels (columns), not frames; zero-copy views
                out[row:stop, i] = batch.column(i).to_numpy()
            row = stop
    return out


def _line_token_counts(body: bytes) -> tuple[np.ndarray, np.ndarray]:
    """Values per LF-delimited line and each line's start offset, computed with array ops."""
    u = np.frombuffer(body, dtype=np.uint8)
    ws = _WHITESPACE[u]
    newlines = np.flatnonzero(u == 10)
    starts = np.flatnonzero(ws[:-1] & ~ws[1:]) + 1
    if u.size and not ws[0]:
        starts = np.concatenate([[0], starts])
    n_lines = newlines.size + (0 if body.endswith(b"\n") else 1)
    counts = np.bincount(np.searchsorted(newlines, starts), minlength=n_lines)[:n_lines]
    line_starts = np.concatenate([[0], newlines + 1])[:n_lines]
    return counts, line_starts


def _fromstring(chunk: bytes) -> np.ndarray | None:
    try:
        return np.fromstring(chunk, dtype=np.float64, sep=" ")
    except ValueError:
        return None


def _first_unparsable_line(body: bytes, line_starts: np.ndarray, n_channels: int) -> int:
    """Bisect for the first line numpy cannot parse (error path only)."""
    bounds = np.concatenate([line_starts, [len(body)]])
    lo, hi = 0, len(line_starts)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        vals = _fromstring(body[bounds[lo]:bounds[mid]])
        if vals is None or vals.size != (mid - lo) * n_channels:
            hi = mid
        else:
            lo = mid
    return lo


def _slow_parse(body: bytes, n_channels: int, first_line: int, source: str) -> np.ndarray:
    counts, line_starts = _line_token_counts(body)
    bad = np.flatnonzero(counts != n_channels)
    if bad.size:
        k = int(bad[0])
        got = int(counts[k])
        what = "blank line inside the motion data" if got == 0 else f"line has {got} values, expected {n_channels}"
        raise BvhError(source, what, line=first_line + k)
    values = _fromstring(body)
    if values is None or values.size != counts.size * n_channels:
        k = _first_unparsable_line(body, line_starts, n_channels)
        end = line_starts[k + 1] if k + 1 < line_starts.size else len(body)
        tokens = body[line_starts[k]:end].split()
        for col, tok in enumerate(tokens):
            if not _NUMBER_RE.fullmatch(tok):
                raise BvhError(source, f"non-numeric value {_decode(tok)!r} in column {col + 1}", line=first_line + k)
        raise BvhError(source, "motion values cannot be parsed as numbers", line=first_line + k)
    values = values.reshape(counts.size, n_channels)
    _check_finite(values, first_line, source, "non-finite value")
    with np.errstate(over="ignore"):
        out = values.astype(np.float32)
    _check_finite(out, first_line, source, "value out of float32 range")
    return out


def _check_finite(motion: np.ndarray, first_line: int, source: str, what: str) -> None:
    finite = np.isfinite(motion)
    if not finite.all():
        row, col = np.argwhere(~finite)[0]
        raise BvhError(source, f"{what} in column {col + 1}", line=first_line + int(row))


def _content_end(data: bytes, start: int, limit: int) -> int:
    """Offset just past the last non-whitespace byte of data[start:limit] (start if none), without copying it."""
    window = 4096
    hi = limit
    while hi > start:
        lo = max(start, hi - window)
        n = len(data[lo:hi].rstrip())
        if n:
            return lo + n
        hi = lo
        window *= 4
    return start


def _line_end(data: bytes, pos: int, limit: int) -> int:
    """Offset just past the newline ending the line that contains pos (limit if there is none)."""
    nl = data.find(b"\n", pos, limit)
    return limit if nl < 0 else nl + 1


def _parse_motion(data: bytes, start: int, n_channels: int, first_line: int, source: str) -> tuple[np.ndarray, bool]:
    """Complete data lines of data[start:] as float32 (F, C); drops a trailing partial line."""
    content = _content_end(data, start, len(data))
    if content == start:
        raise BvhError(source, "MOTION section has no data lines (zero complete frames)", line=first_line)
    end = _line_end(data, content, len(data))  # keep the last line's own trailing spaces
    last_start = max(start, data.rfind(b"\n", start, content) + 1)
    n_last = len(data[last_start:end].split())

    def last_line() -> int:  # only counted on error paths: it is a pass over the whole text
        return first_line + data.count(b"\n", start, last_start)

    if n_last > n_channels:
        raise BvhError(source, f"line has {n_last} values, expected {n_channels}", line=last_line())
    incomplete = n_last < n_channels
    if incomplete:
        content = _content_end(data, start, last_start)
        if content == start:
            raise BvhError(source, f"zero complete frames: the only data line has {n_last} of {n_channels} values",
                           line=last_line())
        end = _line_end(data, content, last_start)
    motion = _fast_parse(data, start, end, n_channels)
    if motion is None:
        motion = _slow_parse(data[start:end], n_channels, first_line, source)
    # pyarrow reads nan/inf and values beyond float32 become inf; both are refused here.
    _check_finite(motion, first_line, source, "non-finite or out-of-range value")
    return motion, incomplete


# ---------------------------------------------------------------- public API


def parse_bvh(data: bytes | str, source: str = "<string>") -> Bvh:
    """Parse BVH text or bytes; `source` names the file in errors."""
    if isinstance(data, str):
        data = data.encode("utf-8")
    if data.startswith(b"\xef\xbb\xbf"):  # some Windows exporters prepend a UTF-8 BOM
        data = data[3:]
    m = _MOTION_RE.search(data)
    header_end = m.start() if m else len(data)
    lines = [ln.rstrip("\r") for ln in _decode(data[:header_end]).split("\n")]
    if m is None and lines and lines[-1] == "":
        lines.pop()
    h = _parse_hierarchy(lines, source, motion_found=m is not None)
    if m is None:
        raise BvhError(source, "no MOTION section after the hierarchy", line=max(len(lines), 1))
    motion_line = data.count(b"\n", 0, m.start()) + 1
    pos = m.end()
    pos = data.find(b"\n", pos) + 1 if data.find(b"\n", pos) >= 0 else len(data)
    header_frames, frame_time, pos, line_no = _parse_motion_header(data, pos, motion_line, source)
    n_channels = sum(len(c) for c in h.channels)
    if n_channels == 0:
        raise BvhError(source, "the hierarchy declares no channels", line=motion_line)
    motion, incomplete = _parse_motion(data, pos, n_channels, line_no + 1, source)
    return Bvh(
        names=h.names,
        parents=np.array(h.parents, dtype=np.int32),
        offsets=np.array(h.offsets, dtype=np.float64).reshape(-1, 3),
        channels=h.channels,
        end_site_parents=np.array(h.end_site_parents, dtype=np.int32),
        end_site_offsets=np.array(h.end_site_offsets, dtype=np.float64).reshape(-1, 3),
        frame_time=frame_time,
        header_frames=header_frames,
        motion=motion,
        incomplete_tail=incomplete,
    )


def _parse_motion_header(data: bytes, pos: int, line_no: int, source: str) -> tuple[int, float, int, int]:
    """The 'Frames:' and 'Frame Time:' lines after MOTION (blank lines skipped).

    `pos` is where the line after MOTION starts and `line_no` MOTION's line number; returns the frame
    count, the frame time, and the offset and line number of the Frame Time line's end.
    """
    header_frames: int | None = None
    while True:
        if pos >= len(data):
            missing = "'Frames:'" if header_frames is None else "'Frame Time:'"
            raise BvhError(source, f"file ends before the {missing} line of the MOTION section", line=line_no)
        raw, pos = _next_line(data, pos)
        line_no += 1
        text = _decode(raw).strip()
        if not text:
            continue
        if header_frames is not None:
            return header_frames, _frame_time(text, source, line_no), pos, line_no
        fm = _FRAMES_RE.match(text)
        if not fm:
            raise BvhError(source, f"expected 'Frames: N' after MOTION, found {text[:40]!r}", line=line_no)
        if not fm.group(1).isdigit():
            raise BvhError(source, f"'Frames:' value {fm.group(1)!r} is not a non-negative integer", line=line_no)
        header_frames = int(fm.group(1))


def _frame_time(text: str, source: str, line_no: int) -> float:
    """Seconds per frame from the 'Frame Time: T' line; refused unless it is a plausible capture rate."""
    tm = _FRAME_TIME_RE.match(text)
    if not tm:
        raise BvhError(source, f"expected 'Frame Time: T' after Frames, found {text[:40]!r}", line=line_no)
    try:
        frame_time = float(tm.group(1))
    except ValueError:
        raise BvhError(source, f"'Frame Time:' value {tm.group(1)!r} is not a number", line=line_no) from None
    if not (math.isfinite(frame_time) and frame_time > 0):
        raise BvhError(source, f"'Frame Time:' must be a positive number, got {tm.group(1)!r}", line=line_no)
    if not 1.0 / MAX_FPS <= frame_time <= 1.0 / MIN_FPS:
        raise BvhError(source, f"'Frame Time:' {tm.group(1)} s is {1.0 / frame_time:.6g} frames per second, outside "
                               f"the plausible {MIN_FPS:g}-{MAX_FPS:g} fps", line=line_no)
    return frame_time


def read_bvh(path: str | Path) -> Bvh:
    """Read and parse a BVH file."""
    try:
        data = Path(path).read_bytes()
    except OSError as e:
        raise BvhError(path, f"cannot read file: {e.strerror or e}") from e
    return parse_bvh(data, source=str(path))


def _children(bvh: Bvh) -> tuple[list[list[int]], list[list[int]]]:
    kids: list[list[int]] = [[] for _ in bvh.names]
    for j, p in enumerate(bvh.parents.tolist()):
        if p >= 0:
            if p >= j:
                raise ValueError(f"joint {bvh.names[j]!r} comes before its parent: names must be in DFS order")
            kids[p].append(j)
    ends: list[list[int]] = [[] for _ in bvh.names]
    for e, p in enumerate(bvh.end_site_parents.tolist()):
        ends[p].append(e)
    return kids, ends


def _format_header(bvh: Bvh) -> list[str]:
    kids, ends = _children(bvh)
    out = ["HIERARCHY"]
    order: list[int] = []

    def off(v: np.ndarray) -> str:
        return "OFFSET %.6f %.6f %.6f" % tuple(float(x) for x in v)

    def joint(j: int, depth: int) -> None:  # recursion over joints only; BVH depth is small
        order.append(j)
        tab = "\t" * depth
        out.append(f"{tab}{'ROOT' if bvh.parents[j] < 0 else 'JOINT'} {bvh.names[j]}")
        out.append(tab + "{")
        out.append(f"{tab}\t{off(bvh.offsets[j])}")
        out.append(f"{tab}\tCHANNELS {len(bvh.channels[j])}" + "".join(" " + c for c in bvh.channels[j]))
        for k in kids[j]:
            joint(k, depth + 1)
        for e in ends[j]:
            out.extend([f"{tab}\tEnd Site", f"{tab}\t{{", f"{tab}\t\t{off(bvh.end_site_offsets[e])}", f"{tab}\t}}"])
        out.append(tab + "}")

    for root in np.flatnonzero(bvh.parents < 0).tolist():
        joint(root, 0)
    if order != list(range(len(bvh.names))):
        raise ValueError("joints are not in DFS order of their hierarchy; the motion columns would not match")
    out += ["MOTION", f"Frames: {bvh.n_frames}", "Frame Time: %.6f" % bvh.frame_time]
    return out


def _motion_text(motion: np.ndarray) -> str:
    """Frames as BVH lines: %.6f numbers, single spaces, LF endings."""
    f, c = motion.shape
    # One %-format over the flattened values is ~2x faster than np.savetxt's per-row formatting.
    line = " ".join(["%.6f"] * c) + "\n"
    return (line * f) % tuple(motion.ravel().tolist())


def format_bvh(bvh: Bvh) -> str:
    """BVH text in BEAT layout: TAB indentation, %.6f numbers, single spaces, LF endings."""
    header = "\n".join(_format_header(bvh)) + "\n"
    f, c = bvh.motion.shape
    if f == 0 or c == 0:
        return header
    return header + _motion_text(bvh.motion)


def write_bvh(path: str | Path, bvh: Bvh) -> None:
    """Write `bvh` to `path` in BEAT layout (format_bvh's text), whole or not at all.

    The frames are formatted and written WRITE_CHUNK_FRAMES at a time into a temporary file beside `path`, which
    replaces `path` only once every frame is written (pipeline/formats/atomic.py): a failure leaves `path` as it was.
    """
    header = "\n".join(_format_header(bvh)) + "\n"  # a hierarchy that cannot be written fails before any byte
    f, c = bvh.motion.shape
    with atomic_output(path) as tmp, open(tmp, "wb") as fh:
        fh.write(header.encode("utf-8"))
        fh.writelines(_motion_text(bvh.motion[start:start + WRITE_CHUNK_FRAMES]).encode("utf-8")
                      for start in range(0, f if c else 0, WRITE_CHUNK_FRAMES))  # chunks of frames
