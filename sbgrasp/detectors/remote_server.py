"""Serve a grasp detector over a socket: the wire format, and a server that needs nothing but the
Python standard library and numpy (Python >= 3.8, numpy >= 1.20).

This file imports nothing from sbgrasp. Copy it next to your detector, in the detector's own
environment (an old torch, compiled CUDA operators, another machine), and serve it::

    from remote_server import serve

    def detect(obs):      # obs: an Observation (obs.depth_m, obs.intrinsics, ... or obs["depth_m"])
        ...
        return grasps     # (N, 17) GraspNet rows in the camera frame (see GRASPS below)

    serve(detect, port=5757, name="my-detector", version="weights-2024-05")

and run the harness against it with ``--detector remote:127.0.0.1:5757``. An
:class:`Observation` has the attributes of ``sbgrasp.detectors.base.DetectorInput``
(``depth_m``, ``intrinsics``, ``T_world_cam``, ``rgb``, ``segmentation``, ``workspace_min_m``,
``workspace_max_m``, ``privileged``, ``trial``, ``attempt``, ``point_cloud()``), so code written
for an in-process sbgrasp detector runs on it unchanged.

Wire format, version 1 (``SBGRASP_WIRE_VERSION``)
=================================================

Transport: TCP. A client opens a connection and exchanges messages on it, strictly
alternating: it sends one message, the server answers with exactly one. The first message on a
connection must be HELLO. Every message is a 16-byte header followed by a payload::

    offset  size  field
    0       4     magic b"SBGW"
    4       2     wire version, unsigned big-endian (1)
    6       2     message kind, unsigned big-endian (1..5, below)
    8       8     payload length in bytes, unsigned big-endian

The header layout is the same in every wire version, so a peer can always read the version and
answer a mismatch with a clear error. The payload is a ``.npz`` archive as ``numpy.savez``
writes it (a zip of ``.npy`` members, stored uncompressed), read with
``numpy.load(..., allow_pickle=False)``: pickled data is never read, and an archive holding an
object array is refused whoever sends it. Strings are 0-d unicode arrays (dtype ``<U``), flags
0-d bool, ids 0-d int64; a receiver ignores entries it does not know (later versions may add
optional ones).

Size limit: each side refuses a message whose payload is over its ``max_message_bytes``
(64 MiB by default; the server reports its own in HELLO_REPLY). A sender checks before it
sends (the client against the smaller of both limits); a receiver checks the header before it
reads the payload and, since the stream cannot be resynchronised, closes the connection after
saying why (the server with an ERROR reply, the client with an exception).

Message kinds and their payload entries:

1 HELLO, client -> server::

    wire_version       int64 ()     the client's wire version
    client             str          free text, e.g. "sbgrasp 0.1.0"
    send_privileged    bool ()      whether the client may send ground truth

2 HELLO_REPLY, server -> client::

    wire_version       int64 ()     the server's wire version
    name               str          detector name
    version            str          detector version (free text: code, weights)
    frame              str          "camera": grasps are in the request's camera frame
    camera_convention  str          "opencv": camera x right, y down, z forward (into the scene)
    grasp_format       str          "graspnet17": the 17-float rows of GRASPS
    privileged         bool ()      the detector wants ground truth (privileged_* below)
    max_message_bytes  int64 ()     the server's size limit
    inputs             str          the optional DETECT entries the detector uses, comma-separated,
                                    of "rgb" and "segmentation" ("" = neither); the client sends
                                    no others (absent: both)
    server             str          e.g. "sbgrasp-remote-server/1 python 3.8.18 numpy 1.20.3"

3 DETECT, client -> server: one attempt's observation. An observation file
(``sbgrasp.detectors.remote.save_observation``) is exactly this payload::

    wire_version       int64 ()
    depth_m            float32 (H, W)   depth in metres along camera z, 0 = no reading
                                        (float64 accepted)
    intrinsics         float64 (3, 3)   K: pixel u = fx x/z + cx, v = fy y/z + cy, pixel
                                        (u, v) = column u, row v of depth_m
    T_world_cam        float64 (4, 4)   camera pose: p_world = R p_cam + t (world z up)
    workspace_min_m    float64 (3,)     world-frame box where the objects can be; the table
    workspace_max_m    float64 (3,)       top is at workspace_min_m[2]
    trial              int64 ()         trial index (-1 when unknown)
    attempt            int64 ()         attempt index within the trial (-1 when unknown)
  optional, each sent when the client has it and the server asked for it (``inputs``):
    rgb                uint8 (H, W, 3)  colour image, same camera
    segmentation       int32 (H, W)     simulator body id per pixel, -1 = none
  ground truth, present only when the server declared privileged=True AND the client was
  told to send it (send_privileged); all of length K >= 0:
    privileged_names          str (K,)            object names
    privileged_body_ids       int64 (K,)          body ids (as in segmentation)
    privileged_T_world_obj    float64 (K, 4, 4)   object poses in the world
    privileged_mesh_paths     str (K,)            visual mesh files, object frame, metres
                                                  (paths on the client's machine)
    privileged_scale_classes  str (K,)            "small" / "medium" / "large"
    privileged_masses_kg      float64 (K,)        masses (0 where unknown)

4 GRASPS, server -> client, the answer to DETECT::

    grasps             float64 (N, 17)  GraspNet rows in the camera frame of the request:
                                        score, width [m], height [m], depth [m],
                                        rotation (3x3, row-major, 9), translation (3) [m],
                                        object_id (-1 if none). Rotation columns are the
                                        gripper axes x = approach, y = closing, z = x cross y;
                                        the translation is the grasp point, the fingertips
                                        sit at x = depth. N may be 0.
    detect_s           float64 ()       the detector's own time on the server (s)
    stats_json         str              (optional) JSON of the detector's ``last_stats``

5 ERROR, server -> client, the answer to a request that failed::

    message            str              what went wrong
    error_type         str              e.g. "ValueError"
    error_kind         str              "detector": detect() raised or returned no numeric
                                        array; "protocol": the request was refused
                                        (malformed, too large, another wire version, no HELLO)
    traceback          str              the server-side traceback ("" if none)
    wire_version       int64 ()         the server's wire version

The server answers a request with the wrong magic by closing the connection, a header of
another wire version or an oversized payload with ERROR and then closing it, anything else
(malformed payload, a DETECT before HELLO, a detector exception) with ERROR on a connection
that stays open. The server does not check the grasps it sends: the client validates them
(shape, finite values, proper rotations, widths) exactly as for an in-process detector.

Concurrency: the server takes any number of clients (one thread each; the harness's trial
workers each keep one connection). Detect calls run one at a time (a lock), so a detector
needs not be thread-safe and a GPU holds one model; pass ``concurrent=True`` to let
calls overlap. A client may disconnect at any time; the server goes on serving.

Safety: the server binds to 127.0.0.1 unless told otherwise; any other address needs
``allow_remote=True`` and prints a warning when it starts. There is no authentication and
no encryption: to reach a detector on another machine, prefer an SSH tunnel
(``ssh -N -L 5757:127.0.0.1:5757 gpu-host``) to listening on a public address.
"""

