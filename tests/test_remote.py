"""Detectors served over a socket (sbgrasp.detectors.remote / remote_server): wire format, client, faults."""

from __future__ import annotations

import ast
import dataclasses
import importlib.util
import io
import json
import os
import re
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from remote_fakes import RawServer

from sbgrasp.detectors import remote_server as rs
from sbgrasp.detectors.base import DetectorInput, PrivilegedObject
from sbgrasp.detectors.remote import (
    RemoteDetectError,
    RemoteDetector,
    RemoteDetectorError,
    RemoteProtocolError,
    RemoteTimeout,
    RemoteVersionError,
    load_observation,
    load_remote,
    parse_remote_spec,
    save_observation,
)
from sbgrasp.detectors.serving import serve_spec
from sbgrasp.grasp import GraspFormatError, rotation_from_approach

REPO = Path(__file__).resolve().parents[1]
SERVER_FILE = REPO / "sbgrasp" / "detectors" / "remote_server.py"
CLIENT_FILE = REPO / "sbgrasp" / "detectors" / "remote.py"


# ----------------------------------------------------------------------------- helpers


def synthetic_input(width: int = 320, height: int = 180, trial: int = 3, attempt: int = 1,
                    rgb: bool = False) -> DetectorInput:
    """A ray-cast depth image of a 5 x 4 x 7 cm box on the table, seen by the default camera."""
    from sbgrasp.core.raycast import raycast_boxes
    from sbgrasp.sim.camera import CameraIntrinsics, look_at, workspace_camera_pose

    intr = CameraIntrinsics.d435_640x360().resized(width, height)
    T = look_at(*workspace_camera_pose())
    K = intr.K
    depth, _ = raycast_boxes(K, width, height, T, [((0.5, 0.0, 0.035), (0.025, 0.02, 0.035))])
    extra = {}
    if rgb:
        extra = {"rgb": (np.arange(height * width * 3) % 251).astype(np.uint8).reshape(height, width, 3),
                 "segmentation": np.where(depth < depth.max() - 0.1, 7, -1).astype(np.int32)}
    return DetectorInput(depth_m=depth, intrinsics=K, T_world_cam=T, workspace_min_m=(0.25, -0.25, 0.0),
                         workspace_max_m=(0.75, 0.25, 0.35), trial=trial, attempt=attempt, **extra)


def fake_grasps(trial: int, attempt: int, depth: np.ndarray) -> np.ndarray:
    """Deterministic valid rows that depend on the observation (kept in sync with SERVER_SCRIPT)."""
    rows = np.zeros((3, 17))
    for i in range(3):
        R = rotation_from_approach(np.array([0.0, 0.0, 1.0]), angle=0.3 * i + 0.1 * attempt)
        rows[i, 0] = 0.2 * (i + 1) + 0.01 * trial
        rows[i, 1] = 0.05
        rows[i, 2] = 0.02
        rows[i, 3] = 0.02
        rows[i, 4:13] = R.reshape(9)
        rows[i, 13:16] = (0.01 * i, 0.0, float(np.median(depth[depth > 0])))
        rows[i, 16] = -1
    return rows


class FakeDetector:
    """Records what it receives; answers fake_grasps (or whatever ``reply`` returns)."""

    name = "fake"

    def __init__(self, reply=None, privileged=False):
        self.seen = []
        self.reply = reply
        self.privileged = privileged
        self.last_stats = None

    def detect(self, obs):
        self.seen.append(obs)
        self.last_stats = {"calls": len(self.seen), "trial": obs.trial}
        if self.reply is not None:
            return self.reply(obs)
        return fake_grasps(obs.trial, obs.attempt, obs.depth_m)


def start(detect, **kw):
    kw.setdefault("port", 0)
    kw.setdefault("quiet", True)
    return rs.DetectorServer(detect, **kw).start()


def client(server_or_port, **kw) -> RemoteDetector:
    port = server_or_port if isinstance(server_or_port, int) else server_or_port.port
    kw.setdefault("timeout_s", 10.0)
    kw.setdefault("retry_delay_s", 0.05)
    return RemoteDetector("127.0.0.1", port, **kw)


def hello_reply_payload(**over) -> bytes:
    info = {"wire_version": 1, "name": "raw", "version": "0", "frame": "camera", "camera_convention": "opencv",
            "grasp_format": "graspnet17", "privileged": False, "max_message_bytes": rs.DEFAULT_MAX_MESSAGE_BYTES,
            "server": "raw test server"}
    info.update(over)
    return rs.pack_payload({k: (np.array(v) if isinstance(v, str) else np.bool_(v) if isinstance(v, bool)
                                else np.int64(v)) for k, v in info.items()})


def answer_hello(conn, **over):
    rs.read_message(conn)
    rs.write_message(conn, rs.KIND_HELLO_REPLY, hello_reply_payload(**over))


def raw_client(port: int) -> socket.socket:
    s = socket.create_connection(("127.0.0.1", port), timeout=10)
    return s


