"""The first observation of a fresh cell is rendered exactly like every later one (the EGL
plugin's first images of a client differ in colour: the cell renders them away at start-up)."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

SCRIPT = textwrap.dedent("""
    import numpy as np
    from sbgrasp.sim.grasp_cell import GraspCell

    cell = GraspCell()
    if cell.cell.camera.renderer != "egl":
        print("SKIP no EGL")
        raise SystemExit(0)
    frames = []
    for _ in range(2):  # the same scene twice: a fresh client's first image, then a later one
        for name, seed in (("mug", 7), ("banana", 8)):
            cell.reset_isolated(name, 0, seed)
            frames.append(cell.cell.camera.render_clean()[:3])
    cell.close()
    first, later = frames[:2], frames[2:]
    for (d0, c0, s0), (d1, c1, s1) in zip(first, later):
        assert np.array_equal(d0, d1), "depth differs"
        assert np.array_equal(c0, c1), "colour differs"
        assert np.array_equal(s0, s1), "segmentation differs"
    print("OK")
""")


def test_first_observation_is_rendered_like_later_ones():
    proc = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = proc.stdout.strip().splitlines()
    if out and out[-1] == "SKIP no EGL":
        pytest.skip("the EGL plugin does not load here: only TinyRenderer, which has no warm-up effect")
    assert out and out[-1] == "OK", proc.stdout[-2000:]
