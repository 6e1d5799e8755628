"""The detector server under load and under attack: served throughput with 1, 4 and 20 concurrent
clients, and the goals of issue 31 measured on a server in its own process. Prints figures;
asserts nothing.

    python benchmarks/bench_serve_load.py [--seconds 5] [--clients 1,4,20] [--detector antipodal] [--json OUT]

- throughput: ``constant`` (50 fixed grasps, no work: the server's own cost) and a registry
  detector (default ``antipodal``) served with ``serve_spec`` (one worker), N client threads in
  this process, each with its own connection, sending a 640 x 360 depth observation back to back
  for ``--seconds``: requests per second, and the median / p95 latency a client sees;
- descriptors: a server under ``RLIMIT_NOFILE=128``, 200 idle sockets, then a well-formed request;
- memory: the server's resident memory after 8 connections each send a header declaring 64 MiB
  and stall;
- fair service: the latency of a well-formed request while two clients send 2048 x 2048
  observations in a 200 m workspace back to back: with the default limits (refused), and with
  the limits raised so that the detector takes them (``--max-detect-s`` deadline, default 5 s).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import socket
import subprocess
import sys
import threading
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

from bench_remote import observation  # noqa: E402  (the same ray-cast 640 x 360 scene)

from sbgrasp.detectors import remote_server as rs  # noqa: E402
from sbgrasp.detectors.remote import RemoteDetector  # noqa: E402

SERVER = r"""
import json, sys
cfg = json.loads(sys.argv[1])
if cfg.get("nofile"):
    import resource
    resource.setrlimit(resource.RLIMIT_NOFILE, (cfg["nofile"], resource.getrlimit(resource.RLIMIT_NOFILE)[1]))
import numpy as np
from sbgrasp.detectors import remote_server as rs
limits = rs.ServerLimits(**cfg.get("limits", {}))
if cfg["detector"] == "constant":
    from sbgrasp.grasp import rotation_from_approach
    rows = np.zeros((50, 17))
    rows[:, 0] = np.linspace(1, 0, 50); rows[:, 1] = 0.05; rows[:, 2] = 0.02; rows[:, 3] = 0.02
    rows[:, 4:13] = rotation_from_approach(np.tile([0.0, 0.0, 1.0], (50, 1)), np.linspace(0, 3, 50)).reshape(50, 9)
    rows[:, 15] = 0.6; rows[:, 16] = -1
    srv = rs.DetectorServer(lambda obs: rows, port=0, name="constant", quiet=True, limits=limits)
else:
    from sbgrasp.detectors.serving import serve_spec
    srv = serve_spec(cfg["detector"], port=0, quiet=True, limits=limits, background=True)
print("PORT", srv.port, flush=True)
if cfg["detector"] == "constant":
    srv.serve_forever(announce=False)
else:
    srv.wait()
