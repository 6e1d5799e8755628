"""The detector server against hostile or broken clients (issue 31): descriptors, memory, bounded
work and fair service, logs, files on the server, payload limits, authentication, and the client's
defences against a broken server. Each numbered finding of the issue has a test here.

Servers run in-process (``DetectorServer(...).start()``) unless the test needs a process of its own
(a lowered descriptor limit, resident memory, the exit status): then ``remote_server.py`` is
copied to a folder and run standalone, as a user would.
"""

from __future__ import annotations

import io
import json
import os
import re
import shutil
import socket
import struct
import subprocess
import sys
import threading
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

from remote_fakes import RawServer

from sbgrasp.detectors import remote_server as rs
from sbgrasp.detectors.base import PrivilegedObject
from sbgrasp.detectors.remote import (
    RemoteAuthError,
    RemoteBusy,
    RemoteDetectError,
    RemoteDetector,
    RemoteDetectorError,
    RemoteProtocolError,
    RemoteTimeout,
)

REPO = Path(__file__).resolve().parents[1]
SERVER_FILE = REPO / "sbgrasp" / "detectors" / "remote_server.py"
TOKEN = "0123456789abcdef0123456789abcdef"


# ----------------------------------------------------------------------------- helpers


def rows(n: int = 3) -> np.ndarray:
    """``n`` valid GraspNet rows (identity rotation: approach along camera x)."""
    r = np.zeros((n, 17))
    r[:, 0] = np.linspace(1.0, 0.1, n)
    r[:, 1], r[:, 2], r[:, 3] = 0.05, 0.02, 0.02
    r[:, 4:13] = np.eye(3).reshape(9)
    r[:, 15] = 0.5
    r[:, 16] = -1
    return r


def obs(width: int = 64, height: int = 48, workspace=((0.25, -0.25, 0.0), (0.75, 0.25, 0.35)), trial: int = 0,
        truth=()):
    """A small DetectorInput-like observation (a flat depth image at 0.6 m)."""
    from sbgrasp.detectors.base import DetectorInput

    K = np.array([[500.0, 0, width / 2], [0, 500.0, height / 2], [0, 0, 1]])
    return DetectorInput(depth_m=np.full((height, width), 0.6, np.float32), intrinsics=K, T_world_cam=np.eye(4),
                         workspace_min_m=workspace[0], workspace_max_m=workspace[1], trial=trial, attempt=0,
                         privileged=list(truth))


class Fake:
    """Answers rows(); records what it saw."""

    name = "fake"

    def __init__(self, privileged: bool = False):
        self.privileged = privileged
        self.seen = []

    def detect(self, o):
        self.seen.append(o)
        return rows()


class Slow:
    """Works in Python (interruptible) for ``s_per_mpx`` seconds per million pixels; records
    when each call ended and whether it was interrupted."""

    name = "slow"

    def __init__(self, s_per_mpx: float = 5.0, floor_s: float = 0.0):
        self.s_per_mpx = s_per_mpx
        self.floor_s = floor_s
        self.ended = []  # (pixels, seconds, interrupted)

    def detect(self, o):
        t0 = time.monotonic()
        end = t0 + self.floor_s + o.depth_m.size / 1e6 * self.s_per_mpx
        interrupted = True
        try:
            while time.monotonic() < end:
                sum(range(200))
            interrupted = False
        finally:
            self.ended.append((o.depth_m.size, time.monotonic() - t0, interrupted))
        return rows()


def start(detect, **kw) -> rs.DetectorServer:
    kw.setdefault("port", 0)
    kw.setdefault("quiet", True)
    return rs.DetectorServer(detect, **kw).start()


def client(srv, **kw) -> RemoteDetector:
    kw.setdefault("timeout_s", 10.0)
    kw.setdefault("retry_delay_s", 0.05)
    return RemoteDetector("127.0.0.1", srv if isinstance(srv, int) else srv.port, **kw)


def raw(port: int, hello: bool = True, **hello_entries) -> socket.socket:
    s = socket.create_connection(("127.0.0.1", port), timeout=10)
    if hello:
        entries = {"wire_version": np.int64(1), "client": np.array("raw")}
        entries.update(hello_entries)
        rs.write_message(s, rs.KIND_HELLO, rs.pack_payload(entries))
        _, kind, _ = rs.read_message(s)
        assert kind == rs.KIND_HELLO_REPLY
    return s


def ask(s, kind: int, payload) -> tuple:
    """Send one message, return (kind, arrays) of the reply."""
    rs.write_message(s, kind, payload)
    _, k, reply = rs.read_message(s)
    return k, rs.unpack_payload(reply)


def detect_payload(o=None, **over) -> bytes:
    arrays = rs.encode_observation(o if o is not None else obs())
    arrays.update(over)
    return rs.pack_payload(arrays)


def alive(port: int) -> bool:
    return len(client(port, timeout_s=10).detect(obs())) == 3


