"""Compact PNG files of the results plots that are committed (tables, sweeps).

A bar chart or a line plot saved by matplotlib as RGBA is mostly antialiasing shades; reduced
to a 64-colour palette it looks the same and is about 3x smaller, which keeps the committed
results under their size budget. No metadata is written, so the same figure gives the same bytes.
"""

from __future__ import annotations

import io
from pathlib import Path

#: colours of the palette the PNG is reduced to
PALETTE_COLOURS = 64


def save_figure_png(fig, path: str | Path, dpi: float | None = None) -> Path:
    """Save the matplotlib figure ``fig`` to ``path`` as a palette PNG (``PALETTE_COLOURS``
    colours, optimised, no metadata); ``dpi``: matplotlib's (None: the figure's). Returns the path."""
    from PIL import Image

    buf = io.BytesIO()
    kwargs = {"format": "png", "metadata": {"Software": None}}
    if dpi is not None:
        kwargs["dpi"] = dpi
    fig.savefig(buf, **kwargs)
    buf.seek(0)
    with Image.open(buf) as im:
        small = im.convert("RGB").convert("P", palette=Image.Palette.ADAPTIVE, colors=PALETTE_COLOURS)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    small.save(path, format="PNG", optimize=True)
    return path
