"""The throughput figures of the README in one file: runs ``bench_trials.py``, ``bench_floor.py
--legacy`` and ``bench_ray.py`` (each in its own process, one after the other) and writes their
JSON, the machine and the commands to ``docs/results/throughput/throughput.json``, from which
``sbgrasp experiments render`` renders the README's throughput block and
``docs/results/throughput/table.md``.

Run: python benchmarks/bench_throughput.py [--out docs/results/throughput/throughput.json] [--skip-ray]
       [--reuse DIR]   # take trials.json / floor.json / ray.json already written by those benchmarks
Run it on an otherwise idle machine (the figures are wall-clock times).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BENCHES = {
    "trials": ["benchmarks/bench_trials.py"],
    "floor": ["benchmarks/bench_floor.py", "--legacy"],
    "ray": ["benchmarks/bench_ray.py", "--trials", "12"],
}


def machine() -> dict:
    """What the figures were measured on (CPU model, cores, Python, platform)."""
    model = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": model or platform.processor(), "cores": os.cpu_count(), "python": sys.version.split()[0],
            "platform": platform.platform()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=str(ROOT / "docs" / "results" / "throughput" / "throughput.json"))
    ap.add_argument("--skip-ray", action="store_true", help="leave the Ray benchmark out (no ray extra)")
    ap.add_argument("--reuse", help="a folder with trials.json, floor.json and ray.json from the benchmarks' --json")
    args = ap.parse_args()
    names = [n for n in BENCHES if not (n == "ray" and args.skip_ray)]
    folder = Path(args.reuse) if args.reuse else Path(tempfile.mkdtemp(prefix="sbgrasp_throughput_"))
    out: dict = {"machine": machine(), "commands": {}}
    for name in names:
        cmd = [*BENCHES[name], "--json", f"{name}.json"]
        out["commands"][name] = "python " + " ".join(cmd)
        path = folder / f"{name}.json"
        if not args.reuse:
            subprocess.run([sys.executable, *BENCHES[name], "--json", str(path)], cwd=ROOT, check=True)
        if not path.is_file():
            raise SystemExit(f"{path} is missing: run {out['commands'][name]} first, or leave --reuse out")
        out[name] = json.loads(path.read_text())
    dest = Path(args.out)
    dest.parent.mkdir(parents=True, exist_ok=True)
    dest.write_text(json.dumps(out, indent=1, sort_keys=True) + "\n")
    print(f"wrote {dest}; `sbgrasp experiments render` puts it in the README")


if __name__ == "__main__":
    main()