def hello_reply(conn) -> None:
    rs.read_message(conn)
    info = {"wire_version": 1, "name": "raw", "version": "0", "frame": "camera", "camera_convention": "opencv",
            "grasp_format": "graspnet17", "privileged": False, "max_message_bytes": rs.DEFAULT_MAX_MESSAGE_BYTES,
            "server": "raw test server"}
    rs.write_message(conn, rs.KIND_HELLO_REPLY, rs.pack_payload({k: rs._wire_value(v) for k, v in info.items()}))


def broken_server(reply: dict, kind: int = rs.KIND_GRASPS) -> RawServer:
    def handler(conn):
        hello_reply(conn)
        rs.read_message(conn)
        rs.write_message(conn, kind, rs.pack_payload(reply))
        time.sleep(5)
    return RawServer(handler)


# a standalone server in a process of its own: remote_server.py alone, optionally a lowered
# descriptor limit and ServerLimits (when this remote_server.py has them)
STANDALONE = r'''
import json, os, sys
cfg = json.loads(sys.argv[2])
if cfg.get("nofile"):
    import resource
    resource.setrlimit(resource.RLIMIT_NOFILE, (cfg["nofile"], resource.getrlimit(resource.RLIMIT_NOFILE)[1]))
sys.path.insert(0, sys.argv[1])
import numpy as np
import remote_server as rs
r = np.zeros((3, 17)); r[:, 0] = 1; r[:, 1] = 0.05; r[:, 2] = 0.02; r[:, 3] = 0.02
r[:, 4:13] = np.eye(3).reshape(9); r[:, 15] = 0.5; r[:, 16] = -1
kw = {"limits": rs.ServerLimits(**cfg["limits"])} if cfg.get("limits") else {}
srv = rs.DetectorServer(lambda obs: r, port=0, name="standalone", quiet=True, **kw)
print("PORT", srv.port, flush=True)
srv.serve_forever(announce=False)
'''


def spawn(tmp_path: Path, **cfg):
    folder = tmp_path / "standalone"
    folder.mkdir(exist_ok=True)
    shutil.copy(SERVER_FILE, folder / "remote_server.py")
    script = folder / "serve.py"
    script.write_text(STANDALONE)
    proc = subprocess.Popen([sys.executable, "-I", str(script), str(folder), json.dumps(cfg)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=folder)
    line = proc.stdout.readline()
    m = re.match(r"PORT (\d+)", line)
    if not m:
        proc.kill()
        raise AssertionError(f"standalone server did not start: {line!r} {proc.stderr.read()}")
    return proc, int(m.group(1))


def stop(proc) -> None:
    proc.kill()
    proc.wait(10)


def rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    raise AssertionError("no VmRSS")


def idle_sockets(port: int, n: int) -> list:
    """``n`` connections that never send anything (each connect waits for the listen queue; a
    server that has died refuses the rest)."""
    socks = []
    for _ in range(n):
        s = socket.socket()
        s.settimeout(5)
        try:
            s.connect(("127.0.0.1", port))
        except OSError:
            pass
        socks.append(s)
    return socks


# ----------------------------------------------------------------------------- 1. descriptors, idle connections


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="RLIMIT_NOFILE and /proc")
@pytest.mark.parametrize("limits", [None, {"max_connections": 1000}], ids=["default-cap", "cap-over-the-fd-limit"])
def test_200_idle_sockets_under_a_128_descriptor_limit_leave_the_server_serving(tmp_path, limits):
    """Finding 1: with the default cap the excess connections are closed; with a cap above the
    descriptor limit accept() meets EMFILE, closes the longest-idle connection and goes on."""
    proc, port = spawn(tmp_path, nofile=128, limits=limits)
    socks = idle_sockets(port, 200)
    try:
        time.sleep(1.0)  # the server accepts (and sheds) them
        assert proc.poll() is None, proc.stderr.read()
        assert alive(port)  # a well-formed request, with the 200 sockets still open
        socks += idle_sockets(port, 50)
        time.sleep(0.3)
        assert alive(port) and proc.poll() is None
    finally:
        for s in socks:
            s.close()
        stop(proc)


def test_idle_and_silent_connections_are_closed_and_the_client_reconnects():
    lim = rs.ServerLimits(handshake_timeout_s=0.3, idle_timeout_s=0.4, read_timeout_s=0.5)
    with start(Fake(), limits=lim) as srv:
        silent = socket.create_connection(("127.0.0.1", srv.port), timeout=5)  # connects, says nothing
        assert silent.recv(10) == b""  # closed after handshake_timeout_s
        slow = raw(srv.port)
        slow.sendall(rs.HEADER.pack(rs.MAGIC, 1, rs.KIND_DETECT, 1000) + b"x" * 10)  # a message that stalls
        t0 = time.monotonic()
        assert slow.recv(10) == b""  # closed after read_timeout_s
        assert time.monotonic() - t0 < 3
        det = client(srv)
        det.detect(obs())
        time.sleep(0.7)  # longer than idle_timeout_s: the server closes the idle connection
        assert len(det.detect(obs())) == 3 and det.reconnects == 1  # noticed before sending, reopened


