"""Read and write Praat TextGrids (long and short text formats) as arrays."""
from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.errors import TextGridError
from pipeline.formats.praat_text import PraatTokens


@dataclass
class IntervalTier:
    """An IntervalTier as parallel arrays: starts, ends (seconds) and labels."""

    name: str
    starts: np.ndarray
    ends: np.ndarray
    labels: list[str]
    xmin: float | None = None
    xmax: float | None = None


@dataclass
class PointTier:
    """A TextTier (point tier): times (seconds) and marks."""

    name: str
    times: np.ndarray
    labels: list[str]
    xmin: float | None = None
    xmax: float | None = None


Tier = IntervalTier | PointTier


@dataclass
class TextGrid:
    """A TextGrid: time domain plus tiers keyed by name, in file order."""

    xmin: float
    xmax: float
    tiers: dict[str, Tier]
    source: str = field(default="<string>", compare=False)


_HEADER = re.compile(r'\s*File\s+type\s*=\s*"(?P<type>[^"]*)"')
_INTERVAL_RUN = re.compile(r"(?:nns)*")  # (xmin, xmax, text) records
_POINT_RUN = re.compile(r"(?:ns)*")  # (time, mark) records


def _check_domain(tok: PraatTokens, xmin: float, xmax: float, what: str, offset: int) -> None:
    """Fail when a time domain runs backwards."""
    if xmin > xmax:
        tok.fail(f"{what} has xmin {xmin:g} > xmax {xmax:g}", offset)


def _read_intervals(tok: PraatTokens, name: str, size: int, xmin: float, xmax: float) -> IntervalTier:
    """Slice `size` (xmin, xmax, text) triples off the stream in one go."""
    have = tok.run(_INTERVAL_RUN, 3)
    if have != size:
        tok.fail(f"tier {name!r} says {size} intervals but has {have}")
    lo, hi = tok.i, tok.i + 3 * size
    block = np.asarray(tok.values[lo:hi], dtype=object).reshape(size, 3)
    starts = block[:, 0].astype(np.float64)
    ends = block[:, 1].astype(np.float64)
    labels = [s.replace('""', '"') for s in block[:, 2]]
    backwards = np.flatnonzero(starts > ends)
    if backwards.size:
        k = int(backwards[0])
        tok.fail(
            f"tier {name!r} interval {k + 1} has xmin {starts[k]:g} > xmax {ends[k]:g}",
            tok.offsets[lo + 3 * k],
        )
    tok.i = hi
    return IntervalTier(name, starts, ends, labels, xmin, xmax)


def _read_points(tok: PraatTokens, name: str, size: int, xmin: float, xmax: float) -> PointTier:
    """Slice `size` (time, mark) pairs off the stream in one go."""
    have = tok.run(_POINT_RUN, 2)
    if have != size:
        tok.fail(f"tier {name!r} says {size} points but has {have}")
    lo, hi = tok.i, tok.i + 2 * size
    block = np.asarray(tok.values[lo:hi], dtype=object).reshape(size, 2)
    times = block[:, 0].astype(np.float64)
    labels = [s.replace('""', '"') for s in block[:, 1]]
    tok.i = hi
    return PointTier(name, times, labels, xmin, xmax)


def parse_textgrid(text: str, source: str = "<string>") -> TextGrid:
    """Parse Praat TextGrid text (long or short format); `source` names it in errors."""
    text = text.lstrip("\ufeff").replace("\r\n", "\n").replace("\r", "\n")
    # check the header before tokenising so that arbitrary text fails with a clear message
    header = _HEADER.match(text)
    if header is None or not header["type"].startswith("ooTextFile"):
        found = f" (File type {header['type']!r})" if header else ""
        message = f'not a Praat text TextGrid: no File type = "ooTextFile" header{found}'
        raise TextGridError(source, message, line=1)
    tok = PraatTokens(text, source)
    if not tok.kinds.startswith("ss"):
        tok.fail("no Object class line after the File type header")
    if tok.values[1] != "TextGrid":
        tok.fail(f"Object class is {tok.values[1]!r}, not 'TextGrid'", tok.offsets[1])
    tok.i = 2
    start = tok.offsets[tok.i] if tok.i < len(tok.offsets) else len(text)
    xmin, xmax = tok.number("TextGrid xmin"), tok.number("TextGrid xmax")
    _check_domain(tok, xmin, xmax, "TextGrid", start)
    tiers: dict[str, Tier] = {}
    if tok.take("f", "tiers? <exists>") == "exists":
        n_tiers = tok.count("tier count (size)")
        for t in range(n_tiers):
            if tok.i >= len(tok.kinds):
                tok.fail(f"TextGrid says {n_tiers} tiers but has {t}")
            at = tok.offsets[tok.i]
            cls = tok.string(f"class of tier {t + 1}")
            name = tok.string(f"name of tier {t + 1}")
            t_min = tok.number(f"xmin of tier {name!r}")
            t_max = tok.number(f"xmax of tier {name!r}")
            _check_domain(tok, t_min, t_max, f"tier {name!r}", at)
            if name in tiers:
                tok.fail(f"duplicate tier name {name!r}", at)
            if cls == "IntervalTier":
                size = tok.count(f"interval count of tier {name!r}")
                tiers[name] = _read_intervals(tok, name, size, t_min, t_max)
            elif cls == "TextTier":
                size = tok.count(f"point count of tier {name!r}")
                tiers[name] = _read_points(tok, name, size, t_min, t_max)
            else:
                expected = "expected IntervalTier or TextTier"
                tok.fail(f"tier {name!r} has unknown class {cls!r} ({expected})", at)
    if tok.i < len(tok.kinds):
        tok.fail(f"unexpected data after the last of {len(tiers)} tiers (wrong tier count?)")
    return TextGrid(xmin, xmax, tiers, source)