from __future__ import annotations

import io
import ipaddress
import json
import platform
import socket
import struct
import sys
import threading
import time
import traceback

import numpy as np

SBGRASP_WIRE_VERSION = 1
MAGIC = b"SBGW"
HEADER = struct.Struct(">4sHHQ")  # magic, wire version, kind, payload length
HEADER_BYTES = HEADER.size  # 16

KIND_HELLO = 1
KIND_HELLO_REPLY = 2
KIND_DETECT = 3
KIND_GRASPS = 4
KIND_ERROR = 5
KIND_NAMES = {KIND_HELLO: "HELLO", KIND_HELLO_REPLY: "HELLO_REPLY", KIND_DETECT: "DETECT",
              KIND_GRASPS: "GRASPS", KIND_ERROR: "ERROR"}

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 5757
DEFAULT_MAX_MESSAGE_BYTES = 64 * 1024 * 1024
MIN_MAX_MESSAGE_BYTES = 64 * 1024  # a limit below this could not even carry a handshake safely

OPTIONAL_INPUTS = ("rgb", "segmentation")  # what a server may ask for beside the depth image
FRAME = "camera"
CAMERA_CONVENTION = "opencv"
GRASP_FORMAT = "graspnet17"
GRASP_ROW_LEN = 17

SERVER_SOFTWARE = "sbgrasp-remote-server/{} python {} numpy {}".format(
    SBGRASP_WIRE_VERSION, platform.python_version(), np.__version__)

_RECV_CHUNK = 1 << 20


# ----------------------------------------------------------------------------- errors


class WireFormatError(ValueError):
    """A message that breaks the wire format: bad magic, a payload that is no ``.npz`` archive,
    an object (pickle) array, a missing or malformed entry."""


class MessageTooLarge(WireFormatError):
    """A message over a ``max_message_bytes`` limit (``size`` and ``limit`` in bytes)."""

    def __init__(self, message: str, size: int = 0, limit: int = 0):
        super().__init__(message)
        self.size = int(size)
        self.limit = int(limit)


class PeerClosed(ConnectionError):
    """The other side closed the connection (``got`` of ``expected`` bytes of a message read)."""

    def __init__(self, message: str = "the peer closed the connection", got: int = 0, expected: int = 0):
        super().__init__(message)
        self.got = got
        self.expected = expected


# ----------------------------------------------------------------------------- payloads


def pack_payload(arrays: dict):
    """A ``.npz`` archive (``numpy.savez``, uncompressed) of ``arrays``; values become arrays.

    Returns a bytes-like object (a memoryview of the archive, not a copy of it).
    """
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getbuffer()