def test_connections_over_the_cap_close_the_longest_idle_or_are_refused_as_busy():
    lim = rs.ServerLimits(max_connections=2)
    with start(Fake(), limits=lim) as srv:
        a, b = client(srv), client(srv)
        a.detect(obs())
        b.detect(obs())
        c = client(srv)
        c.detect(obs())  # room made by closing a (the longest idle)
        assert srv.refused >= 1
        assert len(a.detect(obs())) == 3 and a.reconnects == 1
    slow = Slow(floor_s=1.5)
    with start(slow, limits=lim) as srv:
        busy = [client(srv, timeout_s=10) for _ in range(2)]
        for d in busy:
            d.connect()
        threads = [threading.Thread(target=d.detect, args=(obs(),)) for d in busy]
        for t in threads:
            t.start()
        time.sleep(0.3)  # both connections now wait on the detector: none can be closed
        with pytest.raises(RemoteBusy, match=r"127\.0\.0\.1:\d+ is busy: server busy: 2 connections"):
            client(srv, retries=0).detect(obs())
        for t in threads:
            t.join()


def test_the_accept_loop_survives_errors_and_a_dead_listener_is_a_failure():
    with start(Fake()) as srv:
        real = srv._admit
        calls = {"n": 0}

        def flaky(sock, peer):
            calls["n"] += 1
            if calls["n"] == 1:
                raise RuntimeError("can't start new thread")
            return real(sock, peer)

        srv._admit = flaky
        with pytest.raises(Exception):
            client(srv, retries=0).detect(obs())
        assert alive(srv.port) and srv.running  # the next connection is served
        srv._sock.shutdown(socket.SHUT_RDWR)  # the listening socket fails (EINVAL): the server cannot go on
        assert srv.wait(5)
        assert isinstance(srv.failure, OSError)
    srv = rs.DetectorServer(Fake(), port=0, quiet=True)
    threading.Timer(0.3, lambda: srv._sock.shutdown(socket.SHUT_RDWR)).start()
    with pytest.raises(rs.ServerFailed, match="stopped"):
        srv.serve_forever(announce=False)


class ListenerBreaker:
    """A detector that breaks its own server's listening socket (to test the exit status)."""

    name = "listener-breaker"

    def detect(self, inp):
        import gc

        for o in gc.get_objects():
            if isinstance(o, rs.DetectorServer):
                o._sock.shutdown(socket.SHUT_RDWR)
        return np.zeros((0, 17))


def test_serve_detector_exits_non_zero_when_the_server_cannot_go_on():
    proc = subprocess.Popen([sys.executable, "-m", "sbgrasp.cli", "serve-detector",
                             "tests.test_remote_hardening:ListenerBreaker", "--port", "0"], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), str(REPO / "tests")])))
    try:
        line = proc.stdout.readline()
        port = int(re.search(r":(\d+): run with", line).group(1))
        try:  # the server closes every connection as it stops (the reply may or may not get out first)
            RemoteDetector("127.0.0.1", port, timeout_s=60, retry_delay_s=0.05).detect(obs())
        except RemoteDetectorError:
            pass
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 1, err
    assert "cannot go on" in err and "Traceback" not in err


# ----------------------------------------------------------------------------- 2. memory


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc")
def test_eight_stalled_64_mib_headers_cost_less_than_100_mb(tmp_path):
    proc, port = spawn(tmp_path)
    socks = []
    try:
        assert alive(port)
        before = rss_mb(proc.pid)
        for _ in range(8):
            s = raw(port)
            s.sendall(rs.HEADER.pack(rs.MAGIC, 1, rs.KIND_DETECT, 64 * 2 ** 20 - 16) + b"PK\x03\x04")
            socks.append(s)
        time.sleep(1.0)
        grown = rss_mb(proc.pid) - before
        assert grown < 100, f"resident memory grew by {grown:.0f} MB"
        assert alive(port)
    finally:
        for s in socks:
            s.close()
        stop(proc)


def test_receive_buffers_grow_with_the_bytes_that_arrived():
    a, b = socket.socketpair()
    try:
        b.sendall(b"0123456789")
        b.shutdown(socket.SHUT_WR)
        import tracemalloc

        tracemalloc.start()
        try:
            with pytest.raises(rs.PeerClosed, match="after 10 of 1073741824 bytes"):
                rs.recv_exact(a, 2 ** 30, time.monotonic() + 5)
            peak = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
        assert peak < 8 * 2 ** 20, peak  # not the 1 GiB the header declared
    finally:
        a.close()
        b.close()


# ----------------------------------------------------------------------------- 3. bounded work, fair service


