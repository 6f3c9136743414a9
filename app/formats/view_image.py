"""The 3-D view as a report picture: the browser's render with a caption and a scale bar."""

from __future__ import annotations

import textwrap
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

CAPTION_FONT_FRACTION = 0.022
"""Caption text height as a fraction of the picture height (readable at any resolution)."""
FONT_FILES = (
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",  # Debian fonts-dejavu-core
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "DejaVuSans.ttf",
)
"""Fonts with σ, µ and × tried in order; Pillow's own font (without them) is the fallback."""
_ASCII = str.maketrans({"σ": "sigma ", "µ": "u", "×": "x", "°": " deg", "≤": "<="})


def _font(size: int) -> tuple[Any, bool]:
    """Return (a font of ``size`` px, whether it has the Greek and math signs)."""
    from PIL import ImageFont

    for name in FONT_FILES:
        try:
            return ImageFont.truetype(name, size), True
        except OSError:
            continue
    return ImageFont.load_default(size=size), False


def captioned_view(
    rgb: NDArray[np.uint8],
    caption: Sequence[str] = (),
    bar_px: float | None = None,
    bar_label: str = "",
) -> NDArray[np.uint8]:
    """Return the picture ``rgb`` with a scale bar drawn on it and ``caption`` below it.

    Args:
        rgb: Shape (H, W, 3) or (H, W, 4), the render.
        caption: Lines of the caption (wrapped to the width); none for no caption strip.
        bar_px: Length of the scale bar in px, None for no bar.
        bar_label: Text written above the bar.

    Returns:
        Shape (H + caption height, W, 3).
    """
    from PIL import Image, ImageDraw

    source = Image.fromarray(np.asarray(rgb, dtype=np.uint8))
    # The browser renders a transparent background: put it on white, as on screen.
    image = Image.new("RGB", source.size, (255, 255, 255))
    image.paste(source, mask=source.getchannel("A") if source.mode == "RGBA" else None)
    width, height = image.size
    size = max(12, int(CAPTION_FONT_FRACTION * height))
    font, unicode_ok = _font(size)
    if not unicode_ok:
        caption = [line.translate(_ASCII) for line in caption]
        bar_label = bar_label.translate(_ASCII)
    if bar_px is not None and bar_px > 0:
        draw = ImageDraw.Draw(image)
        x0, y0 = int(0.04 * width), int(0.94 * height)
        x1 = x0 + int(round(bar_px))
        thick = max(3, size // 4)
        right = max(x1, x0 + int(draw.textlength(bar_label, font=font)))
        draw.rectangle([x0 - 6, y0 - 2 * size - 8, right + 6, y0 + thick + 6], fill=(255, 255, 255))
        draw.rectangle([x0, y0, x1, y0 + thick], fill=(20, 20, 20))
        for x in (x0, x1):
            draw.rectangle([x, y0 - size // 2, x + thick // 2, y0 + thick], fill=(20, 20, 20))
        draw.text((x0, y0 - size - size // 2 - 4), bar_label, fill=(20, 20, 20), font=font)
    if not caption:
        return np.asarray(image)
    chars = max(40, int(width / (0.55 * size)))
    lines = [wrapped for line in caption for wrapped in textwrap.wrap(line, chars) or [""]]
    line_px = int(1.35 * size)
    strip = Image.new("RGB", (width, line_px * len(lines) + size), (255, 255, 255))
    draw = ImageDraw.Draw(strip)
    for i, line in enumerate(lines):
        draw.text((int(0.02 * width), size // 2 + i * line_px), line, fill=(30, 30, 30), font=font)
    out = Image.new("RGB", (width, height + strip.height), (255, 255, 255))
    out.paste(image, (0, 0))
    out.paste(strip, (0, height))
    return np.asarray(out)
