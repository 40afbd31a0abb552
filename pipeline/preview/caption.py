"""Captions on preview frames: a band at the top of each panel with what is drawn and the time of the frame.

The band holds one line: the clip's label (take or generation id, speaker, method) on the left and the time of
the frame (mm:ss.s) on the right. Text is rendered by Pillow (its built-in FreeType font, so nothing is read
from the system) once per preview, not once per frame: the label is one fixed image, and the time is put
together from ten pre-rendered digit images by fancy indexing, for every frame of a chunk at once.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from pipeline.preview.stick_figure import BACKGROUND, Colour

TEXT_COLOUR: Colour = (40, 40, 40)
SEPARATOR = " · "
ELLIPSIS = "…"


@dataclass(frozen=True)
class Caption:
    """What one panel's caption says besides the time: an id (take, generation or file), speaker and method."""

    title: str
    speaker: str | None = None  # e.g. "speaker 2 (scott)"
    method: str | None = None  # e.g. "ground truth", "generated: full", "BVH file"

    @property
    def label(self) -> str:
        """The caption's fixed text: its parts joined by ' · '."""
        return SEPARATOR.join(p for p in (self.title, self.speaker, self.method) if p)


def font_px(size: int) -> int:
    """Caption font size for a panel `size` pixels tall (480 -> 13 px; at least 7)."""
    return max(7, round(int(size) / 36))


@lru_cache(maxsize=8)
def _font(px: int):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=px)  # Pillow's own FreeType font (Aileron), no system fonts
    except (TypeError, ValueError, OSError):  # a Pillow without FreeType: its fixed bitmap font
        return ImageFont.load_default()


def _line_height(font) -> int:
    return int(font.getbbox("Hgy0:")[3]) + 1


def band_height(size: int) -> int:
    """Rows at the top of a panel `size` pixels tall that the caption takes (the figure is drawn below)."""
    px = font_px(size)
    return _line_height(_font(px)) + 2 * _pad(px)