"""


def start_server(detector: str, **cfg):
    env = dict(os.environ, OMP_NUM_THREADS=os.environ.get("OMP_NUM_THREADS", "1"))
    proc = subprocess.Popen([sys.executable, "-c", SERVER, json.dumps(dict(cfg, detector=detector))],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env)
    line = proc.stdout.readline()
    m = re.match(r"PORT (\d+)", line)
    if not m:
        proc.kill()
        raise RuntimeError(f"the server did not start: {line!r}")
    return proc, int(m.group(1))


def stop(proc) -> None:
    proc.kill()
    proc.wait(10)


def rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def throughput(port: int, clients: int, seconds: float, inp) -> dict:
    """N client threads, each its own connection, back to back for ``seconds``."""
    lat: list = []
    errors = []
    lock = threading.Lock()
    dets = [RemoteDetector("127.0.0.1", port, timeout_s=120) for _ in range(clients)]
    for d in dets:
        d.connect()
        d.detect(inp)  # warm-up
    stop_at = time.monotonic() + seconds

    def run(d):
        mine = []
        while time.monotonic() < stop_at:
            t0 = time.perf_counter()
            try:
                d.detect(inp)
                mine.append(time.perf_counter() - t0)
            except Exception as exc:  # noqa: BLE001 - counted, shown
                errors.append(f"{type(exc).__name__}: {exc}")
        with lock:
            lat.extend(mine)

    t0 = time.monotonic()
    threads = [threading.Thread(target=run, args=(d,)) for d in dets]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    wall = time.monotonic() - t0
    for d in dets:
        d.close()
    ms = np.asarray(lat) * 1e3 if lat else np.array([np.nan])
    return {"clients": clients, "requests": len(lat), "per_s": len(lat) / wall, "median_ms": float(np.median(ms)),
            "p95_ms": float(np.percentile(ms, 95)), "errors": len(errors), "first_error": errors[0] if errors else None}


def fd_goal() -> dict:
    proc, port = start_server("constant", nofile=128)
    socks = []
    try:
        for _ in range(200):
            s = socket.socket()
            s.settimeout(5)
            try:
                s.connect(("127.0.0.1", port))
            except OSError:
                pass
            socks.append(s)
        time.sleep(1.0)
        t0 = time.perf_counter()
        ok = len(RemoteDetector("127.0.0.1", port, timeout_s=30).detect(observation(seg=False))) > 0
        return {"answered": ok, "latency_ms": (time.perf_counter() - t0) * 1e3, "server_alive": proc.poll() is None}
    except Exception as exc:  # noqa: BLE001
        return {"answered": False, "error": f"{type(exc).__name__}: {exc}", "server_alive": proc.poll() is None}
    finally:
        for s in socks:
            s.close()
        stop(proc)


def memory_goal() -> dict:
    proc, port = start_server("constant")
    socks = []
    try:
        RemoteDetector("127.0.0.1", port).detect(observation(seg=False))
        before = rss_mb(proc.pid)
        for _ in range(8):
            s = socket.create_connection(("127.0.0.1", port), timeout=10)
            rs.write_message(s, rs.KIND_HELLO, rs.pack_payload({"wire_version": np.int64(1)}))
            rs.read_message(s)
            s.sendall(rs.HEADER.pack(rs.MAGIC, 1, rs.KIND_DETECT, 64 * 2 ** 20 - 16) + b"PK\x03\x04")
            socks.append(s)
        time.sleep(1.0)
        after = rss_mb(proc.pid)
        return {"rss_before_mb": before, "rss_after_mb": after, "grown_mb": after - before}
    finally:
        for s in socks:
            s.close()
        stop(proc)


def fairness_goal(detector: str, limits: dict, seconds: float) -> dict:
    proc, port = start_server(detector, limits=limits)
    big = observation(seg=False)
    big.depth_m = np.full((2048, 2048), 0.6, np.float32)
    big.depth_m[::7, ::5] = 0.55
    big.workspace_min_m, big.workspace_max_m = (-100.0, -100.0, 0.0), (100.0, 100.0, 1.0)
    payload = rs.pack_payload(rs.encode_observation(big))
    replies: list = []
    stop_at = time.monotonic() + seconds

    def flood():  # back to back, reconnecting whenever the server closes (it does after an early refusal)
        s = None
        while time.monotonic() < stop_at:
            try:
                if s is None:
                    s = socket.create_connection(("127.0.0.1", port), timeout=300)
                    rs.write_message(s, rs.KIND_HELLO, rs.pack_payload({"wire_version": np.int64(1)}))
                    rs.read_message(s)
                rs.write_message(s, rs.KIND_DETECT, payload)
                _, kind, reply = rs.read_message(s)
                a = rs.unpack_payload(reply)
                replies.append(rs.text(a, "error_type") if kind == rs.KIND_ERROR else "grasps")
            except (ConnectionError, OSError):
                s = None
        if s is not None:
            s.close()

    try:
        threads = [threading.Thread(target=flood) for _ in range(2)]
        for t in threads:
            t.start()
        time.sleep(2.0)
        det = RemoteDetector("127.0.0.1", port, timeout_s=300)
        t0 = time.perf_counter()
        det.detect(observation(seg=False))
        waited = time.perf_counter() - t0
        for t in threads:
            t.join(600)
        return {"limits": limits, "well_formed_answered_s": waited,
                "heavy_replies": {k: replies.count(k) for k in sorted(set(replies))}}
    finally:
        stop(proc)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="seconds per throughput case")
    ap.add_argument("--clients", default="1,4,20", help="concurrent clients, comma-separated")
    ap.add_argument("--detector", default="antipodal", help="registry detector to serve beside 'constant' (or 'none')")
    ap.add_argument("--max-detect-s", type=float, default=5.0, help="the deadline in the raised-limits fairness case")
    ap.add_argument("--skip-goals", action="store_true", help="throughput only")
    ap.add_argument("--json", help="also write the figures here")
    args = ap.parse_args(argv)
    counts = [int(x) for x in args.clients.split(",") if x]
    print(f"detector server under load; {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"load {os.getloadavg()[0]:.1f}, python {platform.python_version()}, numpy {np.__version__}; "
          f"640 x 360 depth, loopback, server in its own process, one worker")
    out: dict = {"throughput": {}}
    inp = observation(seg=False)
    for det in ["constant"] + ([args.detector] if args.detector != "none" else []):
        proc, port = start_server(det)
        try:
            rows = [throughput(port, n, args.seconds, inp) for n in counts]
        finally:
            stop(proc)
        out["throughput"][det] = rows
        print(f"served throughput, {det!r}:")
        for r in rows:
            print(f"  {r['clients']:>3} client(s): {r['per_s']:8.1f} requests/s  median {r['median_ms']:8.1f} ms  "
                  f"p95 {r['p95_ms']:8.1f} ms  ({r['requests']} requests, {r['errors']} errors"
                  + (f": {r['first_error']}" if r["first_error"] else "") + ")")
    if not args.skip_goals:
        if sys.platform.startswith("linux"):
            out["fd"] = g = fd_goal()
            print(f"goal, 128-descriptor limit + 200 idle sockets: answered={g['answered']}, server alive="
                  f"{g['server_alive']}"
                  + (f", {g['latency_ms']:.1f} ms" if "latency_ms" in g else f" ({g.get('error')})"))
            out["memory"] = g = memory_goal()
            print(f"goal, 8 stalled headers declaring 64 MiB: resident memory {g['rss_before_mb']:.0f} -> "
                  f"{g['rss_after_mb']:.0f} MB (+{g['grown_mb']:.1f} MB; goal < 100 MB)")
        if args.detector != "none":
            for limits in ({}, {"max_image_pixels": 4096 ** 2, "max_workspace_extent_m": 500.0,
                               "max_detect_s": args.max_detect_s}):
                g = fairness_goal(args.detector, limits, seconds=max(4.0, 2 * args.max_detect_s + 2))
                out.setdefault("fairness", []).append(g)
                print(f"goal, a well-formed request while 2 clients send 2048 x 2048 in a 200 m workspace "
                      f"({'default limits' if not limits else 'limits raised, max_detect_s=%g' % args.max_detect_s}):"
                      f" answered in {g['well_formed_answered_s']:.2f} s (goal < 10 s); heavy replies "
                      f"{g['heavy_replies']}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