def raw_hello(s) -> dict:
    rs.write_message(s, rs.KIND_HELLO, rs.pack_payload({"wire_version": np.int64(1), "client": np.array("raw")}))
    v, kind, payload = rs.read_message(s)
    assert kind == rs.KIND_HELLO_REPLY
    return rs.unpack_payload(payload)


def object_array_npz() -> bytes:
    buf = io.BytesIO()
    np.savez(buf, depth_m=np.array([{"evil": 1}, None], dtype=object))  # a pickled member
    return buf.getvalue()


# a standalone server in a subprocess: remote_server.py copied to a folder, sbgrasp & co. blocked
SERVER_SCRIPT = r'''
import sys, importlib.abc
BLOCK = {"sbgrasp", "torch", "scipy", "open3d", "pybullet", "trimesh", "gymnasium"}
class _Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCK:
            raise ImportError("blocked in this test: " + name)
        return None
sys.meta_path.insert(0, _Block())
sys.path.insert(0, sys.argv[1])
import numpy as np
import remote_server

def rotation_about_z(a):
    # rotation_from_approach((0, 0, 1), a): x = approach = +z, y = (0, 1, 0) turned by a about x
    x = np.array([0.0, 0.0, 1.0]); y0 = np.array([0.0, 1.0, 0.0]); z0 = np.cross(x, y0)
    R0 = np.stack([x, y0, z0], axis=1)
    c, s = np.cos(a), np.sin(a)
    return R0 @ np.array([[1, 0, 0], [0, c, -s], [0, s, c]])

def detect(obs):
    rows = np.zeros((3, 17))
    d = obs.depth_m
    for i in range(3):
        rows[i, 0] = 0.2 * (i + 1) + 0.01 * obs.trial
        rows[i, 1] = 0.05; rows[i, 2] = 0.02; rows[i, 3] = 0.02
        rows[i, 4:13] = rotation_about_z(0.3 * i + 0.1 * obs.attempt).reshape(9)
        rows[i, 13:16] = (0.01 * i, 0.0, float(np.median(d[d > 0])))
        rows[i, 16] = -1
    return rows

srv = remote_server.DetectorServer(detect, port=int(sys.argv[2]), name="standalone-fake", version="7", quiet=True)
blocked = sorted(m for m in sys.modules if m.split(".")[0] in BLOCK)
print("PORT", srv.port, "BLOCKED-LOADED", ",".join(blocked) or "none", flush=True)
srv.serve_forever(announce=False)
'''