def _decode_bytes(raw: bytes) -> str:
    """Decode TextGrid bytes: BOM-marked UTF-8/UTF-16, else UTF-8, else Praat's Latin-1."""
    if raw.startswith(b"\xef\xbb\xbf"):
        return raw[3:].decode("utf-8")
    if raw.startswith((b"\xff\xfe", b"\xfe\xff")):
        return raw.decode("utf-16")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        pass
    # BOM-less UTF-16: ASCII text leaves every other byte zero
    if raw[1::2].count(0) > len(raw) // 4:
        return raw.decode("utf-16-le")
    if raw[0::2].count(0) > len(raw) // 4:
        return raw.decode("utf-16-be")
    # older Praat defaults to "try ISO Latin-1, then UTF-16" when writing text files
    return raw.decode("latin-1")


def read_textgrid(path: str | Path) -> TextGrid:
    """Read a TextGrid file (UTF-8, UTF-8 with BOM, UTF-16 with BOM)."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise TextGridError(path, "file not found") from None
    except OSError as exc:
        raise TextGridError(path, f"cannot be read: {exc.strerror or exc}") from None
    if not raw.strip():
        raise TextGridError(path, "file is empty")
    try:
        text = _decode_bytes(raw)
    except UnicodeDecodeError as exc:
        raise TextGridError(path, f"undecodable text: {exc.reason}") from None
    return parse_textgrid(text, source=str(path))


def word_intervals(tg: TextGrid, tier: str = "words") -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Starts, ends and stripped labels of the non-blank intervals of an interval tier."""
    if tier not in tg.tiers:
        present = ", ".join(repr(n) for n in tg.tiers) or "none"
        raise TextGridError(tg.source, f"no tier {tier!r}; tiers present: {present}")
    found = tg.tiers[tier]
    if not isinstance(found, IntervalTier):
        raise TextGridError(tg.source, f"tier {tier!r} is a TextTier (points), not intervals")
    words = [label.strip() for label in found.labels]
    keep = np.fromiter((bool(w) for w in words), dtype=bool, count=len(words))
    return found.starts[keep].copy(), found.ends[keep].copy(), [w for w in words if w]


def contiguous_tier(name: str, intervals: tuple[np.ndarray, np.ndarray, list[str]], xmax: float) -> IntervalTier:
    """An IntervalTier covering [0, xmax]: `intervals` (starts, ends, labels) with empty marks in the gaps."""
    starts, ends, labels = intervals
    # Snap to microseconds so boundaries written and re-read compare equal.
    s, e = np.round(starts, 6), np.round(ends, 6)
    edges = np.concatenate([[0.0], np.ravel(np.column_stack([s, e])), [xmax]])
    marks = [mark for pair in zip([""] * len(labels), labels) for mark in pair] + [""]
    keep = np.diff(edges) > 1e-9  # drop zero-length gaps between abutting intervals
    return IntervalTier(name, edges[:-1][keep], edges[1:][keep], [mark for mark, k in zip(marks, keep) if k])


def _num(x: float) -> str:
    """Shortest text that parses back to exactly `x` (integers without '.0', like Praat)."""
    x = float(x)
    return str(int(x)) if x.is_integer() and abs(x) < 1e15 else repr(x)


def _str(s: str) -> str:
    """Quote a label the Praat way."""
    return '"' + s.replace('"', '""') + '"'


def _tier_domain(tier: Tier, tg: TextGrid) -> tuple[float, float]:
    """A tier's own domain, falling back to the grid's."""
    lo = tg.xmin if tier.xmin is None else tier.xmin
    hi = tg.xmax if tier.xmax is None else tier.xmax
    return lo, hi


def format_textgrid(tg: TextGrid) -> str:
    """Render a TextGrid in Praat's long text format."""
    out = [
        'File type = "ooTextFile"',
        'Object class = "TextGrid"',
        "",
        f"xmin = {_num(tg.xmin)}",
        f"xmax = {_num(tg.xmax)}",
    ]
    if not tg.tiers:
        out.append("tiers? <absent>")
        return "\n".join(out) + "\n"
    out += ["tiers? <exists>", f"size = {len(tg.tiers)}", "item []:"]
    for t, (name, tier) in enumerate(tg.tiers.items(), start=1):
        lo, hi = _tier_domain(tier, tg)
        cls = "IntervalTier" if isinstance(tier, IntervalTier) else "TextTier"
        out += [
            f"    item [{t}]:",
            f'        class = "{cls}"',
            f"        name = {_str(name)}",
            f"        xmin = {_num(lo)}",
            f"        xmax = {_num(hi)}",
        ]
        if isinstance(tier, IntervalTier):
            out.append(f"        intervals: size = {len(tier.labels)}")
            for k, (a, b, s) in enumerate(zip(tier.starts, tier.ends, tier.labels), start=1):
                out += [
                    f"        intervals [{k}]:",
                    f"            xmin = {_num(a)}",
                    f"            xmax = {_num(b)}",
                    f"            text = {_str(s)}",
                ]
        else:
            out.append(f"        points: size = {len(tier.labels)}")
            for k, (a, s) in enumerate(zip(tier.times, tier.labels), start=1):
                out += [
                    f"        points [{k}]:",
                    f"            number = {_num(a)}",
                    f"            mark = {_str(s)}",
                ]
    return "\n".join(out) + "\n"


def write_textgrid(path: str | Path, tg: TextGrid) -> None:
    """Write a TextGrid as UTF-8 long-format text."""
    Path(path).write_text(format_textgrid(tg), encoding="utf-8")