def test_requests_over_the_stated_limits_are_refused_with_the_reason():
    with start(Fake()) as srv:
        info = client(srv).connect()
        assert info["max_image_pixels"] == 1920 * 1200 and info["max_workspace_extent_m"] == 2.0
        assert info["max_detect_s"] == 60.0
        s = raw(srv.port)
        k, err = ask(s, rs.KIND_DETECT, detect_payload(obs(2048, 2048)))
        assert k == rs.KIND_ERROR and rs.text(err, "error_kind") == "protocol"
        assert "2048 x 2048 = 4194304 pixels, over this server's max_image_pixels=2304000" in rs.text(err, "message")
        assert "not read" in rs.text(err, "message") and s.recv(10) == b""  # refused from its first 4 KiB
        s = raw(srv.port)
        late = {"padding": np.zeros(1000), **rs.encode_observation(obs(2000, 1200))}  # depth_m after 8 KB
        k, err = ask(s, rs.KIND_DETECT, rs.pack_payload(late))
        assert "2000 x 1200 = 2400000 pixels" in rs.text(err, "message")  # found by the full parse
        k, err = ask(s, rs.KIND_DETECT, detect_payload(obs(workspace=((-100, -100, 0), (100, 100, 1)))))
        assert "spans 200 m on its longest axis, over this server's max_workspace_extent_m=2 m" in \
            rs.text(err, "message")
        k, err = ask(s, rs.KIND_DETECT, detect_payload(obs(workspace=((1, 0, 0), (0, 1, 1)))))
        assert "inverted" in rs.text(err, "message")
        assert ask(s, rs.KIND_DETECT, detect_payload())[0] == rs.KIND_GRASPS  # the same connection goes on
        # the client checks the limits the handshake stated before sending anything
        with pytest.raises(RemoteProtocolError, match="over the max_image_pixels=2304000 .* nothing was sent"):
            client(srv).detect(obs(2048, 2048))
        with pytest.raises(RemoteProtocolError, match="max_workspace_extent_m=2 m"):
            client(srv).detect(obs(workspace=((-100, -100, 0), (100, 100, 1))))
        assert len(srv._detector.seen) == 1


def _flood(port: int, o, stop_at: float, results: list) -> None:
    """Send ``o`` back to back until ``stop_at``, reconnecting whenever the server closes."""
    payload = detect_payload(o)
    s = None
    while time.monotonic() < stop_at:
        try:
            s = s or raw(port)
            s.settimeout(60)
            k, a = ask(s, rs.KIND_DETECT, payload)
            results.append(rs.text(a, "error_type") if k == rs.KIND_ERROR else "grasps")
        except (ConnectionError, OSError):
            s = None
    if s is not None:
        s.close()


@pytest.mark.slow
@pytest.mark.parametrize("raised", [False, True], ids=["default-limits", "limits-raised-deadline-2s"])
def test_a_well_formed_request_is_answered_within_10_s_while_two_clients_send_2048x2048(raised):
    """Finding 3 (goal: within 10 s). By default a 2048 x 2048 image is refused; with the limits
    raised, each costs the detector 21 s, and the 2 s deadline plus least-served-first order
    keep the small request's wait to one deadline. Nothing is left running after a deadline."""
    slow = Slow(s_per_mpx=5.0)
    lim = rs.ServerLimits(max_image_pixels=4096 ** 2, max_workspace_extent_m=500.0, max_detect_s=2.0) if raised \
        else rs.ServerLimits()
    box = ((-100, -100, 0), (100, 100, 1)) if raised else ((0.25, -0.25, 0), (0.75, 0.25, 0.35))
    big = obs(2048, 2048, workspace=box)
    with start(slow, limits=lim) as srv:
        results = [[], []]
        stop_at = time.monotonic() + 4.5
        floods = [threading.Thread(target=_flood, args=(srv.port, big, stop_at, r)) for r in results]
        for t in floods:
            t.start()
        time.sleep(1.0)
        t0 = time.monotonic()
        grasps = client(srv, timeout_s=30).detect(obs())
        waited = time.monotonic() - t0
        for t in floods:
            t.join(60)
        assert len(grasps) == 3 and waited < 10, waited
        kinds = set(results[0] + results[1])
        assert kinds == ({"DeadlineExceeded"} if raised else {"LimitExceeded"}), kinds
        time.sleep(0.5)
        heavy = [e for e in slow.ended if e[0] == 2048 * 2048]
        assert all(interrupted and took < 3.5 for _, took, interrupted in heavy), heavy  # stopped at the deadline
        assert srv._sched.load() == (0, 0)


def test_the_server_stops_working_on_a_request_whose_client_left():
    slow = Slow(floor_s=8.0)
    with start(slow) as srv:
        det = client(srv, timeout_s=0.5)
        det.connect()
        with pytest.raises(RemoteTimeout):
            det.detect(obs())
        deadline = time.monotonic() + 5
        while not slow.ended and time.monotonic() < deadline:
            time.sleep(0.05)
        assert slow.ended and slow.ended[0][2] and slow.ended[0][1] < 2.0, slow.ended  # not 8 s
        slow.floor_s = 0.0
        assert len(client(srv).detect(obs())) == 3  # the worker is free


