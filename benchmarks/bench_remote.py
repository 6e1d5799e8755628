"""Socket overhead of a remote detector per attempt (serialisation + loopback round trip), beside
the detector's own time. Prints mean / median / p95 in ms; asserts nothing (goal: < 10 ms).

    python benchmarks/bench_remote.py [--attempts 100] [--detector-attempts 10] [--json OUT]

Observation: a 640 x 360 float32 depth image ray-cast from the default camera (a table and five
boxes), with the int32 segmentation the trial runner also sends, and optionally rgb. Each server
runs in its own process, as it would in practice (``python -c`` with
:func:`sbgrasp.detectors.remote_server.serve` / :func:`sbgrasp.detectors.serving.serve_spec`):

- ``constant``: a detector that returns 50 fixed grasps at once, so the client's time per attempt
  is the overhead: encode + send + receive + decode + validate, on the client's clock;
- ``antipodal``: the shipped antipodal detector served with ``serve_spec``; its overhead is the
  client's time minus the detector's own time measured on the server (``detect_s``), and its
  in-process time on the same observation is printed beside it.

Serialisation alone (``np.savez`` / ``np.load`` of the request and a 50-grasp reply, in this
process, no socket) is timed too.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import subprocess
import sys
import time

import numpy as np

from sbgrasp.core.raycast import raycast_boxes
from sbgrasp.detectors.base import DetectorInput
from sbgrasp.detectors.remote import RemoteDetector
from sbgrasp.detectors.remote_server import (
    decode_observation,
    encode_observation,
    pack_payload,
    unpack_payload,
)
from sbgrasp.sim.camera import CameraIntrinsics, look_at, workspace_camera_pose

GOAL_MS = 10.0
BOXES = [((0.42, -0.1, 0.04), (0.03, 0.02, 0.04)), ((0.55, 0.08, 0.025), (0.03, 0.02, 0.025)),
         ((0.5, 0.0, 0.06), (0.03, 0.02, 0.06)), ((0.6, -0.05, 0.03), (0.03, 0.02, 0.03)),
         ((0.4, 0.1, 0.05), (0.03, 0.02, 0.05))]

CONSTANT_SERVER = r"""
import numpy as np
from sbgrasp.detectors.remote_server import serve
from sbgrasp.grasp import rotation_from_approach
rows = np.zeros((50, 17))
rows[:, 0] = np.linspace(1, 0, 50); rows[:, 1] = 0.05; rows[:, 2] = 0.02; rows[:, 3] = 0.02
rows[:, 4:13] = rotation_from_approach(np.tile([0.0, 0.0, 1.0], (50, 1)), np.linspace(0, 3, 50)).reshape(50, 9)
rows[:, 15] = 0.6; rows[:, 16] = -1
serve(lambda obs: rows, port=0, name="constant")
"""

SPEC_SERVER = r"""
import sys
from sbgrasp.detectors.serving import serve_spec
serve_spec(sys.argv[1], port=0)
"""


def observation(width: int = 640, height: int = 360, rgb: bool = False, seg: bool = True) -> DetectorInput:
    """A ray-cast depth image (float32 metres) of a table and BOXES from the default camera."""
    intr = CameraIntrinsics.d435_640x360().resized(width, height)
    T = look_at(*workspace_camera_pose())
    K = intr.K
    depth, ids = raycast_boxes(K, width, height, T, BOXES)
    colour = None
    if rgb:
        colour = np.stack([(ids * 40 + 50) % 256] * 3, axis=-1).astype(np.uint8)
    return DetectorInput(depth_m=depth, intrinsics=K, T_world_cam=T, rgb=colour,
                         segmentation=ids if seg else None, workspace_min_m=(0.25, -0.25, 0.0),
                         workspace_max_m=(0.75, 0.25, 0.35), trial=0, attempt=0)


def stats_ms(values) -> dict:
    ms = np.asarray(values, dtype=np.float64) * 1e3
    return {"mean": float(ms.mean()), "median": float(np.median(ms)), "p95": float(np.percentile(ms, 95)),
            "min": float(ms.min()), "n": int(len(ms))}


def line(label: str, s: dict) -> str:
    return (f"  {label:<44} mean {s['mean']:8.2f}  median {s['median']:8.2f}  p95 {s['p95']:8.2f}  "
            f"min {s['min']:7.2f} ms  (n={s['n']})")


def start_server(code: str, *args: str):
    env = dict(os.environ, OMP_NUM_THREADS=os.environ.get("OMP_NUM_THREADS", "1"))
    proc = subprocess.Popen([sys.executable, "-c", code, *args], stderr=subprocess.PIPE, stdout=subprocess.DEVNULL,
                            text=True, env=env)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        msg = proc.stderr.readline()
        if not msg:
            break
        m = re.search(r" on (\S+):(\d+) - wire", msg)
        if m:
            return proc, m.group(1), int(m.group(2))
    proc.kill()
    raise RuntimeError(f"the server did not start: {msg!r}")


def time_serialisation(inp: DetectorInput, repeats: int) -> dict:
    rows = np.zeros((50, 17))
    enc, dec, reply = [], [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        payload = pack_payload(encode_observation(inp))
        t1 = time.perf_counter()
        decode_observation(unpack_payload(payload))
        t2 = time.perf_counter()
        unpack_payload(pack_payload({"grasps": rows, "detect_s": np.float64(0.0)}))
        t3 = time.perf_counter()
        enc.append(t1 - t0)
        dec.append(t2 - t1)
        reply.append(t3 - t2)
    return {"request_bytes": len(payload), "encode": stats_ms(enc), "decode": stats_ms(dec), "reply": stats_ms(reply)}


def process_cpu_s(pid: int) -> float | None:
    """User + system CPU seconds of a process (Linux /proc; None elsewhere)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


