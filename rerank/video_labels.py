"""The text drawn into video frames: label bars (:func:`text_panel`), a camera's name on its view
(:func:`label_view`), the footer with the critic's score colour scale (:func:`legend`), an outcome's
word and colour (:func:`outcome`), and the font sizes for a frame's width."""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache

import numpy as np

from rl.envs.render import score_colors

_GREEN, _RED, FG, _BG = (120, 220, 120), (240, 110, 100), (235, 235, 235), (24, 24, 28)


@lru_cache(maxsize=8)
def _font(size: int):
    from PIL import ImageFont

    return ImageFont.load_default(size=size)


def font_size(width: int) -> int:
    """The label bars' font size for frames ``width`` pixels wide."""
    return int(np.clip(width // 17, 9, 18))


def text_panel(width: int, lines: Sequence[tuple[str, tuple[int, int, int]]], size: int) -> np.ndarray:
    """A dark panel ``[h, width, 3]`` with one text line per ``(text, colour)``."""
    from PIL import Image, ImageDraw

    pad, step = max(2, size // 4), size + max(2, size // 4)
    img = Image.new("RGB", (width, pad * 2 + step * len(lines)), _BG)
    draw = ImageDraw.Draw(img)
    for i, (text, color) in enumerate(lines):
        draw.text((pad + 1, pad + i * step), text, fill=color, font=_font(size))
    return np.asarray(img)


def legend(width: int, size: int, text: str, scale: bool = True) -> np.ndarray:
    """The footer: ``text`` and the score colour scale (low -> high; thick = chosen), or without
    ``scale`` (no candidates drawn) what the white path is."""
    from PIL import Image, ImageDraw

    if not scale:
        return text_panel(width, [(text, FG), ("white path: the chunk being executed", FG)], size)
    panel = text_panel(width, [(text, FG), ("", FG)], size)
    img = Image.fromarray(panel)
    draw = ImageDraw.Draw(img)
    pad = max(2, size // 4)
    y = pad + size + max(2, size // 4)
    label = "critic score: low"
    draw.text((pad + 1, y), label, fill=FG, font=_font(size))
    x0 = pad + 4 + int(draw.textlength(label, font=_font(size)))
    tail = "high, thick = chosen"
    room = width - x0 - int(draw.textlength(tail, font=_font(size))) - 2 * pad
    bar = int(np.clip(room, 0, max(24, width // 4)))
    if bar < 12:  # a narrow frame: the words alone
        ImageDraw.Draw(img).text((x0, y), "-> " + tail, fill=FG, font=_font(size))
        return np.asarray(img)
    colors = (score_colors(np.linspace(0, 1, bar))[:, :3] * 255).astype(np.uint8)
    arr = np.asarray(img).copy()
    arr[y + 2 : y + size, x0 : x0 + bar] = colors[None]
    img = Image.fromarray(arr)
    ImageDraw.Draw(img).text((x0 + bar + 4, y), tail, fill=FG, font=_font(size))
    return np.asarray(img)


def label_view(frame: np.ndarray, text: str, size: int) -> np.ndarray:
    """``frame`` with ``text`` (a camera's name) in its top-left corner, light on a dark box, so a
    view says which camera it is; the frame itself is not changed."""
    from PIL import Image, ImageDraw

    img = Image.fromarray(frame)
    draw = ImageDraw.Draw(img, "RGBA")
    pad = max(1, size // 4)
    left, top, right, bottom = draw.textbbox((pad + 2, pad + 1), text, font=_font(size))
    draw.rectangle((0, 0, right + pad + 1, bottom + pad), fill=(*_BG, 190))  # translucent: the scene stays visible
    draw.text((pad + 2, pad + 1), text, fill=FG, font=_font(size))
    return np.asarray(img)


def view_font_size(width: int) -> int:
    """The camera label's font: a little smaller than the label bars', it sits on the picture."""
    return max(8, round(0.85 * font_size(width)))


def outcome(rec: dict) -> tuple[str, tuple[int, int, int]]:
    """A recording's outcome as its word and colour."""
    return ("success", _GREEN) if rec["success"] else ("failure", _RED)