def unpack_payload(payload, max_bytes: int | None = None) -> dict:
    """The arrays of a ``.npz`` payload, read with ``allow_pickle=False``.

    Raises :class:`WireFormatError` for anything that is not a plain ``.npz`` of numeric / string
    arrays: not a zip archive, a member that is not ``.npy``, members that expand past
    ``max_bytes`` (a zip bomb) or an object array (which would need unpickling).
    """
    data = payload if isinstance(payload, bytes) else bytes(payload)
    if data[:4] not in (b"PK\x03\x04", b"PK\x05\x06"):
        raise WireFormatError("payload is not an .npz archive (it starts with {!r})".format(data[:8]))
    out = {}
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            if not hasattr(z, "files"):
                raise WireFormatError("payload is not an .npz archive")
            total = 0
            for info in z.zip.infolist():
                if not info.filename.endswith(".npy"):
                    raise WireFormatError("payload member {!r} is not an .npy array".format(info.filename))
                total += info.file_size
            if max_bytes is not None and total > max_bytes:  # a zip bomb: members that expand past the limit
                raise MessageTooLarge("payload expands to {} bytes, over the limit of {} bytes".format(
                    total, max_bytes), total, max_bytes)
            for key in z.files:
                try:
                    out[key] = z[key]
                except ValueError as exc:
                    if "allow_pickle" in str(exc) or "bject arrays" in str(exc):
                        raise WireFormatError(
                            "payload entry {!r} is an object array: refused (the wire format never "
                            "unpickles; send numeric or string arrays)".format(key)) from None
                    raise WireFormatError("payload entry {!r} is unreadable: {}".format(key, exc)) from None
    except WireFormatError:
        raise
    except Exception as exc:  # noqa: BLE001 - any failure to parse is a format error
        raise WireFormatError("payload is not a readable .npz archive ({}: {})".format(
            type(exc).__name__, exc)) from None
    return out


def text(arrays: dict, key: str, default: str | None = None) -> str:
    """A string entry (0-d unicode array) of a payload."""
    if key not in arrays:
        if default is not None:
            return default
        raise WireFormatError("payload lacks the entry {!r}".format(key))
    a = arrays[key]
    if a.dtype.kind not in "US" or a.ndim != 0:
        raise WireFormatError("payload entry {!r} must be a string, got {} {}".format(key, a.dtype, a.shape))
    v = a[()]
    return v.decode("utf-8", "replace") if isinstance(v, bytes) else str(v)


def integer(arrays: dict, key: str, default: int | None = None) -> int:
    """An integer entry (0-d) of a payload."""
    if key not in arrays:
        if default is not None:
            return default
        raise WireFormatError("payload lacks the entry {!r}".format(key))
    a = arrays[key]
    if a.ndim != 0 or a.dtype.kind not in "iub":
        raise WireFormatError("payload entry {!r} must be an integer scalar, got {} {}".format(key, a.dtype, a.shape))
    return int(a[()])


def flag(arrays: dict, key: str, default: bool = False) -> bool:
    """A boolean entry (0-d) of a payload."""
    if key not in arrays:
        return default
    a = arrays[key]
    if a.ndim != 0 or a.dtype.kind not in "biu":
        raise WireFormatError("payload entry {!r} must be a boolean scalar, got {} {}".format(key, a.dtype, a.shape))
    return bool(a[()])


# ----------------------------------------------------------------------------- messages


def write_message(sock, kind: int, payload: bytes, max_bytes: int | None = None,
                  version: int = SBGRASP_WIRE_VERSION) -> None:
    """Send one message (header + payload); refuses a payload over ``max_bytes`` before sending."""
    n = len(payload)
    if max_bytes is not None and n > max_bytes:
        raise MessageTooLarge("a {} message of {} bytes is over the limit of {} bytes (max_message_bytes)".format(
            KIND_NAMES.get(kind, kind), n, max_bytes), n, max_bytes)
    header = HEADER.pack(MAGIC, version, kind, n)
    if n < 65536:
        sock.sendall(header + bytes(payload))
    else:
        sock.sendall(header)
        sock.sendall(payload)


def recv_exact(sock, n: int, deadline: float | None = None) -> bytearray:
    """Exactly ``n`` bytes; raises :class:`PeerClosed` at end of stream and ``socket.timeout``
    once ``deadline`` (``time.monotonic()``) has passed."""
    buf = bytearray(n)
    view = memoryview(buf)
    got = 0
    while got < n:
        if deadline is not None:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise socket.timeout("timed out")
            sock.settimeout(remaining)
        k = sock.recv_into(view[got:], min(n - got, _RECV_CHUNK))
        if k == 0:
            raise PeerClosed("the peer closed the connection after {} of {} bytes".format(got, n), got, n)
        got += k
    return buf


def read_header(sock, max_bytes: int | None = None, deadline: float | None = None) -> tuple:
    """(wire version, kind, payload length) of the next message; checks the magic and the limit."""
    raw = recv_exact(sock, HEADER_BYTES, deadline)
    magic, version, kind, n = HEADER.unpack(bytes(raw))
    if magic != MAGIC:
        raise WireFormatError("not an sbgrasp detector message (magic {!r}, expected {!r})".format(bytes(magic), MAGIC))
    if max_bytes is not None and n > max_bytes:
        raise MessageTooLarge("a {} message of {} bytes is over the limit of {} bytes (max_message_bytes)".format(
            KIND_NAMES.get(kind, "kind-{}".format(kind)), n, max_bytes), n, max_bytes)
    return version, kind, n


def read_message(sock, max_bytes: int | None = None, deadline: float | None = None) -> tuple:
    """(wire version, kind, payload bytes) of the next message."""
    version, kind, n = read_header(sock, max_bytes, deadline)
    payload = recv_exact(sock, n, deadline) if n else bytearray()
    return version, kind, payload


