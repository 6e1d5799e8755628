"""The committed plots are palette PNGs: same picture, fewer bytes, the same bytes every time."""

import numpy as np


def _figure():
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(4, 3), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(111)
    ax.bar(np.arange(5), [90, 80, 70, 60, 50], yerr=5, capsize=3)
    ax.set_title("SR")
    return fig


def test_palette_png_is_smaller_deterministic_and_keeps_the_picture(tmp_path):
    from PIL import Image

    from sbgrasp.trials.figures import PALETTE_COLOURS, save_figure_png

    a, b = save_figure_png(_figure(), tmp_path / "a.png"), save_figure_png(_figure(), tmp_path / "sub" / "b.png")
    assert a.read_bytes() == b.read_bytes()
    full = tmp_path / "full.png"
    _figure().savefig(full, format="png")
    assert a.stat().st_size < full.stat().st_size
    with Image.open(a) as small, Image.open(full) as ref:
        assert small.mode == "P" and len(small.getcolors(256)) <= PALETTE_COLOURS
        assert small.size == ref.size
        x = np.asarray(small.convert("RGB"), dtype=float)
        y = np.asarray(ref.convert("RGB"), dtype=float)
        assert np.abs(x - y).mean() < 3.0   # the same picture, to a few grey levels
