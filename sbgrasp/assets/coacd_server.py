"""CoACD (convex decomposition) in a child process, so that an abort cannot take the caller down.

CoACD can kill its process on some meshes. :func:`run_coacd` sends the mesh to a long-lived
child (``python -c "... serve_stdio()"``), pickled over its stdin, and reads the parts back
from a private copy of its stdout; a crash or a timeout raises :class:`CoacdCrash` and the
next call starts a new child. ``open3d`` is always imported before ``coacd`` (the other
order crashes with ``std::bad_cast``).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np


class CoacdCrash(RuntimeError):
    """CoACD aborted (it can kill its process on some meshes) or timed out."""


def import_coacd():
    from sbgrasp.core.open3d_import import load_open3d

    load_open3d()  # must precede coacd: the other order crashes with std::bad_cast
    import coacd

    try:
        coacd.set_log_level("error")
    except Exception:  # pragma: no cover - older coacd
        pass
    return coacd


def serve_stdio() -> None:  # runs in a child process: `python -c ...`
    """Serve CoACD requests (pickled over stdin / a private copy of stdout).

    fd 1 is pointed at stderr so CoACD's C++ logging cannot corrupt the result stream.
    """
    import pickle

    out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)
    coacd = import_coacd()
    inp = sys.stdin.buffer
    while True:
        try:
            msg = pickle.load(inp)
        except EOFError:
            return
        if msg is None:
            return
        v, f, kw = msg
        try:
            parts = coacd.run_coacd(coacd.Mesh(v, f), **kw)
            res = ("ok", [(np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.int64)) for a, b in parts])
        except Exception as exc:  # a Python-level error (C++ aborts kill the process instead)
            res = ("error", repr(exc))
        pickle.dump(res, out, protocol=pickle.HIGHEST_PROTOCOL)
        out.flush()


class _CoacdWorker:
    """A child process running CoACD, restarted after a crash, so an abort cannot take the caller down."""

    def __init__(self):
        self.proc = None

    def _start(self):
        import subprocess

        pkg_parent = str(Path(__file__).resolve().parents[2])
        env = dict(os.environ)
        env["PYTHONPATH"] = pkg_parent + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        env.setdefault("OMP_NUM_THREADS", "1")
        self.proc = subprocess.Popen(
            [sys.executable, "-c", "from sbgrasp.assets.coacd_server import serve_stdio as s; s()"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=env,
        )

    def stop(self):
        proc, self.proc = self.proc, None
        if proc is None:
            return
        try:
            proc.stdin.close()
        except Exception:
            pass
        try:
            proc.wait(timeout=5)
        except Exception:
            proc.kill()
            proc.wait()
        for fh in (proc.stdout,):
            try:
                fh.close()
            except Exception:
                pass

    def run(self, v, f, kw, timeout_s: float = 900.0):
        import pickle
        import select

        if self.proc is None or self.proc.poll() is not None:
            self.stop()
            self._start()
        proc = self.proc
        try:
            pickle.dump((v, f, kw), proc.stdin, protocol=pickle.HIGHEST_PROTOCOL)
            proc.stdin.flush()
            ready, _, _ = select.select([proc.stdout], [], [], timeout_s)
            if not ready:
                proc.kill()
                self.stop()
                raise CoacdCrash(f"CoACD timed out after {timeout_s:.0f}s")
            status, payload = pickle.load(proc.stdout)
        except (EOFError, BrokenPipeError, pickle.UnpicklingError, OSError):
            try:
                code = proc.wait(timeout=5)
            except Exception:
                code = None
            self.stop()
            raise CoacdCrash(f"CoACD aborted (exit code {code})") from None
        if status != "ok":
            raise CoacdCrash(f"CoACD failed: {payload}")
        return payload


_WORKER: _CoacdWorker | None = None


def run_coacd(tm, settings: dict, isolated: bool = True) -> list[tuple[np.ndarray, np.ndarray]]:
    """Raw CoACD parts of ``tm``; ``isolated`` runs it in a child process (crash-safe)."""
    global _WORKER
    v = np.ascontiguousarray(tm.vertices, dtype=np.float64)
    f = np.ascontiguousarray(tm.faces, dtype=np.int64)
    if not isolated:
        coacd = import_coacd()
        return [(np.asarray(a), np.asarray(b)) for a, b in coacd.run_coacd(coacd.Mesh(v, f), **settings)]
    if _WORKER is None:
        import atexit

        _WORKER = _CoacdWorker()
        atexit.register(_WORKER.stop)
    return _WORKER.run(v, f, dict(settings))
