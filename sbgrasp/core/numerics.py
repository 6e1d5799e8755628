"""Portable floating point: the same scene and the same attempts on every x86-64 machine.

NumPy and torch pick their SIMD kernels at run time from the CPU's instruction sets. The
AVX-512 kernels of some NumPy ufuncs round differently in the last bit from the AVX2 ones, and
the simulated piles are chaotic: one ulp in an initial pose can send an object that falls
during settling to another place. Measured: scene 10 of ``clutter_30`` (seed 3244901856)
settled differently on an AVX-512 machine than on the AVX2 machines its reference runs came
from, until NumPy's AVX-512 dispatch was switched off; with it off, the runs agree attempt
for attempt.

So the processes sbgrasp starts to run trials (``LocalPool`` workers, Ray actors) get
:data:`PORTABLE_ENV` in their environment: NumPy limited to AVX2 (``X86_V3``; the feature
names of NumPy >= 2.4 and of older releases, which ignore the names they do not know), torch's
ATen kernels and oneDNN to AVX2, MKL in its AVX2 reproducibility mode. A variable the user has
set already is left alone. ``SBGRASP_PORTABLE_NUMERICS=0`` turns the pinning off (full speed on
AVX-512 machines, results then depend on the CPU). :func:`numerics_report` says what is in effect
in this process; runs record it in ``config.json`` (``numerics``).

These variables act when NumPy / torch are first imported, so they are passed to child
processes, never set in a process that may have imported NumPy already.
"""

from __future__ import annotations

import os
import platform
import sys

#: NumPy's AVX-512 dispatch targets, by the names of NumPy >= 2.4 (``X86_V4`` and above) and
#: of older releases; names a release does not know are ignored by it.
_NUMPY_AVX512 = ("X86_V4 AVX512_ICL AVX512_SPR AVX512F AVX512CD AVX512_KNL AVX512_KNM AVX512_SKX "
                 "AVX512_CLX AVX512_CNL")

#: environment of a process that runs trials, for portable results (see the module docstring)
PORTABLE_ENV = {
    "NPY_DISABLE_CPU_FEATURES": _NUMPY_AVX512,
    "ATEN_CPU_CAPABILITY": "avx2",
    "ONEDNN_MAX_CPU_ISA": "AVX2",
    "MKL_CBWR": "AVX2",
}

SWITCH = "SBGRASP_PORTABLE_NUMERICS"


def portable_enabled(environ=None) -> bool:
    """Whether trial processes get :data:`PORTABLE_ENV` (``SBGRASP_PORTABLE_NUMERICS`` is not 0)."""
    environ = os.environ if environ is None else environ
    return environ.get(SWITCH, "1").strip().lower() not in ("0", "false", "no", "off")


def child_environment(environ=None) -> dict:
    """The variables to add to a trial process's environment: :data:`PORTABLE_ENV` less those the
    user has set (``{}`` when the pinning is off)."""
    environ = os.environ if environ is None else environ
    if not portable_enabled(environ):
        return {}
    return {k: v for k, v in PORTABLE_ENV.items() if k not in environ}


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _numpy_dispatch() -> str | None:
    """The highest of NumPy's dispatch targets enabled in this process (None if unknown)."""
    try:
        from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__
    except ImportError:
        try:
            from numpy.core._multiarray_umath import __cpu_dispatch__, __cpu_features__
        except ImportError:
            return None
    enabled = [name for name in __cpu_dispatch__ if __cpu_features__.get(name)]
    return enabled[-1] if enabled else "baseline"


def numerics_report() -> dict:
    """What decides this process's floating point: CPU, library versions, the SIMD levels NumPy
    and (if imported) torch use, and the pinning variables as set. JSON-ready."""
    import numpy

    report = {
        "portable": portable_enabled(),
        "cpu": _cpu_model(),
        "machine": platform.machine(),
        "numpy": numpy.__version__,
        "numpy_simd": _numpy_dispatch(),
        "env": {k: os.environ.get(k) for k in PORTABLE_ENV},
    }
    torch = sys.modules.get("torch")  # never imported here: only a detector that uses torch has
    if torch is not None:
        report["torch"] = torch.__version__
        try:
            report["torch_simd"] = torch.backends.cpu.get_cpu_capability()
        except Exception:  # noqa: BLE001  (older torch)
            report["torch_simd"] = None
    pybullet = sys.modules.get("pybullet")
    if pybullet is not None:
        report["pybullet_api"] = int(pybullet.getAPIVersion())
    return report


#: the entries of a :func:`numerics_report` that change results when they differ
_DECISIVE = ("machine", "numpy", "numpy_simd", "torch", "torch_simd", "pybullet_api")


def numerics_mismatch(a: dict | None, b: dict | None) -> str | None:
    """A one-line warning when two runs' numerics reports differ in what changes results (None
    when they agree, or when either is unknown: runs recorded before the report existed)."""
    if not a or not b:
        return None
    diff = [f"{k} {a.get(k)} vs {b.get(k)}" for k in _DECISIVE
            if k in a and k in b and a.get(k) != b.get(k)]
    if not diff:
        return None
    return ("floating point differs (" + ", ".join(diff) + "): chaotic scenes may settle and grasps "
            "may end differently, so attempts need not match one for one")


#: the NumPy dispatch targets the pinning switches off (what :func:`numerics_report` must not show
#: as ``numpy_simd`` in a pinned process)
AVX512_TARGETS = frozenset(_NUMPY_AVX512.split())


def needs_portable_child() -> bool:
    """Whether work that must round portably should go to a spawned child process: the pinning
    is on and this process's NumPy (imported before it could be pinned) uses AVX-512 kernels."""
    return portable_enabled() and _numpy_dispatch() in AVX512_TARGETS


def portable_spawn_pool(processes: int, **kwargs):
    """A ``multiprocessing`` spawn pool of ``processes`` (at least 1) whose workers start with
    :func:`child_environment`; ``kwargs`` go to ``Pool`` (``initializer``, ``initargs``)."""
    import multiprocessing as mp

    with ChildEnvironment(child_environment()):
        return mp.get_context("spawn").Pool(max(1, int(processes)), **kwargs)


class ChildEnvironment:
    """Set environment variables (those not set already) while child processes start, then
    take them back: ``with ChildEnvironment({**child_environment(), ...}): process.start()``."""

    def __init__(self, values: dict):
        self.values = {k: v for k, v in values.items() if k not in os.environ}

    def __enter__(self):
        os.environ.update(self.values)
        return self

    def __exit__(self, *exc):
        for k in self.values:
            os.environ.pop(k, None)