# ----------------------------------------------------------------------------- observations


class PrivilegedInfo:
    """Ground truth about one object (the attributes of ``sbgrasp.detectors.base.PrivilegedObject``)."""

    def __init__(self, name: str, body_id: int, T_world_obj, mesh_path: str = "", scale_class: str = "",
                 mass_kg: float = 0.0):
        self.name = name
        self.body_id = int(body_id)
        self.T_world_obj = np.asarray(T_world_obj, dtype=np.float64)
        self.mesh_path = mesh_path
        self.scale_class = scale_class
        self.mass_kg = float(mass_kg)

    def __getitem__(self, key):
        return getattr(self, key)

    def __repr__(self) -> str:
        return "PrivilegedInfo(name={!r}, body_id={})".format(self.name, self.body_id)


class Observation:
    """What a served detector receives for one attempt (a DETECT payload, decoded).

    Attributes as in ``sbgrasp.detectors.base.DetectorInput``: ``depth_m`` (H x W metres,
    0 = hole), ``intrinsics`` (3x3 K), ``T_world_cam`` (4x4, OpenCV camera axes),
    ``rgb`` / ``segmentation`` (or None), ``workspace_min_m`` / ``workspace_max_m`` (tuples,
    world frame), ``privileged`` (a list of :class:`PrivilegedInfo`, empty unless ground truth
    was sent: ``has_privileged``), ``trial``, ``attempt``; ``probe`` is always None (a scene
    probe cannot cross a socket). Also readable as a dict: ``obs["depth_m"]``, ``obs.keys()``.
    """

    FIELDS = ("depth_m", "intrinsics", "T_world_cam", "rgb", "segmentation", "workspace_min_m",
              "workspace_max_m", "privileged", "trial", "attempt")

    def __init__(self, depth_m, intrinsics, T_world_cam, rgb=None, segmentation=None,
                 workspace_min_m=(0.25, -0.25, 0.0), workspace_max_m=(0.75, 0.25, 0.35),
                 privileged=None, trial: int = -1, attempt: int = -1, has_privileged: bool = False):
        self.depth_m = depth_m
        self.intrinsics = intrinsics
        self.T_world_cam = T_world_cam
        self.rgb = rgb
        self.segmentation = segmentation
        self.workspace_min_m = tuple(float(x) for x in workspace_min_m)
        self.workspace_max_m = tuple(float(x) for x in workspace_max_m)
        self.privileged = list(privileged or [])
        self.trial = int(trial)
        self.attempt = int(attempt)
        self.has_privileged = bool(has_privileged)
        self.probe = None

    def __getitem__(self, key):
        if key not in self.FIELDS and key not in ("has_privileged", "probe"):
            raise KeyError(key)
        return getattr(self, key)

    def get(self, key, default=None):
        try:
            return self[key]
        except KeyError:
            return default

    def keys(self):
        return list(self.FIELDS)

    def as_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.FIELDS}

    def point_cloud(self, frame: str = "camera", stride: int = 1) -> np.ndarray:
        """Points (N, 3) from the valid depth pixels, in the camera or the world frame
        (the same computation as ``DetectorInput.point_cloud``)."""
        d = self.depth_m[::stride, ::stride]
        K = self.intrinsics
        v, u = np.nonzero(d > 0)
        z = d[v, u].astype(np.float64)
        u = u * stride
        v = v * stride
        pts = np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], axis=1)
        if frame == "world":
            pts = pts @ self.T_world_cam[:3, :3].T + self.T_world_cam[:3, 3]
        return pts

    def __repr__(self) -> str:
        return "Observation(trial={}, attempt={}, depth {}x{}, privileged={})".format(
            self.trial, self.attempt, self.depth_m.shape[1], self.depth_m.shape[0], len(self.privileged))


def encode_observation(obs, include_privileged: bool = False, inputs=OPTIONAL_INPUTS) -> dict:
    """The DETECT payload entries of an observation (a DetectorInput, an :class:`Observation` or
    anything with their attributes): the optional images named in ``inputs`` where ``obs`` has
    them, ground truth only with ``include_privileged``."""
    depth = np.asarray(obs.depth_m)
    if depth.dtype not in (np.float32, np.float64):
        depth = depth.astype(np.float32)
    out = {
        "wire_version": np.int64(SBGRASP_WIRE_VERSION),
        "depth_m": depth,
        "intrinsics": np.asarray(obs.intrinsics, dtype=np.float64),
        "T_world_cam": np.asarray(obs.T_world_cam, dtype=np.float64),
        "workspace_min_m": np.asarray(obs.workspace_min_m, dtype=np.float64).reshape(-1),
        "workspace_max_m": np.asarray(obs.workspace_max_m, dtype=np.float64).reshape(-1),
        "trial": np.int64(getattr(obs, "trial", -1)),
        "attempt": np.int64(getattr(obs, "attempt", -1)),
    }
    rgb = getattr(obs, "rgb", None)
    if rgb is not None and "rgb" in inputs:
        out["rgb"] = np.asarray(rgb)
    seg = getattr(obs, "segmentation", None)
    if seg is not None and "segmentation" in inputs:
        out["segmentation"] = np.asarray(seg)
    if include_privileged:
        objs = list(getattr(obs, "privileged", None) or [])
        out["privileged_names"] = np.array([str(o.name) for o in objs], dtype=str)
        out["privileged_body_ids"] = np.array([int(o.body_id) for o in objs], dtype=np.int64)
        out["privileged_T_world_obj"] = np.array([np.asarray(o.T_world_obj, dtype=np.float64) for o in objs],
                                                 dtype=np.float64).reshape(len(objs), 4, 4)
        out["privileged_mesh_paths"] = np.array([str(getattr(o, "mesh_path", "")) for o in objs], dtype=str)
        out["privileged_scale_classes"] = np.array([str(getattr(o, "scale_class", "")) for o in objs], dtype=str)
        out["privileged_masses_kg"] = np.array([float(getattr(o, "mass_kg", 0.0)) for o in objs], dtype=np.float64)
    return out