def spawn_standalone(tmp_path: Path, port: int = 0, python: str = sys.executable):
    folder = tmp_path / "standalone"
    folder.mkdir(exist_ok=True)
    shutil.copy(SERVER_FILE, folder / "remote_server.py")
    script = folder / "serve_fake.py"
    script.write_text(SERVER_SCRIPT)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH",)}
    proc = subprocess.Popen([python, "-I", str(script), str(folder), str(port)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=folder, env=env)
    line = proc.stdout.readline()
    m = re.match(r"PORT (\d+) BLOCKED-LOADED (\S+)", line)
    if not m:
        proc.kill()
        raise AssertionError(f"standalone server did not start: {line!r} {proc.stderr.read()}")
    return proc, int(m.group(1)), m.group(2)


# ----------------------------------------------------------------------------- specs


def test_parse_remote_spec():
    assert parse_remote_spec("remote:127.0.0.1:5757") == ("127.0.0.1", 5757)
    assert parse_remote_spec("remote:gpu-box.lan:1") == ("gpu-box.lan", 1)
    assert parse_remote_spec("remote:[::1]:8080") == ("::1", 8080)
    for bad, msg in [("antipodal", "remote:HOST:PORT"), ("remote:127.0.0.1", "lacks the port"),
                     ("remote::5757", "lacks the host"), ("remote:host:abc", "not a number"),
                     ("remote:host:0", "outside 1..65535"), ("remote:host:70000", "outside"),
                     ("remote:::1:80", "brackets"), ("remote:[::1]80", "IPv6")]:
        with pytest.raises(ValueError, match=re.escape(msg)):
            parse_remote_spec(bad)


def test_load_remote_options():
    det = load_remote("remote:127.0.0.1:5757", timeout_s=3, retries=2, send_privileged=True)
    assert (det.host, det.port, det.timeout_s, det.retries, det.send_privileged) == ("127.0.0.1", 5757, 3.0, 2, True)
    assert det.name == "remote:127.0.0.1:5757" and det.server_info is None  # lazy: nothing connected
    with pytest.raises(ValueError, match="unknown option.*colour"):
        load_remote("remote:127.0.0.1:5757", colour="red")


# ----------------------------------------------------------------------------- round trips


def test_round_trip_carries_the_observation_and_the_grasps():
    fake = FakeDetector()
    inp = synthetic_input(rgb=True)
    with start(fake, name="fake", version="3") as srv:
        det = client(srv)
        got = det.detect(inp)
    want = fake_grasps(inp.trial, inp.attempt, inp.depth_m)
    assert np.array_equal(got, want[np.argsort(-want[:, 0], kind="stable")])  # validated, score-sorted
    obs = fake.seen[0]
    assert obs.depth_m.dtype == np.float32 and np.array_equal(obs.depth_m, inp.depth_m)
    assert np.array_equal(obs.intrinsics, inp.intrinsics) and np.array_equal(obs.T_world_cam, inp.T_world_cam)
    assert obs.workspace_min_m == inp.workspace_min_m and obs.workspace_max_m == inp.workspace_max_m
    assert (obs.trial, obs.attempt) == (3, 1)
    assert np.array_equal(obs.rgb, inp.rgb) and np.array_equal(obs.segmentation, inp.segmentation)
    assert obs.privileged == [] and not obs.has_privileged  # no ground truth for a non-privileged detector
    assert obs["depth_m"] is obs.depth_m  # dict-style access too
    assert np.array_equal(obs.point_cloud("world"), inp.point_cloud("world"))
    assert det.last_stats == {"calls": 1, "trial": 3}
    t = det.last_timing
    assert t["server_detect_s"] >= 0 and t["total_s"] >= t["round_trip_s"]


def test_observation_point_cloud_drops_the_invalid_pixels_as_the_harness_does():
    """+inf, nan, 0 and negative depths are no points, in the server's Observation as in DetectorInput."""
    inp = synthetic_input()
    depth = np.array(inp.depth_m, dtype=np.float32)
    depth[0, :5] = np.inf
    depth[1, :5] = np.nan
    depth[2, :5] = -0.1
    depth[3, :5] = 0.0
    obs = rs.Observation(depth, inp.intrinsics, inp.T_world_cam)
    bad = dataclasses.replace(inp, depth_m=depth)
    for frame, stride in (("camera", 1), ("world", 1), ("camera", 3)):
        pts = obs.point_cloud(frame, stride=stride)
        assert np.isfinite(pts).all()
        assert np.array_equal(pts, bad.point_cloud(frame, stride=stride))


def test_round_trip_equals_the_in_process_antipodal_detector():
    from sbgrasp.detectors.registry import CheckedDetector, load_detector

    local = load_detector("antipodal")
    srv = serve_spec("antipodal", port=0, quiet=True, background=True)
    try:
        det = client(srv)
        wrapped = CheckedDetector(det, "remote:127.0.0.1:%d" % srv.port)  # as the registry will wrap it
        assert wrapped.privileged is False and det.server_info["name"] == "antipodal"
        assert det.server_info["inputs"] == []  # a shipped detector asks for the depth image only
        for trial, attempt in ((0, 0), (5, 2)):
            inp = synthetic_input(trial=trial, attempt=attempt)
            a = local.detect(inp)
            b = wrapped.detect(inp)
            assert len(a) > 0
            assert a.dtype == b.dtype and np.array_equal(a, b)
            assert wrapped.last_stats == local.last_stats
    finally:
        srv.close()


def test_handshake_fields_and_config():
    with start(FakeDetector(), name="my-net", version="w-2024") as srv:
        det = client(srv)
        assert det.server_info is None
        info = det.connect()
        assert info == det.server_info
        assert info["name"] == "my-net" and info["version"] == "w-2024"
        assert info["frame"] == "camera" and info["camera_convention"] == "opencv"
        assert info["grasp_format"] == "graspnet17" and info["privileged"] is False
        assert info["wire_version"] == rs.SBGRASP_WIRE_VERSION == 1
        assert info["max_message_bytes"] == rs.DEFAULT_MAX_MESSAGE_BYTES
        assert info["inputs"] == ["rgb", "segmentation"]  # the default: every optional image
        cfg = det.config_dict()
        assert json.loads(json.dumps(cfg)) == cfg
        assert cfg["server"]["name"] == "my-net" and cfg["port"] == srv.port and cfg["timeout_s"] == 10.0
        assert "my-net" in det.describe() and "w-2024" in det.describe()


def test_privileged_ground_truth_only_when_declared_and_allowed(tmp_path):
    meshes = tmp_path / "x"
    meshes.mkdir()
    for n in ("mug", "pen"):
        (meshes / f"{n}.obj").write_text("v 0 0 0\n")
    mug, pen = str((meshes / "mug.obj").resolve()), str((meshes / "pen.obj").resolve())
    truth = [PrivilegedObject(name="mug", body_id=4, T_world_obj=np.diag([1.0, 1.0, 1.0, 1.0]),
                              mesh_path=mug, scale_class="medium", mass_kg=0.3),
             PrivilegedObject(name="pen", body_id=5, T_world_obj=np.eye(4) * 2, mesh_path=pen,
                              scale_class="small", mass_kg=0.01)]
    inp = synthetic_input()
    inp.privileged = truth
    oracle = FakeDetector(privileged=True)
    with start(oracle, ground_truth_dirs=[meshes]) as srv:
        with pytest.raises(RemoteProtocolError, match="privileged.*send_privileged=True"):
            client(srv).privileged
        det = client(srv, send_privileged=True)
        assert det.privileged is True
        det.detect(inp)
    got = oracle.seen[0]
    assert got.has_privileged
    assert [(o.name, o.body_id, o.mesh_path, o.scale_class, o.mass_kg) for o in got.privileged] == \
        [("mug", 4, mug, "medium", 0.3), ("pen", 5, pen, "small", 0.01)]
    assert np.array_equal(got.privileged[1].T_world_obj, np.eye(4) * 2)
    # a non-privileged server gets no ground truth even when the client may send it
    plain = FakeDetector()
    with start(plain, ground_truth_dirs=[meshes]) as srv:
        det = client(srv, send_privileged=True)
        assert det.privileged is False
        det.detect(inp)
    assert plain.seen[0].privileged == [] and not plain.seen[0].has_privileged


def test_the_server_gets_only_the_optional_images_it_asks_for():
    inp = synthetic_input(rgb=True)
    for inputs, has_rgb, has_seg in (((), False, False), (("segmentation",), False, True), ("rgb", True, False)):
        fake = FakeDetector()
        with start(fake, inputs=inputs) as srv:
            det = client(srv)
            det.detect(inp)
        assert (fake.seen[0].rgb is not None, fake.seen[0].segmentation is not None) == (has_rgb, has_seg)
    with pytest.raises(ValueError, match="inputs must be among rgb, segmentation"):
        rs.DetectorServer(FakeDetector(), port=0, inputs=("normals",))


def test_several_clients_and_a_client_that_leaves():
    with start(FakeDetector()) as srv:
        a, b = client(srv), client(srv)
        inp = synthetic_input()
        ga = a.detect(inp)
        a.close()  # a disconnect is fine
        gb = b.detect(inp)
        assert np.array_equal(ga, gb)
        assert np.array_equal(a.detect(inp), ga)  # reconnects
        assert srv.requests == 3


# ----------------------------------------------------------------------------- errors from the detector


def test_detector_exception_is_an_error_reply_and_the_server_keeps_serving():
    def boom(obs):
        if obs.trial == 0:
            raise ValueError("no cloud on trial zero")
        return fake_grasps(obs.trial, obs.attempt, obs.depth_m)

    with start(boom, name="boom") as srv:
        det = client(srv)
        with pytest.raises(RemoteDetectError, match=r"'boom' at 127\.0\.0\.1:\d+ raised ValueError: no cloud") as ei:
            det.detect(synthetic_input(trial=0))
        assert ei.value.remote_type == "ValueError" and ei.value.remote_traceback == ""  # tracebacks stay there
        assert "Traceback" not in str(ei.value) and "remote_server.py" not in str(ei.value)
        assert len(det.detect(synthetic_input(trial=1))) == 3  # same connection, still serving
        assert det.reconnects == 0


def _in_process_message(rows, name):
    from sbgrasp.detectors.registry import CheckedDetector

    class Inner:
        def detect(self, inp):
            return rows

    inner = Inner()
    inner.name = name
    with pytest.raises(GraspFormatError) as ei:
        CheckedDetector(inner, name).detect(synthetic_input())
    return str(ei.value)


def _bad_rows():
    good = fake_grasps(0, 0, np.ones((2, 2)))
    nan = good.copy()
    nan[1, 13] = np.nan
    rot = good.copy()
    rot[0, 4:13] = (np.eye(3) * 1.5).reshape(9)
    mirror = good.copy()
    mirror[2, 4:13] = np.diag([1.0, 1.0, -1.0]).reshape(9)
    wide = good.copy()
    wide[0, 1] = 0.2
    return {"shape": good[:, :16], "nan": nan, "rotation": rot, "reflection": mirror, "width": wide,
            "flat": np.zeros(0)}


@pytest.mark.parametrize("case", ["shape", "nan", "rotation", "reflection", "width", "flat"])
def test_malformed_replies_give_the_in_process_grasp_format_errors(case):
    rows = _bad_rows()[case]
    with start(lambda obs: rows) as srv:
        det = client(srv)
        with pytest.raises(GraspFormatError) as ei:
            det.detect(synthetic_input())
        assert str(ei.value) == _in_process_message(rows, det.name)
        assert str(ei.value).startswith(f"detector 'remote:127.0.0.1:{srv.port}' returned malformed grasps: ")
        assert client(srv).connect()["name"] == "<lambda>"  # the server is unharmed


def test_a_string_array_reply_is_a_grasp_format_error():
    def strings(conn):
        answer_hello(conn)
        rs.read_message(conn)
        rs.write_message(conn, rs.KIND_GRASPS, rs.pack_payload({"grasps": np.array([["a"] * 17])}))
        time.sleep(5)

    raw = RawServer(strings)
    try:
        with pytest.raises(GraspFormatError, match=r"detector 'remote:127\.0\.0\.1:\d+' returned malformed grasps"):
            client(raw.port).detect(synthetic_input(32, 18))
    finally:
        raw.close()


def test_a_non_numeric_reply_is_a_detector_error():
    with start(lambda obs: [[1, 2], [3]]) as srv:  # ragged: no array
        with pytest.raises(RemoteDetectError, match="not a numeric"):
            client(srv).detect(synthetic_input())
    with start(lambda obs: None) as srv:  # None: no grasp, as in-process
        assert client(srv).detect(synthetic_input()).shape == (0, 17)


# ----------------------------------------------------------------------------- sizes


def test_oversized_reply_is_refused_by_the_client_and_it_recovers():
    big = np.tile(fake_grasps(0, 0, np.ones((2, 2)))[:1], (2000, 1))  # 272 kB
    state = {"big": True}
    with start(lambda obs: big if state["big"] else big[:3]) as srv:
        det = client(srv, max_message_bytes=rs.MIN_MAX_MESSAGE_BYTES)
        with pytest.raises(RemoteProtocolError, match=r"reply to DETECT from 127\.0\.0\.1:\d+ is \d+ bytes, over "
                                                      r"this client's max_message_bytes=65536"):
            det.detect(synthetic_input(32, 18))
        state["big"] = False
        assert len(det.detect(synthetic_input(32, 18))) == 3  # a fresh connection


def test_oversized_reply_is_refused_by_the_server():
    big = np.tile(fake_grasps(0, 0, np.ones((2, 2)))[:1], (2000, 1))
    with start(lambda obs: big, max_message_bytes=rs.MIN_MAX_MESSAGE_BYTES) as srv:
        with pytest.raises(RemoteProtocolError, match="2000 grasps.*over the server's max_message_bytes=65536"):
            client(srv).detect(synthetic_input(32, 18))


def test_oversized_request_is_refused_before_sending_and_by_the_server():
    fake = FakeDetector()
    with start(fake, max_message_bytes=rs.MIN_MAX_MESSAGE_BYTES) as srv:
        det = client(srv)
        with pytest.raises(RemoteProtocolError, match=r"over the limit of 65536 bytes.*nothing was sent"):
            det.detect(synthetic_input(320, 180))  # 230 kB of depth; the server said 64 kB
        assert fake.seen == []
        # a client that ignores the limit gets an ERROR reply, then the connection closes
        s = raw_client(srv.port)
        raw_hello(s)
        s.sendall(rs.HEADER.pack(rs.MAGIC, 1, rs.KIND_DETECT, 10 ** 9))
        v, kind, payload = rs.read_message(s)
        err = rs.unpack_payload(payload)
        assert kind == rs.KIND_ERROR and rs.text(err, "error_kind") == "protocol"
        assert "1000000000 bytes is over the limit of 65536" in rs.text(err, "message")
        s.settimeout(5)
        assert s.recv(1) == b""
        s.close()
    with pytest.raises(ValueError, match="at least"):
        rs.DetectorServer(fake, port=0, max_message_bytes=1000)


# ----------------------------------------------------------------------------- timeouts and dead servers


def test_a_server_that_never_answers_times_out_within_timeout_s():
    silent = RawServer(lambda conn: time.sleep(30))
    try:
        det = RemoteDetector("127.0.0.1", silent.port, timeout_s=0.5, retries=3)
        t0 = time.monotonic()
        with pytest.raises(RemoteTimeout, match=r"127\.0\.0\.1:\d+ did not answer within 0\.5 s"):
            det.detect(synthetic_input(32, 18))
        assert time.monotonic() - t0 < 1.5  # a timeout is not retried
    finally:
        silent.close()


def test_a_slow_detector_times_out_and_the_next_attempt_works():
    delay = {"s": 1.2}

    def slow(obs):
        time.sleep(delay["s"])
        return fake_grasps(obs.trial, obs.attempt, obs.depth_m)

    with start(slow, concurrent=True) as srv:
        det = client(srv, timeout_s=0.5)
        det.connect()
        t0 = time.monotonic()
        with pytest.raises(RemoteTimeout):
            det.detect(synthetic_input(32, 18))
        assert 0.4 < time.monotonic() - t0 < 1.5
        delay["s"] = 0.0
        assert len(det.detect(synthetic_input(32, 18))) == 3  # a new connection; the late reply is gone


def test_no_server_is_a_remote_detector_error_naming_the_address():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nothing listens there now
    det = RemoteDetector("127.0.0.1", port, retries=2, retry_delay_s=0.01)
    with pytest.raises(RemoteDetectorError, match=rf"127\.0\.0\.1:{port} is unreachable.*tried 3 time"):
        det.detect(synthetic_input(32, 18))
    assert isinstance(RemoteDetectorError("x"), ConnectionError)


def test_server_killed_then_restarted_on_the_same_port(tmp_path):
    proc, port, blocked = spawn_standalone(tmp_path)
    try:
        assert blocked == "none"
        det = client(port, retries=1)
        inp = synthetic_input()
        first = det.detect(inp)
        assert det.server_info["name"] == "standalone-fake"
        proc.kill()
        proc.wait(10)
        with pytest.raises(RemoteDetectorError, match=rf"127\.0\.0\.1:{port} is unreachable"):
            det.detect(inp)
        proc, port2, _ = spawn_standalone(tmp_path, port=port)
        assert port2 == port
        again = det.detect(inp)
        assert np.array_equal(again, first) and det.reconnects >= 1
        # the same rows as the in-test fake (the standalone script's rotations match rotation_from_approach)
        want = fake_grasps(inp.trial, inp.attempt, inp.depth_m)
        assert np.allclose(again, want[np.argsort(-want[:, 0], kind="stable")], atol=1e-12)
    finally:
        proc.kill()
        proc.wait(10)


def test_a_dropped_connection_is_reopened_and_the_request_resent():
    calls = {"n": 0}

    def flaky(conn):
        answer_hello(conn)
        rs.read_message(conn)
        calls["n"] += 1
        if calls["n"] == 1:
            conn.close()  # drop the first request
            return
        rs.write_message(conn, rs.KIND_GRASPS, rs.pack_payload({"grasps": fake_grasps(0, 0, np.ones((2, 2)))}))
        time.sleep(5)

    raw = RawServer(flaky)
    try:
        assert len(client(raw.port, retries=1).detect(synthetic_input(32, 18))) == 3
        calls["n"] = 0
        with pytest.raises(RemoteDetectorError, match="tried 1 time"):
            client(raw.port, retries=0).detect(synthetic_input(32, 18))
    finally:
        raw.close()


def test_a_restart_between_attempts_needs_no_retry():
    srv = start(FakeDetector(), name="one")
    port = srv.port
    det = client(port, retries=0)
    det.detect(synthetic_input(32, 18))
    srv.close()  # the server drops its clients and goes
    srv = start(FakeDetector(), name="one", port=port)
    try:
        assert len(det.detect(synthetic_input(32, 18))) == 3  # the stale connection is noticed before sending
        srv.close()
        srv = start(FakeDetector(), name="another", port=port)
        with pytest.raises(RemoteProtocolError, match="serves detector 'another'.*not 'one'"):
            det.detect(synthetic_input(32, 18))
    finally:
        srv.close()


# ----------------------------------------------------------------------------- versions and garbage


def test_a_server_of_another_wire_version_is_a_clear_error():
    def v2_header(conn):
        rs.read_message(conn)
        rs.write_message(conn, rs.KIND_HELLO_REPLY, hello_reply_payload(wire_version=2), version=2)

    def v2_payload(conn):
        answer_hello(conn, wire_version=2)

    for handler in (v2_header, v2_payload):
        raw = RawServer(handler)
        try:
            with pytest.raises(RemoteVersionError, match="speaks wire version 2|answered in wire version 2"):
                client(raw.port).detect(synthetic_input(32, 18))
        finally:
            raw.close()


def test_the_server_refuses_a_client_of_another_wire_version():
    with start(FakeDetector()) as srv:
        s = raw_client(srv.port)
        rs.write_message(s, rs.KIND_HELLO, rs.pack_payload({"wire_version": np.int64(2)}), version=2)
        v, kind, payload = rs.read_message(s)
        err = rs.unpack_payload(payload)
        assert v == 1 and kind == rs.KIND_ERROR
        assert "wire version mismatch" in rs.text(err, "message") and rs.text(err, "error_type") == "WireVersionError"
        s.close()
        assert len(client(srv).detect(synthetic_input(32, 18))) == 3


def test_other_frames_and_non_servers_are_refused():
    raw = RawServer(lambda conn: answer_hello(conn, frame="world"))
    try:
        with pytest.raises(RemoteProtocolError, match="frame 'world'"):
            client(raw.port).connect()
    finally:
        raw.close()
    http = RawServer(lambda conn: (conn.recv(100), conn.sendall(b"HTTP/1.1 400 Bad Request\r\n\r\n")))
    try:
        with pytest.raises(RemoteProtocolError, match="not an sbgrasp detector server"):
            client(http.port).connect()
    finally:
        http.close()


def test_garbage_and_out_of_order_messages_leave_the_server_serving():
    with start(FakeDetector()) as srv:
        s = raw_client(srv.port)
        s.sendall(b"GET / HTTP/1.1\r\nHost: x\r\n\r\n")
        try:
            assert s.recv(100) == b""  # closed without a reply
        except ConnectionResetError:
            pass  # (closed with the rest of the request unread)
        s.close()
        s = raw_client(srv.port)
        rs.write_message(s, rs.KIND_DETECT, rs.pack_payload(rs.encode_observation(synthetic_input(32, 18))))
        _, kind, payload = rs.read_message(s)
        assert kind == rs.KIND_ERROR and "HELLO" in rs.text(rs.unpack_payload(payload), "message")
        rs.write_message(s, rs.KIND_HELLO, rs.pack_payload({"wire_version": np.array("one")}))
        _, kind, payload = rs.read_message(s)
        assert kind == rs.KIND_ERROR and "malformed HELLO" in rs.text(rs.unpack_payload(payload), "message")
        raw_hello(s)
        rs.write_message(s, rs.KIND_DETECT, rs.pack_payload({"depth_m": np.zeros((4, 4), np.float32)}))
        _, kind, payload = rs.read_message(s)
        message = rs.text(rs.unpack_payload(payload), "message")
        assert kind == rs.KIND_ERROR and "lacks the entry 'intrinsics'" in message
        s.close()
        assert len(client(srv).detect(synthetic_input(32, 18))) == 3


def test_object_arrays_are_never_unpickled():
    payload = object_array_npz()
    with pytest.raises(rs.WireFormatError, match="object array"):
        rs.unpack_payload(payload)
    with start(FakeDetector()) as srv:  # the server refuses one
        s = raw_client(srv.port)
        raw_hello(s)
        rs.write_message(s, rs.KIND_DETECT, payload)
        _, kind, reply = rs.read_message(s)
        err = rs.unpack_payload(reply)
        assert kind == rs.KIND_ERROR and "object array" in rs.text(err, "message")
        assert rs.text(err, "error_kind") == "protocol"
        s.close()

    def pickling_server(conn):  # and so does the client
        answer_hello(conn)
        rs.read_message(conn)
        rs.write_message(conn, rs.KIND_GRASPS, payload)
        time.sleep(5)

    raw = RawServer(pickling_server)
    try:
        with pytest.raises(RemoteProtocolError, match="object array"):
            client(raw.port).detect(synthetic_input(32, 18))
    finally:
        raw.close()


def test_every_np_load_refuses_pickles():
    for path in (SERVER_FILE, CLIENT_FILE):
        tree = ast.parse(path.read_text())
        loads = [n for n in ast.walk(tree) if isinstance(n, ast.Call) and isinstance(n.func, ast.Attribute)
                 and n.func.attr == "load" and getattr(n.func.value, "id", "") in ("np", "numpy")]
        for call in loads:
            kw = {k.arg: k.value for k in call.keywords}
            assert "allow_pickle" in kw and isinstance(kw["allow_pickle"], ast.Constant) \
                and kw["allow_pickle"].value is False, f"{path.name}:{call.lineno}"
        assert "pickle" not in {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    # payloads are read by the server's own .npz reader (limits counted as read), never by np.load
    assert not [n for n in ast.walk(ast.parse(SERVER_FILE.read_text())) if isinstance(n, ast.Call)
                and getattr(n.func, "attr", "") == "load"]


# ----------------------------------------------------------------------------- safety and independence


def test_binding_beyond_loopback_needs_allow_remote(capsys):
    with pytest.raises(ValueError, match="refusing to listen on 0.0.0.0.*allow_remote=True"):
        rs.DetectorServer(FakeDetector(), host="0.0.0.0", port=0)
    with pytest.raises(ValueError, match="refusing"):
        rs.serve(FakeDetector(), host="0.0.0.0", port=0)
    with pytest.raises(ValueError, match="refusing"):
        serve_spec("antipodal", host="0.0.0.0", port=0)
    srv = rs.serve(FakeDetector(), host="0.0.0.0", port=0, allow_remote=True, quiet=True, background=True)
    try:
        assert "WARNING: listening on 0.0.0.0" in capsys.readouterr().err
        assert len(client(srv).detect(synthetic_input(32, 18))) == 3
    finally:
        srv.close()
    srv = rs.DetectorServer(FakeDetector(), port=0)  # the default binds to loopback only
    try:
        assert srv.host == "127.0.0.1" and srv._sock.getsockname()[0] == "127.0.0.1"
    finally:
        srv.close()


def test_the_server_module_needs_only_the_standard_library_and_numpy(tmp_path):
    tree = ast.parse(SERVER_FILE.read_text(), feature_version=(3, 8))  # no syntax newer than Python 3.8
    mods = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    mods |= {n.module.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
    stdlib = set(getattr(sys, "stdlib_module_names", ())) or {"io", "json", "socket", "struct", "sys"}
    assert mods - {"numpy", "__future__"} <= stdlib, mods
    # annotations are never evaluated (X | Y would fail on 3.8); no match statements, no dataclasses
    assert "from __future__ import annotations" in SERVER_FILE.read_text()
    assert not any(type(n).__name__ == "Match" for n in ast.walk(tree))
    assert "dataclass" not in SERVER_FILE.read_text()
    # and it runs with sbgrasp, torch, scipy, open3d, pybullet made unimportable
    proc, port, blocked = spawn_standalone(tmp_path)
    try:
        assert blocked == "none"
        assert client(port).connect()["name"] == "standalone-fake"
    finally:
        proc.kill()
        proc.wait(10)


@pytest.mark.skipif(not os.environ.get("SBGRASP_TEST_OLD_PYTHON"),
                    reason="set SBGRASP_TEST_OLD_PYTHON to a Python 3.8 + numpy 1.20 interpreter")
def test_the_server_runs_on_python_3_8_and_numpy_1_20(tmp_path):
    python = os.environ["SBGRASP_TEST_OLD_PYTHON"]
    proc, port, blocked = spawn_standalone(tmp_path, python=python)
    try:
        det = client(port)
        inp = synthetic_input(rgb=True)
        want = fake_grasps(inp.trial, inp.attempt, inp.depth_m)
        assert np.allclose(det.detect(inp), want[np.argsort(-want[:, 0], kind="stable")], atol=1e-12)
        assert "python 3.8" in det.server_info["server"]
    finally:
        proc.kill()
        proc.wait(10)


# ----------------------------------------------------------------------------- observation files


def test_observation_files_round_trip(tmp_path):
    inp = synthetic_input(rgb=True, trial=12, attempt=4)
    inp.privileged = [PrivilegedObject(name="mug", body_id=4, T_world_obj=np.eye(4), mesh_path="/m.obj",
                                       scale_class="medium", mass_kg=0.3)]
    p = save_observation(tmp_path / "obs" / "trial0012_attempt04.npz", inp)
    back = load_observation(p)
    assert isinstance(back, DetectorInput)
    for key in ("depth_m", "intrinsics", "T_world_cam", "rgb", "segmentation"):
        assert np.array_equal(getattr(back, key), getattr(inp, key)), key
    assert back.depth_m.dtype == np.float32
    assert (back.trial, back.attempt, back.workspace_min_m, back.workspace_max_m) == \
        (12, 4, inp.workspace_min_m, inp.workspace_max_m)
    assert back.privileged == []  # ground truth only on request
    with_truth = load_observation(save_observation(tmp_path / "truth.npz", inp, include_privileged=True))
    assert [(o.name, o.body_id, o.mass_kg) for o in with_truth.privileged] == [("mug", 4, 0.3)]
    # the file is the DETECT payload: plain numpy can read it, and the light reader too
    with np.load(p, allow_pickle=False) as z:
        assert set(z.files) >= {"wire_version", "depth_m", "intrinsics", "T_world_cam", "trial", "attempt"}
    light = rs.read_observation(p)
    assert light.trial == 12 and np.array_equal(light.depth_m, inp.depth_m)
    # a detector gives the same grasps on the file as on the live input
    from sbgrasp.detectors.registry import load_detector

    det = load_detector("antipodal")
    assert np.array_equal(det.detect(back), det.detect(inp))
    bad = tmp_path / "bad.npz"
    bad.write_bytes(object_array_npz())
    with pytest.raises(rs.WireFormatError, match="bad.npz.*object array"):
        load_observation(bad)


# ----------------------------------------------------------------------------- the example


def _example_module():
    spec = importlib.util.spec_from_file_location("serve_graspnet_style", REPO / "examples" / "serve_graspnet_style.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_graspnet_style_example_serves_valid_top_down_grasps(tmp_path):
    from sbgrasp.grasp import transform_grasp_array, validate_grasp_array

    ex = _example_module()
    inp = synthetic_input()
    g = validate_grasp_array(ex.detect(inp))
    assert len(g) > 0 and np.all(np.diff(g[:, 0]) <= 0)
    world = transform_grasp_array(g, inp.T_world_cam)
    approach = world[:, 4:13].reshape(-1, 3, 3)[:, :, 0]
    assert np.allclose(approach, [0, 0, -1], atol=1e-9)               # straight down
    assert np.allclose(world[:, 15], 0.07, atol=0.005)                # on the box top (7 cm)
    assert np.all(np.abs(world[:, 13:15] - [0.5, 0.0]).max(axis=1) < 0.03)
    assert abs(world[0, 1] - (0.04 + 0.02)) < 0.005                   # across the 4 cm side, 1 cm clearance each
    with rs.serve(ex.detect, port=0, quiet=True, background=True, name="graspnet-style-example") as srv:
        assert np.array_equal(client(srv).detect(inp), g)
    # frame helpers: OpenGL round trip, world round trip, z-approach grippers
    assert np.allclose(ex.from_opengl_camera(ex.from_opengl_camera(g)), g)
    assert np.allclose(ex.from_world_frame(world, inp.T_world_cam), g)
    poses = np.repeat(np.eye(4)[None], 2, axis=0)
    rows = validate_grasp_array(ex.from_z_approach_gripper(poses, np.array([0.03, 0.2]), np.array([0.9, 0.1]),
                                                           base_to_tips_m=0.1))
    assert np.allclose(rows[0, 4:13].reshape(3, 3)[:, 0], [0, 0, 1]) and rows[1, 1] == 0.1
    assert np.allclose(rows[0, 13:16], [0, 0, 0.08])
    f = tmp_path / "o.npz"
    save_observation(f, inp)
    assert ex.main(["--observation", str(f)]) == 0
