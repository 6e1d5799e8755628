#!/usr/bin/env python3
"""Make committed runs machine-independent and small: ``run_dir`` in ``summary.json`` relative to
the repository root (it is written as an absolute path), no absolute path of this machine in
``config.json``, and with ``--pack`` each finished run's ``attempts.jsonl`` and ``trials.jsonl``
gzipped to ``*.jsonl.gz`` (which :func:`sbgrasp.trials.results.load_run` reads, and a resume
unpacks; about 8x smaller), and what the tables are not rendered from removed (``summary.json``,
``report.md`` / ``report.html``, ``plots/``: ``sbgrasp trials report DIR`` writes them again).
With ``--drop-timings`` the attempt rows lose ``timings_s`` (the wall-clock seconds of each step on
the machine that ran them: about 40 % of a packed run, read by no table; the simulated seconds
``sim_time_s`` / ``sim_phases_s`` stay). With ``--round`` every float of the packed attempt and
trial rows keeps 6 significant digits (``ROUND_DIGITS``: a micrometre at a metre, a microsecond
at a second; about 40 % of a packed run is the digits past them, and no table prints them);
integers, strings, booleans and the epoch timestamps (``started_at``) are untouched.
Run before committing runs: ``python scripts/sanitize_runs.py --pack --drop-timings --round docs/results``."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _rel(value: str) -> str:
    p = Path(value)
    if not p.is_absolute():
        return value
    return str(p.resolve().relative_to(ROOT)) if p.resolve().is_relative_to(ROOT) else p.name


def sanitize(run_dir: Path) -> bool:
    changed = False
    s = run_dir / "summary.json"
    if s.is_file():
        d = json.loads(s.read_text())
        if isinstance(d.get("run_dir"), str) and Path(d["run_dir"]).is_absolute():
            d["run_dir"] = _rel(str(run_dir.resolve()))
            s.write_text(json.dumps(d, indent=2) + "\n")
            changed = True
    c = run_dir / "config.json"
    if c.is_file():
        d = json.loads(c.read_text())
        if isinstance(d.get("save_observations"), str):
            d["save_observations"] = _rel(d["save_observations"])
            c.write_text(json.dumps(d, indent=2) + "\n")
            changed = True
    return changed


def _write_gz(path: Path, data: bytes) -> None:
    """Gzip ``data`` to ``path`` deterministically (no name or time in the header)."""
    import gzip

    with open(path, "wb") as raw, gzip.GzipFile(fileobj=raw, mode="wb", filename="", mtime=0, compresslevel=9) as gz:
        gz.write(data)


def pack(run_dir: Path) -> bool:
    """Gzip ``attempts.jsonl`` and ``trials.jsonl`` (:func:`_write_gz`)."""
    done = False
    for name in ("attempts.jsonl", "trials.jsonl"):
        src = run_dir / name
        if not src.is_file():
            continue
        _write_gz(run_dir / (name + ".gz"), src.read_bytes())
        src.unlink()
        done = True
    import shutil

    for name in ("summary.json", "report.md", "report.html"):
        (run_dir / name).unlink(missing_ok=True)
    shutil.rmtree(run_dir / "plots", ignore_errors=True)
    return done


ROUND_DIGITS = 6
#: row fields kept as written: epoch seconds, whose 6 significant digits would be 1,000 s
KEEP_DIGITS = ("started_at",)


def _read_packed(path: Path) -> list[dict]:
    import gzip

    return [json.loads(line) for line in gzip.open(path, "rt", encoding="utf-8") if line.strip()]


def _write_packed(path: Path, rows: list[dict]) -> None:
    """Gzip ``rows`` as JSON lines to ``path`` (:func:`_write_gz`)."""
    _write_gz(path, "".join(json.dumps(r) + "\n" for r in rows).encode())


def drop_timings(run_dir: Path) -> bool:
    """Rewrite the packed ``attempts.jsonl.gz`` without the rows' ``timings_s`` (True if any had it)."""
    path = run_dir / "attempts.jsonl.gz"
    if not path.is_file():
        return False
    rows = _read_packed(path)
    if not any("timings_s" in r for r in rows):
        return False
    _write_packed(path, [{k: v for k, v in r.items() if k != "timings_s"} for r in rows])
    return True


def round_floats(value, digits: int = ROUND_DIGITS):
    """``value`` with every float (in lists and dicts too) cut to ``digits`` significant digits."""
    if isinstance(value, float):
        return float(f"{value:.{digits}g}") if math.isfinite(value) else value
    if isinstance(value, list):
        return [round_floats(v, digits) for v in value]
    if isinstance(value, dict):
        return {k: v if k in KEEP_DIGITS else round_floats(v, digits) for k, v in value.items()}
    return value


def round_rows(run_dir: Path) -> bool:
    """Rewrite the packed attempt and trial rows with :func:`round_floats` (True if any changed)."""
    changed = False
    for name in ("attempts.jsonl.gz", "trials.jsonl.gz"):
        path = run_dir / name
        if not path.is_file():
            continue
        rows = _read_packed(path)
        rounded = [round_floats(r) for r in rows]
        if rounded != rows:
            _write_packed(path, rounded)
            changed = True
    return changed


def main(argv: list[str]) -> int:
    flags = {"--pack", "--drop-timings", "--round"}
    packing, dropping, rounding = "--pack" in argv, "--drop-timings" in argv, "--round" in argv
    tops = [a for a in argv if a not in flags] or ["docs/results"]
    n = packed = dropped = rounded = 0
    for top in tops:
        for cfg in sorted(Path(top).rglob("config.json")):
            n += sanitize(cfg.parent)
            if packing:
                packed += pack(cfg.parent)
            if dropping:
                dropped += drop_timings(cfg.parent)
            if rounding:
                rounded += round_rows(cfg.parent)
    print(f"{n} run(s) rewritten, {packed} packed, {dropped} without wall-clock timings, {rounded} rounded")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