def _array(arrays: dict, key: str, shape=None, kinds: str = "fiu", required: bool = True):
    if key not in arrays:
        if required:
            raise WireFormatError("observation lacks the entry {!r}".format(key))
        return None
    a = arrays[key]
    if a.dtype.kind not in kinds:
        raise WireFormatError("observation entry {!r} has dtype {}".format(key, a.dtype))
    if shape is not None and (a.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, a.shape))):
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise WireFormatError("observation entry {!r} must have shape {}, got {}".format(key, want, a.shape))
    return a


def decode_observation(arrays: dict) -> Observation:
    """An :class:`Observation` from DETECT payload entries; :class:`WireFormatError` if malformed."""
    depth = _array(arrays, "depth_m", (None, None), kinds="f")
    if depth.dtype != np.float32 and depth.dtype != np.float64:
        raise WireFormatError("observation entry 'depth_m' must be float32 or float64, got {}".format(depth.dtype))
    K = _array(arrays, "intrinsics", (3, 3)).astype(np.float64)
    T = _array(arrays, "T_world_cam", (4, 4)).astype(np.float64)
    lo = _array(arrays, "workspace_min_m", (3,))
    hi = _array(arrays, "workspace_max_m", (3,))
    for key, a in (("intrinsics", K), ("T_world_cam", T), ("workspace_min_m", lo), ("workspace_max_m", hi)):
        if not np.all(np.isfinite(a)):
            raise WireFormatError("observation entry {!r} has non-finite values".format(key))
    H, W = depth.shape
    rgb = _array(arrays, "rgb", (H, W, None), kinds="u", required=False)
    seg = _array(arrays, "segmentation", (H, W), kinds="iu", required=False)
    privileged = []
    has_privileged = "privileged_names" in arrays
    if has_privileged:
        names = _array(arrays, "privileged_names", (None,), kinds="US")
        k = len(names)
        ids = _array(arrays, "privileged_body_ids", (k,), kinds="iu")
        poses = _array(arrays, "privileged_T_world_obj", (k, 4, 4), kinds="f")
        meshes = _array(arrays, "privileged_mesh_paths", (k,), kinds="US")
        classes = _array(arrays, "privileged_scale_classes", (k,), kinds="US")
        masses = _array(arrays, "privileged_masses_kg", (k,), kinds="fiu")
        for i in range(k):
            privileged.append(PrivilegedInfo(name=str(names[i]), body_id=int(ids[i]),
                                             T_world_obj=poses[i].astype(np.float64), mesh_path=str(meshes[i]),
                                             scale_class=str(classes[i]), mass_kg=float(masses[i])))
    return Observation(depth_m=depth, intrinsics=K, T_world_cam=T, rgb=rgb, segmentation=seg,
                       workspace_min_m=tuple(float(x) for x in lo), workspace_max_m=tuple(float(x) for x in hi),
                       privileged=privileged, trial=integer(arrays, "trial", -1),
                       attempt=integer(arrays, "attempt", -1), has_privileged=has_privileged)


def write_observation(path, obs, include_privileged: bool = False) -> None:
    """Write an observation file: the DETECT payload (a ``.npz``) of ``obs``."""
    payload = pack_payload(encode_observation(obs, include_privileged=include_privileged))
    with open(path, "wb") as f:
        f.write(payload)


def read_observation(path) -> Observation:
    """An :class:`Observation` from an observation file (read with ``allow_pickle=False``)."""
    with open(path, "rb") as f:
        data = f.read()
    try:
        arrays = unpack_payload(data)
        version = integer(arrays, "wire_version", SBGRASP_WIRE_VERSION)
        if version != SBGRASP_WIRE_VERSION:
            raise WireFormatError("it was written in wire version {}, this reader speaks version {}".format(
                version, SBGRASP_WIRE_VERSION))
        return decode_observation(arrays)
    except WireFormatError as exc:
        raise WireFormatError("observation file {}: {}".format(path, exc)) from None


# ----------------------------------------------------------------------------- the server


def _is_loopback(host: str) -> bool:
    h = host.strip("[]")
    if h == "localhost":
        return True
    try:
        return ipaddress.ip_address(h).is_loopback
    except ValueError:
        pass
    try:  # a host name: loopback only if every address it resolves to is
        addrs = {ai[4][0] for ai in socket.getaddrinfo(h, None)}
    except OSError:
        return False
    return bool(addrs) and all(ipaddress.ip_address(a.split("%")[0]).is_loopback for a in addrs)


