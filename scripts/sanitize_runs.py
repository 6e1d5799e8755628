#!/usr/bin/env python3
"""Make committed runs machine-independent: ``run_dir`` in ``summary.json`` relative to the
repository root (it is written as an absolute path), and no absolute path of this machine in
``config.json``. Run before committing runs: ``python scripts/sanitize_runs.py docs/results``."""

from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _rel(value: str) -> str:
    p = Path(value)
    if not p.is_absolute():
        return value
    for base in (ROOT, *ROOT.parents):
        try:
            return str(p.resolve().relative_to(ROOT))
        except ValueError:
            break
    return p.name


def sanitize(run_dir: Path) -> bool:
    changed = False
    s = run_dir / "summary.json"
    if s.is_file():
        d = json.loads(s.read_text())
        if isinstance(d.get("run_dir"), str) and Path(d["run_dir"]).is_absolute():
            d["run_dir"] = str(run_dir.resolve().relative_to(ROOT)) if run_dir.resolve().is_relative_to(ROOT) \
                else run_dir.name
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


def main(argv: list[str]) -> int:
    n = 0
    for top in argv or ["docs/results"]:
        for cfg in sorted(Path(top).rglob("config.json")):
            n += sanitize(cfg.parent)
    print(f"{n} run(s) rewritten")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