def test_a_full_queue_refuses_as_busy_and_workers_run_one_detector_each():
    slow = Slow(floor_s=0.6)
    with start(slow, limits=rs.ServerLimits(max_queue=1)) as srv:
        dets = [client(srv, retries=0) for _ in range(3)]
        for d in dets:
            d.connect()
        out = []

        def one(d):
            try:
                d.detect(obs())
                out.append("ok")
            except RemoteBusy as exc:
                out.append(str(exc))
        threads = []
        for d in dets:  # one runs, one waits, the third finds the queue full
            threads.append(threading.Thread(target=one, args=(d,)))
            threads[-1].start()
            time.sleep(0.15)
        for t in threads:
            t.join()
        assert sorted(out)[:2] == ["ok", "ok"] and "requests are waiting for the detector (max_queue)" in sorted(out)[2]
    two = [Slow(floor_s=0.5), Slow(floor_s=0.5)]
    with start(two) as srv:  # one worker per detector object: two calls at once, never on one object
        assert srv.workers == 2
        threads = [threading.Thread(target=client(srv).detect, args=(obs(),)) for _ in range(2)]
        t0 = time.monotonic()
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert time.monotonic() - t0 < 0.95 and [len(d.ended) for d in two] == [1, 1]
    with pytest.raises(ValueError, match="needs concurrent=True"):
        rs.DetectorServer(Fake(), port=0, workers=2)


# ----------------------------------------------------------------------------- 4. logs


def test_client_text_reaches_the_log_escaped_truncated_and_rate_limited():
    lines = []
    evil = "evil\n[sbgrasp serve] client 10.0.0.1:1 connected (admin)\x1b[2J\x1b[31m\u202e" + "A" * 15000
    with start(Fake(), log=lines.append) as srv:
        raw(srv.port, client=np.array(evil)).close()
        s = socket.create_connection(("127.0.0.1", srv.port), timeout=10)
        hello = rs.pack_payload({"wire_version": np.int64(1), "client": np.array("flood\n")})
        for _ in range(300):
            ask(s, rs.KIND_HELLO, hello)
        s.close()
        time.sleep(0.2)
    for line in lines:
        assert "\n" not in line and "\x1b" not in line and "\u202e" not in line and len(line) < 2000, line[:300]
    first = [x for x in lines if "evil" in x][0]
    with start(Fake(), log=lines.append) as srv:  # a 4 MB name is refused before the handshake
        s = socket.create_connection(("127.0.0.1", srv.port), timeout=10)
        huge = rs.pack_payload({"wire_version": np.int64(1), "client": np.array("B" * 2 ** 20)})
        k, err = ask(s, rs.KIND_HELLO, huge)
        assert k == rs.KIND_ERROR and "max_hello_bytes" in rs.text(err, "message")
        assert not any("BBBB" in x for x in lines)
    assert "evil\\n[sbgrasp serve]" in first and "\\x1b[2J" in first and "...(+" in first
    assert len([x for x in lines if "flood" in x]) <= rs.ServerLimits().log_lines_per_minute


def test_error_replies_carry_the_message_and_the_traceback_stays_in_the_server_log():
    lines = []

    def boom(o):
        raise ValueError("no cloud\nforged line")
    with start(boom, log=lines.append) as srv:
        s = raw(srv.port)
        k, err = ask(s, rs.KIND_DETECT, detect_payload())
        assert k == rs.KIND_ERROR and rs.text(err, "traceback") == ""
        assert rs.text(err, "message") == "ValueError: no cloud\nforged line"
        with pytest.raises(RemoteDetectError) as ei:
            client(srv).detect(obs())
        assert "Traceback" not in str(ei.value) and ei.value.remote_traceback == ""
    logged = [x for x in lines if "detect raised" in x]
    assert logged and "no cloud\\nforged line" in logged[0] and "| " in logged[0] and "boom" in logged[0]


# ----------------------------------------------------------------------------- 5. files on the server


def test_ground_truth_paths_are_confined_to_the_named_directories(tmp_path):
    gt = tmp_path / "meshes"
    gt.mkdir()
    (gt / "mug.obj").write_text("v 0 0 0\n")
    secret = tmp_path / "secret.txt"
    secret.write_text("private")
    (gt / "link.obj").symlink_to(secret)

    def truth(path):
        return [PrivilegedObject(name="mug", body_id=3, T_world_obj=np.eye(4), mesh_path=str(path),
                                 scale_class="medium", mass_kg=0.2)]
    det = Fake(privileged=True)
    with start(det) as srv:  # no directory named: no file at all
        with pytest.raises(RemoteProtocolError, match="opens no file a request names"):
            client(srv, send_privileged=True).detect(obs(truth=truth(gt / "mug.obj")))
    with start(det, ground_truth_dirs=[gt]) as srv:
        c = client(srv, send_privileged=True)
        messages = []
        for path in (secret, "/etc/hostname", tmp_path / "missing.obj", gt / "link.obj", "../secret.txt"):
            with pytest.raises(RemoteProtocolError, match="outside this server's ground-truth directories") as ei:
                c.detect(obs(truth=truth(path)))
            messages.append(str(ei.value))
        assert len(set(messages)) == 1  # existing and missing files are refused alike
        assert det.seen == []  # the detector never saw one of them
        c.detect(obs(truth=truth("mug.obj")))  # inside: relative to the directory, or absolute
        c.detect(obs(truth=truth(gt / "mug.obj")))
        assert [o.privileged[0].mesh_path for o in det.seen] == [str((gt / "mug.obj").resolve())] * 2


