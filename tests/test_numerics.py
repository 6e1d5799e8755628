"""Portable floating point for trial processes (sbgrasp.core.numerics)."""

import os
import subprocess
import sys

from sbgrasp.core.numerics import (AVX512_TARGETS, PORTABLE_ENV, SWITCH, child_environment, numerics_mismatch,
                                   numerics_report, portable_enabled)


def test_child_environment_pins_what_the_user_left_unset():
    assert child_environment({}) == PORTABLE_ENV
    mine = {"ATEN_CPU_CAPABILITY": "avx512"}
    env = child_environment(mine)
    assert "ATEN_CPU_CAPABILITY" not in env and env["NPY_DISABLE_CPU_FEATURES"] == PORTABLE_ENV["NPY_DISABLE_CPU_FEATURES"]
    for off in ("0", "false", "off"):
        assert not portable_enabled({SWITCH: off}) and child_environment({SWITCH: off}) == {}
    assert portable_enabled({SWITCH: "1"}) and portable_enabled({})


def test_pinned_numpy_uses_no_avx512_dispatch():
    """In a process started with the pinning, NumPy's highest dispatch target is below AVX-512
    (on a machine without AVX-512 it is so anyway; on one with it, this fails without the pin)."""
    code = "from sbgrasp.core.numerics import numerics_report as r; print(r()['numpy_simd'])"
    env = {**os.environ, **PORTABLE_ENV}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() not in AVX512_TARGETS


def test_report_and_mismatch():
    rep = numerics_report()
    assert {"portable", "cpu", "machine", "numpy", "numpy_simd", "env"} <= set(rep)
    assert numerics_mismatch(rep, dict(rep)) is None
    assert numerics_mismatch(None, rep) is None and numerics_mismatch(rep, {}) is None
    other = {**rep, "numpy_simd": "X86_V4" if rep["numpy_simd"] != "X86_V4" else "X86_V3"}
    msg = numerics_mismatch(rep, other)
    assert msg and "numpy_simd" in msg and "attempts need not match" in msg
    # a key only one run has (torch: one detector uses it, the other not) is no mismatch
    bare = {k: v for k, v in rep.items() if k not in ("torch", "torch_simd")}  # torch may be loaded by other tests
    assert numerics_mismatch({**bare, "torch": "2.13.0"}, bare) is None


def test_a_pinned_or_switched_off_process_needs_no_portable_child():
    code = "from sbgrasp.core.numerics import needs_portable_child as n; print(n())"
    for extra in (PORTABLE_ENV, {SWITCH: "0"}):
        out = subprocess.run([sys.executable, "-c", code], env={**os.environ, **extra}, capture_output=True,
                             text=True, check=True)
        assert out.stdout.strip() == "False"