def _pad(px: int) -> int:
    return max(1, px // 4)


def text_alpha(text: str, px: int, width: int | None = None) -> np.ndarray:
    """(line height, width) float32 coverage in [0, 1] of `text` drawn from the left edge (width: its own)."""
    from PIL import Image, ImageDraw

    font = _font(px)
    w = int(np.ceil(font.getlength(text))) + 1 if width is None else int(width)
    img = Image.new("L", (max(w, 1), _line_height(font)), 0)
    ImageDraw.Draw(img).text((0, 0), text, fill=255, font=font)
    return np.asarray(img, dtype=np.float32) / 255.0


def fit_text(text: str, px: int, width: float) -> str:
    """`text`, or its start and an ellipsis, so that it is at most `width` pixels long."""
    font = _font(px)
    if font.getlength(text) <= width:
        return text
    lo, hi = 0, len(text)  # the longest prefix that fits with the ellipsis
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if font.getlength(text[:mid] + ELLIPSIS) <= width:
            lo = mid
        else:
            hi = mid - 1
    return text[:lo] + ELLIPSIS if lo else ""


@dataclass(frozen=True)
class TimeGlyphs:
    """The time text of any frame, from digit images: 'mm:ss.s' (more minute digits when the clip is longer)."""

    digits: np.ndarray  # (10, h, cell) coverage of 0..9, each left-aligned in its cell
    fixed: np.ndarray  # (h, width) coverage of the separators ':' and '.' at their places
    slots: tuple[int, ...]  # left column of each digit, in text order
    minute_digits: int

    @classmethod
    def make(cls, px: int, max_seconds: float) -> TimeGlyphs:
        font = _font(px)
        minute_digits = max(2, len(str(int(max(max_seconds, 0.0) // 60))))
        cell = int(np.ceil(max(font.getlength(d) for d in "0123456789")))
        digits = np.stack([text_alpha(d, px, cell) for d in "0123456789"])
        pattern = "d" * minute_digits + ":dd.d"
        slots, x, pieces = [], 0, []
        for ch in pattern:  # a handful of characters
            if ch == "d":
                slots.append(x)
                x += cell
            else:
                pieces.append((x, ch))
                x += int(np.ceil(font.getlength(ch)))
        fixed = np.zeros((digits.shape[1], x), np.float32)
        for at, ch in pieces:
            glyph = text_alpha(ch, px)
            w = min(glyph.shape[1], x - at)
            fixed[:, at:at + w] = np.maximum(fixed[:, at:at + w], glyph[:, :w])
        return cls(digits, fixed, tuple(slots), minute_digits)

    @property
    def width(self) -> int:
        return int(self.fixed.shape[1])

    def alpha(self, seconds: np.ndarray) -> np.ndarray:
        """(n, h, width) coverage of the time text of each of `seconds` (rounded down to a tenth)."""
        tenths = np.floor(np.asarray(seconds, np.float64) * 10 + 1e-6).astype(np.int64)
        minutes, rest = np.divmod(tenths, 600)
        values = [minutes // 10 ** k % 10 for k in range(self.minute_digits - 1, -1, -1)]
        values += [rest // 100, rest // 10 % 10, rest % 10]  # seconds' two digits, then the tenth
        out = np.broadcast_to(self.fixed, (len(tenths), *self.fixed.shape)).copy()
        cell = self.digits.shape[2]
        for x, value in zip(self.slots, values):  # one slot per digit, every frame at once
            out[:, :, x:x + cell] = np.maximum(out[:, :, x:x + cell], self.digits[value])
        return out


def _blend(alpha: np.ndarray, colour: Colour, background: Colour = BACKGROUND) -> np.ndarray:
    """uint8 RGB of text coverage `alpha` (..., h, w) in `colour` over the background."""
    a = alpha[..., None]
    bg, fg = np.asarray(background, np.float32), np.asarray(colour, np.float32)
    return np.rint(bg + (fg - bg) * a).astype(np.uint8)


@dataclass(frozen=True)
class PanelCaption:
    """One panel's caption, laid out: where it goes, its fixed label image and the time's glyphs."""

    col0: int
    width: int
    top: int  # first row of the text line
    label: np.ndarray  # (h, w) uint8 RGB of the label, drawn from col0 + pad
    pad: int
    time: TimeGlyphs
    colour: Colour

    @classmethod
    def make(cls, caption: Caption, col0: int, width: int, size: int, max_seconds: float,
             colour: Colour = TEXT_COLOUR) -> PanelCaption:
        px = font_px(size)
        pad = _pad(px)
        time = TimeGlyphs.make(px, max_seconds)
        room = width - 2 * pad - time.width - 2 * px  # a gap of two em before the time
        label = text_alpha(fit_text(caption.label, px, max(room, 0)), px)
        return cls(int(col0), int(width), pad, _blend(label, colour), pad, time, colour)

    def draw(self, frames: np.ndarray, seconds: np.ndarray) -> None:
        """Write the caption of each frame (its time in `seconds`) into frames (n, H, W, 3) in place."""
        h = self.label.shape[0]
        rows = slice(self.top, self.top + h)
        lw = min(self.label.shape[1], self.width - 2 * self.pad)
        c = self.col0 + self.pad
        frames[:, rows, c:c + lw] = self.label[:, :lw]  # the same image in every frame
        tw = self.time.width
        c = self.col0 + self.width - self.pad - tw
        if c >= self.col0:
            frames[:, rows, c:c + tw] = _blend(self.time.alpha(seconds), self.colour)


def draw_captions(frames: np.ndarray, panels: tuple[PanelCaption, ...], seconds: np.ndarray) -> np.ndarray:
    """Frames (n, H, W, 3) uint8 with every panel's caption for frame times `seconds` (n,) written in."""
    for panel in panels:  # one or two panels
        panel.draw(frames, seconds)
    return frames