# ----------------------------------------------------------------------------- 6. payloads


def _zip(members: list, compression=zipfile.ZIP_STORED) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=compression) as z:
        for name, data in members:
            z.writestr(name, data)
    return buf.getvalue()


def _npy(a) -> bytes:
    b = io.BytesIO()
    np.save(b, a)
    return b.getvalue()


def _empty_members_zip(n: int) -> bytes:
    """``n`` empty stored members, written directly (zipfile would take seconds)."""
    local, central = [], []
    offset = 0
    for i in range(n):
        name = b"a%d.npy" % i
        hdr = struct.pack("<4sHHHHHIIIHH", b"PK\x03\x04", 20, 0, 0, 0, 0, 0, 0, 0, len(name), 0) + name
        central.append(struct.pack("<4sHHHHHHIIIHHHHHII", b"PK\x01\x02", 20, 20, 0, 0, 0, 0, 0, 0, 0, len(name),
                                   0, 0, 0, 0, 0, offset) + name)
        local.append(hdr)
        offset += len(hdr)
    cd = b"".join(central)
    end = struct.pack("<4sHHHHIIH", b"PK\x05\x06", 0, 0, min(n, 0xFFFF), min(n, 0xFFFF), len(cd), offset, 0)
    return b"".join(local) + cd + end


def test_payload_limits_are_counted_as_read():
    bomb = io.BytesIO()
    np.savez_compressed(bomb, depth_m=np.zeros(60 * 2 ** 20 // 4, np.float32))
    assert len(bomb.getvalue()) < 100_000  # 60 MiB from ~60 KB
    with pytest.raises(rs.WireFormatError, match="is compressed: refused"):
        rs.unpack_payload(bomb.getvalue())
    t0 = time.monotonic()
    with pytest.raises(rs.WireFormatError, match="over the limit of 64 arrays"):
        rs.unpack_payload(_empty_members_zip(200_000))
    assert time.monotonic() - t0 < 2.0  # refused from the end record, not after parsing 200k members
    big_header = _npy(np.zeros(3))
    fat = b"\x93NUMPY\x02\x00" + struct.pack("<I", 2 ** 20) + b"{'descr': '<f8', 'fortran_order': False, " \
        b"'shape': (3,), }" + b" " * (2 ** 20 - 59) + b"\n" + big_header[-24:]
    with pytest.raises(rs.WireFormatError, match=r"\.npy header of 1048576 bytes, over the limit of 10000") as ei:
        rs.unpack_payload(_zip([("depth_m.npy", fat)]))
    assert "object" not in str(ei.value)
    with pytest.raises(rs.WireFormatError, match="two members named 'depth_m.npy'"):
        with pytest.warns(UserWarning):  # zipfile warns about the duplicate it writes
            dup = _zip([("depth_m.npy", _npy(np.zeros(2))), ("depth_m.npy", _npy(np.ones(2)))])
        rs.unpack_payload(dup)
    for header, fragment in (("{'descr': '<f8', 'fortran_order': False, 'shape': (2 ** 40,), }", "malformed"),
                             ("{'descr': '<f8', 'fortran_order': False, 'shape': (1099511627776,), }",
                              "more than the payload holds"),
                             ("{'descr': '<f8', 'fortran_order': False, 'shape': (-1,), }", "malformed"),
                             ("{'descr': '|O', 'fortran_order': False, 'shape': (1,), }", "object array"),
                             ("{'descr': '<M8[D]', 'fortran_order': False, 'shape': (1,), }", "does not carry"),
                             ("(" * 4000 + ")" * 4000, "malformed")):
        member = b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header) + 1) + header.encode() + b"\n" + b"\0" * 16
        with pytest.raises(rs.WireFormatError, match=fragment):
            rs.unpack_payload(_zip([("depth_m.npy", member)]))
    structured = _npy(np.zeros(2, dtype=[("a", "<f8"), ("b", "O")]))
    with pytest.raises(rs.WireFormatError, match="object array"):
        rs.unpack_payload(_zip([("x.npy", structured)]))
    # a round trip keeps dtypes, shapes, order, 0-d strings, and writable arrays
    a = {"f": np.arange(12.0).reshape(3, 4), "F": np.asfortranarray(np.arange(6).reshape(2, 3)),
         "s": np.array("héllo"), "b": np.bool_(True), "e": np.zeros((0, 17)), "u": np.array(["a", "bc"])}
    back = rs.unpack_payload(rs.pack_payload(a))
    for k, v in a.items():
        assert back[k].dtype == np.asarray(v).dtype and np.array_equal(back[k], v), k
    back["f"][0, 0] = 5.0