def time_remote(det: RemoteDetector, inp: DetectorInput, attempts: int, warmup: int = 3, server_pid=None) -> dict:
    keys = ("total_s", "server_detect_s", "overhead_s", "encode_s", "round_trip_s", "decode_s")
    got: dict = {k: [] for k in keys}
    for i in range(warmup + attempts):
        if i == warmup:
            c0, s0 = time.process_time(), process_cpu_s(server_pid) if server_pid else None
        inp.attempt = i
        det.detect(inp)
        if i >= warmup:
            for k in keys:
                got[k].append(det.last_timing[k])
    out = {k[:-2]: stats_ms(v) for k, v in got.items()}
    # the two sides work one after the other, so their CPU time per attempt is about the latency
    # on an idle machine (the wall-clock figures include waiting for a core on a busy one)
    out["client_cpu_ms"] = (time.process_time() - c0) / attempts * 1e3
    s1 = process_cpu_s(server_pid) if server_pid else None
    out["server_cpu_ms"] = (s1 - s0) / attempts * 1e3 if s0 is not None and s1 is not None else None
    return out


def cpu_line(r: dict) -> str:
    server = r["server_cpu_ms"]
    both = f"{r['client_cpu_ms'] + server:.2f} ms" if server is not None else "n/a"
    return (f"  {'  CPU per attempt: client + server':<44} {r['client_cpu_ms']:.2f} + "
            f"{server if server is not None else float('nan'):.2f} = {both} (the latency on an idle machine)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--attempts", type=int, default=100, help="timed attempts per payload with the constant detector")
    ap.add_argument("--detector-attempts", type=int, default=10, help="timed attempts with the antipodal detector")
    ap.add_argument("--detector", default="antipodal", help="registry detector to serve beside (or 'none')")
    ap.add_argument("--json", help="also write the figures here")
    args = ap.parse_args(argv)

    print(f"remote detector overhead, loopback, 640x360 depth; {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}, python {platform.python_version()}, "
          f"numpy {np.__version__}")
    payloads = {"depth": observation(seg=False), "depth+segmentation (trial runner)": observation(),
                "depth+segmentation+rgb": observation(rgb=True)}
    results: dict = {"goal_ms": GOAL_MS, "serialisation": {}, "constant": {}, "detector": {}}

    print("serialisation only (this process, no socket):")
    for label, inp in payloads.items():
        s = time_serialisation(inp, max(10, args.attempts // 2))
        results["serialisation"][label] = s
        print(f"  {label} ({s['request_bytes'] / 1e6:.2f} MB request)")
        print(line("encode request (savez)", s["encode"]))
        print(line("decode request (load, allow_pickle=False)", s["decode"]))
        print(line("50-grasp reply encode + decode", s["reply"]))

    proc, host, port = start_server(CONSTANT_SERVER)
    try:
        print("constant detector (50 grasps, no work) served from another process: overhead per attempt")
        det = RemoteDetector(host, port, timeout_s=30)
        for label, inp in payloads.items():
            r = time_remote(det, inp, args.attempts, server_pid=proc.pid)
            results["constant"][label] = r
            print(line(f"{label}: client total", r["total"]))
            print(line("  of which: encode request", r["encode"]))
            print(line("            send + server + receive reply", r["round_trip"]))
            print(line("            decode + validate reply", r["decode"]))
            print(cpu_line(r))
        det.close()
    finally:
        proc.kill()
        proc.wait(10)

    if args.detector != "none":
        inp = payloads["depth+segmentation (trial runner)"]  # serve_spec asks for what the detector reads
        from sbgrasp.detectors.registry import load_detector

        local = load_detector(args.detector)
        local.detect(inp)  # warm-up (imports)
        own = []
        for i in range(args.detector_attempts):
            inp.attempt = i
            t0 = time.perf_counter()
            local.detect(inp)
            own.append(time.perf_counter() - t0)
        proc, host, port = start_server(SPEC_SERVER, args.detector)
        try:
            det = RemoteDetector(host, port, timeout_s=120)
            r = time_remote(det, inp, args.detector_attempts, warmup=1)
            det.close()
        finally:
            proc.kill()
            proc.wait(10)
        r["in_process"] = stats_ms(own)
        results["detector"] = {"name": args.detector, **r}
        print(f"{args.detector!r} served with serve_spec (a shipped detector asks for the depth image only):")
        print(line("in-process detect (this process)", r["in_process"]))
        print(line("remote: client total", r["total"]))
        print(line("remote: detector's own time (server)", r["server_detect"]))
        print(line("remote: overhead = total - detector's own", r["overhead"]))

    for label in ("depth", "depth+segmentation (trial runner)"):
        r = results["constant"][label]
        case = r["total"]
        verdict = "meets" if case["median"] < GOAL_MS else "MISSES"
        cpu = r["client_cpu_ms"] + (r["server_cpu_ms"] or 0.0)
        print(f"overhead per attempt, {label}: median {case['median']:.2f} ms ({verdict} the {GOAL_MS:g} ms goal), "
              f"p95 {case['p95']:.2f} ms, min {case['min']:.2f} ms, CPU {cpu:.2f} ms")
    print(f"(load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores: on a busy machine the wall-clock "
          "figures include waiting for a core)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