def _error_payload(message: str, error_type: str, error_kind: str, tb: str = "") -> bytes:
    return pack_payload({"message": np.array(message), "error_type": np.array(error_type),
                         "error_kind": np.array(error_kind), "traceback": np.array(tb),
                         "wire_version": np.int64(SBGRASP_WIRE_VERSION)})


def _json_default(o):
    if hasattr(o, "item"):
        return o.item()
    if hasattr(o, "tolist"):
        return o.tolist()
    return str(o)


class DetectorServer:
    """A detector behind a listening socket (see the module docstring for the protocol).

    ``detect``: a function ``observation -> (N, 17) array`` (None counts as no grasp), or an
    object with such a ``detect`` method (and optionally ``name``, ``privileged`` and a
    ``last_stats`` dict, sent along with each reply). The socket is bound when the server is
    built (``port=0`` picks a free port: read :attr:`port`); :meth:`serve_forever` blocks,
    :meth:`start` serves from a background thread, :meth:`close` stops. ``inputs``: the optional
    images the detector uses (of ``OPTIONAL_INPUTS``); the client sends only those, so a
    depth-only detector should say ``inputs=()`` (a 640 x 360 segmentation image doubles the
    bytes per attempt).
    """

    def __init__(self, detect, port: int = DEFAULT_PORT, host: str = DEFAULT_HOST, name: str | None = None,
                 version: str = "", privileged: bool | None = None, allow_remote: bool = False,
                 max_message_bytes: int = DEFAULT_MAX_MESSAGE_BYTES, concurrent: bool = False,
                 inputs=OPTIONAL_INPUTS, quiet: bool = False, log=None):
        fn = getattr(detect, "detect", None)
        if fn is None or not callable(fn):
            fn = detect
        if not callable(fn):
            raise TypeError("detect must be a function observation -> (N, 17) array, or an object with .detect")
        if host is None or str(host).strip() == "":
            raise ValueError("host must be an address; give 0.0.0.0 (with allow_remote=True) to listen on all")
        host = str(host)
        if not _is_loopback(host) and not allow_remote:
            raise ValueError(
                "refusing to listen on {}: the server has no authentication, so anyone who can reach it can "
                "run the detector; it binds to 127.0.0.1 unless allow_remote=True (--allow-remote) is given "
                "(an SSH tunnel to 127.0.0.1 is the safer way to reach another machine)".format(host))
        max_message_bytes = int(max_message_bytes)
        if max_message_bytes < MIN_MAX_MESSAGE_BYTES:
            raise ValueError("max_message_bytes must be at least {} bytes, got {}".format(
                MIN_MAX_MESSAGE_BYTES, max_message_bytes))
        inputs = tuple(inputs) if not isinstance(inputs, str) else tuple(i for i in inputs.split(",") if i)
        unknown = [i for i in inputs if i not in OPTIONAL_INPUTS]
        if unknown:
            raise ValueError("inputs must be among {}, got {}".format(", ".join(OPTIONAL_INPUTS), ", ".join(unknown)))
        self.inputs = tuple(i for i in OPTIONAL_INPUTS if i in inputs)
        self._detector = detect
        self._fn = fn
        self.name = str(name or getattr(detect, "name", None) or getattr(fn, "__name__", None) or "detector")
        self.version = str(version)
        if privileged is None:
            privileged = bool(getattr(detect, "privileged", False))
        self.privileged = bool(privileged)
        self.host = host
        self.allow_remote = bool(allow_remote)
        self.max_message_bytes = max_message_bytes
        self.concurrent = bool(concurrent)
        self.quiet = bool(quiet)
        self._log = log
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._conns = set()
        self._conns_lock = threading.Lock()
        self._threads = []
        self._thread = None
        self.requests = 0  # DETECT requests answered (grasps or error)
        self._sock = self._bind(host, int(port))
        self.port = int(self._sock.getsockname()[1])

    # -- setup

    @staticmethod
    def _bind(host: str, port: int):
        h = host.strip("[]")
        infos = socket.getaddrinfo(h, port, 0, socket.SOCK_STREAM, 0, socket.AI_PASSIVE)
        if not infos:
            raise OSError("cannot resolve {}".format(host))
        family, stype, proto, _, addr = infos[0]
        sock = socket.socket(family, stype, proto)
        try:
            if sys.platform != "win32":  # restart on the same port while old connections linger
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.bind(addr)
            sock.listen(16)
        except OSError as exc:
            sock.close()
            raise OSError(exc.errno, "cannot listen on {}:{}: {}".format(host, port, exc.strerror or exc)) from None
        sock.settimeout(0.25)  # the accept loop checks for close() this often
        return sock

    @property
    def address(self) -> str:
        h = self.host
        return "[{}]:{}".format(h, self.port) if ":" in h and not h.startswith("[") else "{}:{}".format(h, self.port)

    def info(self) -> dict:
        """The HELLO_REPLY entries (also what a client records about this server)."""
        return {"wire_version": SBGRASP_WIRE_VERSION, "name": self.name, "version": self.version, "frame": FRAME,
                "camera_convention": CAMERA_CONVENTION, "grasp_format": GRASP_FORMAT, "privileged": self.privileged,
                "max_message_bytes": self.max_message_bytes, "inputs": ",".join(self.inputs),
                "server": SERVER_SOFTWARE}

    def _say(self, msg: str, force: bool = False) -> None:
        if self._log is not None:
            self._log(msg)
        elif force or not self.quiet:
            print("[sbgrasp serve] " + msg, file=sys.stderr, flush=True)

    # -- running

    def announce(self) -> None:
        """Print the start line (and the warning for a non-loopback address)."""
        self._say("serving detector {!r} (version {!r}{}) on {} - wire version {}, max message {} bytes, {}; "
                  "connect with --detector remote:{}".format(
                      self.name, self.version, ", privileged" if self.privileged else "", self.address,
                      SBGRASP_WIRE_VERSION, self.max_message_bytes,
                      "concurrent detect calls" if self.concurrent else "one detect call at a time", self.address))
        if not _is_loopback(self.host):
            self._say("WARNING: listening on {}, which other machines can reach: anyone who can connect can send "
                      "observations to this detector and read its grasps; there is no authentication or "
                      "encryption. Use a trusted network only.".format(self.address), force=True)

    def serve_forever(self, announce: bool = True) -> None:
        """Accept and serve clients until :meth:`close` (or Ctrl-C, which closes and returns)."""
        if announce:
            self.announce()
        try:
            while not self._stop.is_set():
                try:
                    conn, peer = self._sock.accept()
                except socket.timeout:
                    continue
                except OSError:
                    if self._stop.is_set():
                        break
                    raise
                t = threading.Thread(target=self._handle, args=(conn, peer), daemon=True,
                                     name="sbgrasp-serve-{}".format(peer))
                with self._conns_lock:
                    self._conns.add(conn)
                    self._threads = [x for x in self._threads if x.is_alive()] + [t]
                t.start()
        except KeyboardInterrupt:
            self._say("interrupted; stopping", force=True)
        finally:
            self.close()

    def start(self, announce: bool = False) -> "DetectorServer":
        """Serve from a daemon thread; returns self."""
        self._thread = threading.Thread(target=self.serve_forever, kwargs={"announce": announce}, daemon=True,
                                        name="sbgrasp-serve-accept")
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop accepting, drop the connected clients and close the socket."""
        self._stop.set()
        try:
            self._sock.close()
        except OSError:
            pass
        with self._conns_lock:
            conns = list(self._conns)
            threads = list(self._threads)
        for c in conns:
            try:
                c.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
        me = threading.current_thread()
        for t in threads + ([self._thread] if self._thread is not None else []):
            if t is not me and t.is_alive():
                t.join(timeout=2.0)

    def __enter__(self) -> "DetectorServer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- one client

    def _send(self, conn, kind: int, payload: bytes) -> None:
        write_message(conn, kind, payload)

    def _send_error(self, conn, message: str, error_type: str, error_kind: str, tb: str = "") -> None:
        self._send(conn, KIND_ERROR, _error_payload(message, error_type, error_kind, tb))

    def _handle(self, conn, peer) -> None:
        who = "{}:{}".format(peer[0], peer[1]) if isinstance(peer, tuple) and len(peer) >= 2 else str(peer)
        hello = False
        try:
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        except OSError:
            pass
        try:
            while not self._stop.is_set():
                try:
                    version, kind, n = read_header(conn, self.max_message_bytes)
                except PeerClosed:
                    return
                except MessageTooLarge as exc:
                    self._say("client {}: {}; closing the connection".format(who, exc))
                    self._send_error(conn, "request refused: {}".format(exc), "MessageTooLarge", "protocol")
                    self._linger_close(conn)
                    return
                except WireFormatError as exc:
                    self._say("client {}: {}; closing the connection".format(who, exc))
                    return
                if version != SBGRASP_WIRE_VERSION:
                    msg = ("wire version mismatch: this server ({}) speaks version {}, the client sent version {}; "
                           "use matching versions of sbgrasp / remote_server.py on both sides".format(
                               SERVER_SOFTWARE, SBGRASP_WIRE_VERSION, version))
                    self._say("client {}: {}".format(who, msg))
                    self._send_error(conn, msg, "WireVersionError", "protocol")
                    self._linger_close(conn)
                    return
                payload = recv_exact(conn, n) if n else b""
                try:
                    arrays = unpack_payload(payload, self.max_message_bytes)
                except WireFormatError as exc:
                    self._send_error(conn, "malformed {} message: {}".format(KIND_NAMES.get(kind, kind), exc),
                                     type(exc).__name__, "protocol")
                    continue
                try:
                    if kind == KIND_HELLO:
                        client_version = integer(arrays, "wire_version", SBGRASP_WIRE_VERSION)
                        if client_version != SBGRASP_WIRE_VERSION:
                            self._send_error(conn, "wire version mismatch: this server speaks version {}, the "
                                             "client's HELLO says version {}".format(SBGRASP_WIRE_VERSION,
                                                                                     client_version),
                                             "WireVersionError", "protocol")
                            self._linger_close(conn)
                            return
                        self._say("client {} connected ({})".format(who, text(arrays, "client", "unknown client")))
                        self._send(conn, KIND_HELLO_REPLY, pack_payload({
                            k: (np.array(v) if isinstance(v, str) else np.bool_(v) if isinstance(v, bool)
                                else np.int64(v)) for k, v in self.info().items()}))
                        hello = True
                    elif kind == KIND_DETECT:
                        if not hello:
                            self._send_error(conn, "send HELLO before DETECT", "WireFormatError", "protocol")
                            continue
                        self._send_detect_reply(conn, arrays, who)
                    else:
                        self._send_error(conn, "unknown message kind {}".format(kind), "WireFormatError", "protocol")
                except WireFormatError as exc:
                    self._send_error(conn, "malformed {} message: {}".format(KIND_NAMES.get(kind, kind), exc),
                                     type(exc).__name__, "protocol")
        except (ConnectionError, OSError) as exc:
            if not self._stop.is_set():
                self._say("client {}: connection lost ({})".format(who, exc))
        except Exception as exc:  # noqa: BLE001 - a bug here must cost one connection, not the server
            self._say("client {}: closing the connection after an internal error: {}: {}\n{}".format(
                who, type(exc).__name__, exc, traceback.format_exc()), force=True)
        finally:
            with self._conns_lock:
                self._conns.discard(conn)
            try:
                conn.close()
            except OSError:
                pass

    @staticmethod
    def _linger_close(conn) -> None:
        """Close after an error reply without resetting it away: stop writing, drain briefly."""
        try:
            conn.shutdown(socket.SHUT_WR)
            conn.settimeout(0.5)
            end = time.monotonic() + 1.0
            while time.monotonic() < end and conn.recv(_RECV_CHUNK):
                pass
        except OSError:
            pass

    def _send_detect_reply(self, conn, arrays: dict, who: str) -> None:
        self.requests += 1
        try:
            obs = decode_observation(arrays)
        except WireFormatError as exc:
            self._send_error(conn, "malformed DETECT message: {}".format(exc), "WireFormatError", "protocol")
            return
        stats = None
        try:
            if self.concurrent:
                t0 = time.perf_counter()
                out = self._fn(obs)
                detect_s = time.perf_counter() - t0
            else:
                with self._lock:
                    t0 = time.perf_counter()
                    out = self._fn(obs)
                    detect_s = time.perf_counter() - t0
                    stats = getattr(self._detector, "last_stats", None)
            if self.concurrent:
                stats = getattr(self._detector, "last_stats", None)
        except Exception as exc:  # noqa: BLE001 - the detector's failure goes back to the client
            tb = traceback.format_exc()
            self._say("trial {} attempt {}: detect raised {}: {}".format(obs.trial, obs.attempt,
                                                                        type(exc).__name__, exc))
            self._send_error(conn, "{}: {}".format(type(exc).__name__, exc), type(exc).__name__, "detector", tb)
            return
        try:
            grasps = np.zeros((0, GRASP_ROW_LEN)) if out is None else np.asarray(out, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            self._send_error(conn, "detect returned {} which is not a numeric (N, 17) array ({})".format(
                type(out).__name__, exc), type(exc).__name__, "detector")
            return
        reply = {"grasps": grasps, "detect_s": np.float64(detect_s)}
        if stats:
            try:
                reply["stats_json"] = np.array(json.dumps(dict(stats), default=_json_default))
            except (TypeError, ValueError):
                pass
        payload = pack_payload(reply)
        if len(payload) > self.max_message_bytes:
            self._send_error(conn, "the reply ({} grasps, {} bytes) is over the server's max_message_bytes={}".format(
                len(grasps), len(payload), self.max_message_bytes), "MessageTooLarge", "protocol")
            return
        self._send(conn, KIND_GRASPS, payload)


def serve(detect, port: int = DEFAULT_PORT, host: str = DEFAULT_HOST, name: str | None = None, version: str = "",
          privileged: bool = False, allow_remote: bool = False, max_message_bytes: int = DEFAULT_MAX_MESSAGE_BYTES,
          concurrent: bool = False, inputs=OPTIONAL_INPUTS, quiet: bool = False, background: bool = False):
    """Serve ``detect`` (``observation -> (N, 17) array``, or an object with ``.detect``).

    Blocks until Ctrl-C, or with ``background=True`` returns the running :class:`DetectorServer`
    (``.port``, ``.close()``). Binds to 127.0.0.1 unless ``allow_remote=True`` (any other
    ``host`` without it: ValueError). Exceptions inside ``detect`` go back to the client as
    ERROR replies; the server keeps serving. ``privileged=True`` asks the harness for ground
    truth (it is sent only when the user also enables it on the client side). ``inputs``: the
    optional images ``detect`` uses, of ``("rgb", "segmentation")`` (default both; ``()`` for a
    depth-only detector halves the bytes per attempt).
    """
    server = DetectorServer(detect, port=port, host=host, name=name, version=version,
                            privileged=privileged or bool(getattr(detect, "privileged", False)),
                            allow_remote=allow_remote, max_message_bytes=max_message_bytes,
                            concurrent=concurrent, inputs=inputs, quiet=quiet)
    if background:
        server.announce()
        return server.start()
    server.serve_forever()
    return server