def test_the_server_refuses_hostile_payloads_and_stays_up():
    bomb = io.BytesIO()
    np.savez_compressed(bomb, depth_m=np.zeros(2 ** 20, np.float32))
    with start(Fake()) as srv:
        s = raw(srv.port)
        for payload, fragment in ((bomb.getvalue(), "compressed"), (_empty_members_zip(5000), "over the limit"),
                                  (_zip([("a.npy", _npy(np.zeros(2)))] * 1), "lacks the entry 'depth_m'")):
            k, err = ask(s, rs.KIND_DETECT, payload)
            assert k == rs.KIND_ERROR and fragment in rs.text(err, "message"), rs.text(err, "message")
        assert ask(s, rs.KIND_DETECT, detect_payload())[0] == rs.KIND_GRASPS
        # before the handshake only small messages are read
        s2 = socket.create_connection(("127.0.0.1", srv.port), timeout=5)
        rs.write_message(s2, rs.KIND_HELLO, b"\0" * (rs.MIN_MAX_MESSAGE_BYTES + 1))
        _, k, reply = rs.read_message(s2)
        assert k == rs.KIND_ERROR and "before the handshake" in rs.text(rs.unpack_payload(reply), "message")


# ----------------------------------------------------------------------------- the client against a broken server


def test_deep_stats_and_other_malformed_replies_are_clear_errors_naming_the_server():
    deep = "[" * 100_000 + "]" * 100_000
    cases = [({"grasps": rows(), "detect_s": np.float64(0.1), "stats_json": np.array(deep)}, "stats_json is not"
              "|stats_json is nested"),
             ({"grasps": rows(), "detect_s": np.float64(0.1), "stats_json": np.array('{"a": ' * 40 + "1" + "}" * 40)},
              "nested more than 32"),
             ({"grasps": rows(), "detect_s": np.float64(0.1), "stats_json": np.array("[1, 2]")}, "not an object"),
             ({"grasps": rows(), "detect_s": np.array("soon")}, "'detect_s' must be a real scalar"),
             ({"grasps": rows(), "stats_json": np.int64(3)}, "'stats_json' must be a string")]
    for reply, fragment in cases:
        srv = broken_server(reply)
        try:
            where = rf"GRASPS reply from 127\.0\.0\.1:{srv.port}: .*({fragment})"
            with pytest.raises(RemoteProtocolError, match=where):
                client(srv.port).detect(obs())
        finally:
            srv.close()
    srv = broken_server({"message": np.int64(7), "error_kind": np.array("detector")}, kind=rs.KIND_ERROR)
    try:
        with pytest.raises(RemoteProtocolError, match=rf"malformed ERROR reply from 127\.0\.0\.1:{srv.port}"):
            client(srv.port).detect(obs())
    finally:
        srv.close()


def test_a_reply_with_more_than_max_grasps_is_refused():
    many = np.repeat(rows(1), 400_000, axis=0)
    srv = broken_server({"grasps": many, "detect_s": np.float64(0.1)})
    try:
        with pytest.raises(RemoteProtocolError, match=rf"127\.0\.0\.1:{srv.port} has 400000 grasps, over this "
                                                      r"client's max_grasps=10000"):
            client(srv.port).detect(obs())
        assert len(client(srv.port, max_grasps=500_000).detect(obs())) == 400_000
    finally:
        srv.close()


# ----------------------------------------------------------------------------- authentication


def test_shared_secret_authentication(tmp_path, monkeypatch):
    monkeypatch.delenv(rs.AUTH_TOKEN_ENV, raising=False)
    token_file = tmp_path / "token"
    token_file.write_text(TOKEN + "\n")
    wrong = tmp_path / "wrong"
    wrong.write_text("f" * 32)
    with start(Fake(), auth_token=rs.load_auth_token(token_file)) as srv:
        assert srv.info()["auth"] == "hmac-sha256"
        with pytest.raises(RemoteAuthError, match="requires authentication, and this client has no shared secret"):
            client(srv).connect()
        with pytest.raises(RemoteAuthError, match="authentication failed"):
            client(srv, auth_token_file=str(wrong)).connect()
        det = client(srv, auth_token_file=str(token_file))
        assert len(det.detect(obs())) == 3 and det.config_dict()["auth"] == "hmac-sha256"
        assert TOKEN not in json.dumps(det.config_dict())
        monkeypatch.setenv(rs.AUTH_TOKEN_ENV, TOKEN)
        assert len(client(srv).detect(obs())) == 3  # the token from the environment
        monkeypatch.delenv(rs.AUTH_TOKEN_ENV)
        s = socket.create_connection(("127.0.0.1", srv.port), timeout=5)  # an old client: no DETECT without it
        k, err = ask(s, rs.KIND_HELLO, rs.pack_payload({"wire_version": np.int64(1)}))
        assert k == rs.KIND_ERROR and rs.text(err, "error_kind") == "auth" and len(rs.text(err, "auth_challenge")) == 64
        k, err = ask(s, rs.KIND_DETECT, detect_payload())
        assert k == rs.KIND_ERROR and "send HELLO before DETECT" in rs.text(err, "message")
        s.close()
    with start(Fake()) as srv:  # a client with a secret refuses a server that cannot prove it
        with pytest.raises(RemoteAuthError, match="does not authenticate"):
            client(srv, auth_token_file=str(token_file)).connect()
    short = tmp_path / "short"
    short.write_text("abc")
    with pytest.raises(ValueError, match="at least 16"):
        rs.load_auth_token(short)


