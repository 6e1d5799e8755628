"""The throughput figures of the README in one file: runs ``bench_trials.py``, ``bench_floor.py
--legacy``, ``bench_ray.py`` and ``bench_memory.py`` (each in its own process, one after the other)
and writes their JSON, the machine and the commands to ``docs/results/throughput/throughput.json``,
from which ``sbgrasp experiments render`` renders the README's throughput block and
``docs/results/throughput/table.md``.

Run: python benchmarks/bench_throughput.py [--out docs/results/throughput/throughput.json] [--skip-ray]
       [--reuse DIR]   # take trials.json / floor.json / ray.json / memory.json already written
       [--only NAME ...]   # run only these (trials, floor, ray, memory); the rest of --out is kept
Run it on an otherwise idle machine (the figures are wall-clock times). Each part records the
machine it ran on (``machine`` of the part, beside the file's own).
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
    "memory": ["benchmarks/bench_memory.py", "--trials", "1000"],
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
    ap.add_argument("--reuse", help="a folder with trials.json, floor.json, ray.json and memory.json from the "
                                    "benchmarks' --json")
    ap.add_argument("--only", nargs="+", choices=sorted(BENCHES), metavar="NAME",
                    help=f"run only these parts ({', '.join(BENCHES)}) and keep the others of --out as they are")
    args = ap.parse_args()
    names = [n for n in BENCHES if not (n == "ray" and args.skip_ray) and (not args.only or n in args.only)]
    folder = Path(args.reuse) if args.reuse else Path(tempfile.mkdtemp(prefix="sbgrasp_throughput_"))
    out: dict = {"machine": machine(), "commands": {}}
    if args.only:
        if not Path(args.out).is_file():
            raise SystemExit(f"--only updates parts of {args.out}, which does not exist: run without --only first")
        out = json.loads(Path(args.out).read_text())
    for name in names:
        cmd = [*BENCHES[name], "--json", f"{name}.json"]
        out["commands"][name] = "python " + " ".join(cmd)
        path = folder / f"{name}.json"
        if not args.reuse:
            subprocess.run([sys.executable, *BENCHES[name], "--json", str(path)], cwd=ROOT, check=True)
        if not path.is_file():
            raise SystemExit(f"{path} is missing: run {out['commands'][name]} first, or leave --reuse out")
        out[name] = {**json.loads(path.read_text()), "machine": machine()}
    dest = Path(args.out)
    dest.parent.mkdir(parents=True, exist_ok=True)
    dest.write_text(json.dumps(out, indent=1, sort_keys=True) + "\n")
    print(f"wrote {dest}; `sbgrasp experiments render` puts it in the README")


if __name__ == "__main__":
    main()