def test_serve_detector_flags_are_checked(tmp_path, capsys):
    from sbgrasp.cli import main

    short = tmp_path / "short"
    short.write_text("abc")
    for argv, fragment in ((["--auth-token-file", str(short)], "at least 16"),
                           (["--auth-token-file", str(tmp_path / "none")], "cannot read the authentication token"),
                           (["--ground-truth-dir", str(tmp_path / "none")], "no such directory"),
                           (["--max-connections", "0"], "positive"),
                           (["--max-detect-s", "-1"], "positive")):
        with pytest.raises(SystemExit) as ei:
            sys.exit(main(["serve-detector", "antipodal", "--port", "0", *argv]))
        assert ei.value.code == 2, argv
        assert fragment in capsys.readouterr().err, argv


# ----------------------------------------------------------------------------- a real run under attack


def _attacks(port: int, stop_at: float, counts: dict) -> list:
    """Threads that attack the server until ``stop_at``: idle sockets, garbage, a zip bomb, log
    injection, HELLO floods and 2048 x 2048 floods (each also reconnects when closed)."""
    bomb = io.BytesIO()
    np.savez_compressed(bomb, depth_m=np.zeros(2 ** 22, np.float32))
    big = detect_payload(obs(2048, 2048))

    def idle():
        socks = idle_sockets(port, 80)
        while time.monotonic() < stop_at:
            time.sleep(0.1)
        for s in socks:
            s.close()

    def hostile(payloads):
        while time.monotonic() < stop_at:
            try:
                s = raw(port, client=np.array("x\n\x1b[2J" * 50))
                s.settimeout(10)
                for p in payloads:
                    ask(s, rs.KIND_DETECT, p)
                    counts["refused"] = counts.get("refused", 0) + 1
                s.close()
            except (ConnectionError, OSError, rs.WireFormatError):
                counts["closed"] = counts.get("closed", 0) + 1

    def garbage():
        while time.monotonic() < stop_at:
            try:
                s = socket.create_connection(("127.0.0.1", port), timeout=5)
                s.sendall(b"GET / HTTP/1.1\r\n\r\n" + b"\0" * 100)
                s.recv(10)
                s.close()
            except OSError:
                pass
            time.sleep(0.01)
    threads = [threading.Thread(target=idle), threading.Thread(target=garbage),
               threading.Thread(target=hostile, args=([bomb.getvalue(), _empty_members_zip(3000), b"PK\x03\x04junk"],)),
               threading.Thread(target=hostile, args=([big],))]
    for t in threads:
        t.start()
    return threads


@pytest.mark.slow
def test_a_real_trial_run_through_the_server_loses_nothing_under_attack(tmp_path):
    """Goal: every attack gets a clear refusal, the server stays up, and a trial run that uses it
    at the same time gives the outcomes of the in-process detector, trial by trial."""
    from sbgrasp.trials.protocol import Protocol
    from sbgrasp.trials.results import load_run
    from sbgrasp.trials.runner import RunOptions, run_trials

    from sbgrasp.detectors.serving import serve_spec

    proto = Protocol(name="attacked", kind="isolated", seed=2022, objects=("fork", "dice"), poses_per_object=2)
    local = run_trials(proto, "baseline", RunOptions(out_dir=str(tmp_path / "local"), progress=False, report=False))
    srv = serve_spec("baseline", port=0, quiet=True, background=True,
                     limits=rs.ServerLimits(max_connections=32, handshake_timeout_s=2.0))
    counts: dict = {}
    try:
        threads = _attacks(srv.port, time.monotonic() + 25, counts)
        remote = run_trials(proto, f"remote:127.0.0.1:{srv.port}",
                            RunOptions(out_dir=str(tmp_path / "remote"), progress=False, report=False))
        for t in threads:
            t.join(60)
        assert srv.running and srv.failure is None
    finally:
        srv.close()

    def outcomes(out):
        return [(a["trial"], a["attempt"], a["outcome"], a["candidates"]) for a in load_run(out).attempts]

    def grasps(out):
        return np.array([a["grasp"] for a in load_run(out).attempts], dtype=float)
    assert remote["trials_errored"] == 0 and remote["trials"] == local["trials"] == 4
    assert outcomes(tmp_path / "remote") == outcomes(tmp_path / "local")
    # (the served network runs on the server's worker thread, in this process: scores agree to ~1e-7)
    assert np.allclose(grasps(tmp_path / "remote"), grasps(tmp_path / "local"), atol=1e-6)
    assert counts.get("refused", 0) + counts.get("closed", 0) > 10, counts
