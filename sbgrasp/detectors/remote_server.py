"""Serve a grasp detector over a socket: the wire format, and a server that needs nothing but the
Python standard library and numpy (Python >= 3.8, numpy >= 1.20).

This file imports nothing from sbgrasp. Copy it next to your detector, in the detector's own
environment (an old torch, compiled CUDA operators, another machine), and serve it::

    from remote_server import serve

    def detect(obs):      # obs: an Observation (obs.depth_m, obs.intrinsics, ... or obs["depth_m"])
        ...
        return grasps     # (N, 17) GraspNet rows in the camera frame

    serve(detect, port=5757, name="my-detector", version="weights-2024-05")

and run the harness against it with ``--detector remote:127.0.0.1:5757``. An
:class:`Observation` has the attributes of ``sbgrasp.detectors.base.DetectorInput``, so code
written for an in-process sbgrasp detector runs on it unchanged.

The wire format (version 1, ``SBGRASP_WIRE_VERSION``), the server's limits
(:class:`ServerLimits`, and the ``sbgrasp serve-detector`` flags that set them), the optional
shared-secret authentication and how to reach the server through an SSH tunnel or stunnel are
documented in ``docs/guide/remote_detectors.md``.
"""

from __future__ import annotations

import ast
import errno
import hashlib
import hmac
import io
import ipaddress
import json
import os
import platform
import select
import socket
import struct
import sys
import threading
import time
import traceback
import zipfile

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
DEFAULT_MAX_MEMBERS = 64  # arrays in one payload (a DETECT with ground truth has 14)
DEFAULT_MAX_NPY_HEADER_BYTES = 10000  # numpy's own default max_header_size; real headers are ~120 bytes

OPTIONAL_INPUTS = ("rgb", "segmentation")  # what a server may ask for beside the depth image
FRAME = "camera"
CAMERA_CONVENTION = "opencv"
GRASP_FORMAT = "graspnet17"
GRASP_ROW_LEN = 17

AUTH_SCHEME = "hmac-sha256"
AUTH_TOKEN_ENV = "SBGRASP_DETECTOR_TOKEN"  # where both sides look for the shared secret by default
MIN_AUTH_TOKEN_CHARS = 16

SERVER_SOFTWARE = "sbgrasp-remote-server/{} python {} numpy {}".format(
    SBGRASP_WIRE_VERSION, platform.python_version(), np.__version__)

_RECV_CHUNK = 1 << 20
_MAX_MEMBER_NAME_CHARS = 256
_NPY_MAGIC = b"\x93NUMPY"
_ARRAY_KINDS = "biufcUS"  # numeric, bool and string arrays; never object, void, datetime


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


class LimitExceeded(WireFormatError):
    """A well-formed request over one of the server's :class:`ServerLimits` (image size,
    workspace extent, ground-truth objects, files outside the ground-truth directories)."""


class PeerClosed(ConnectionError):
    """The other side closed the connection (``got`` of ``expected`` bytes of a message read)."""

    def __init__(self, message: str = "the peer closed the connection", got: int = 0, expected: int = 0):
        super().__init__(message)
        self.got = got
        self.expected = expected


class ServerFailed(RuntimeError):
    """The server cannot go on (its listening socket failed); ``serve_forever`` raises it."""


class RequestCancelled(BaseException):
    """Raised inside a detect call whose request passed its deadline or whose client left.

    A BaseException (like KeyboardInterrupt), so that a detector's ``except Exception`` does not
    swallow it. It lands at the next Python bytecode: a detector busy inside one long C call (a
    GPU kernel, one big numpy operation) stops when that call returns.
    """


# ----------------------------------------------------------------------------- limits


class ServerLimits:
    """What one client may cost the server (frozen; ``replace(**changes)`` for a modified copy).

    Connections: ``max_connections`` open at once (beyond it the connection that has waited
    longest without a message in progress, preferring one that has not finished its handshake,
    is closed to make room; if none can be, the new one gets a "server busy" ERROR),
    ``backlog`` (listen queue), ``handshake_timeout_s`` (connect -> HELLO, and the whole
    handshake), ``idle_timeout_s`` (between messages), ``read_timeout_s`` (first byte -> last
    byte of one message). Messages: ``max_message_bytes`` (after the handshake),
    ``max_hello_bytes`` (before it), ``max_members`` (arrays per payload),
    ``max_npy_header_bytes``. Work: ``max_image_pixels`` (H x W of the depth image),
    ``max_workspace_extent_m`` (per axis of the workspace box), ``max_privileged_objects``,
    ``max_detect_s`` (a request's deadline, from its arrival; the client's own ``deadline_s``
    can only shorten it), ``max_queue`` (requests waiting for the detector). Logs:
    ``log_text_chars`` (client text per log line), ``log_lines_per_minute`` (client-caused lines).
    """

    __slots__ = ("max_connections", "backlog", "handshake_timeout_s", "idle_timeout_s", "read_timeout_s",
                 "max_message_bytes", "max_hello_bytes", "max_members", "max_npy_header_bytes",
                 "max_image_pixels", "max_workspace_extent_m", "max_privileged_objects", "max_detect_s",
                 "max_queue", "log_text_chars", "log_lines_per_minute")
    DEFAULTS = {"max_connections": 64, "backlog": 128, "handshake_timeout_s": 10.0, "idle_timeout_s": 300.0,
                "read_timeout_s": 60.0, "max_message_bytes": DEFAULT_MAX_MESSAGE_BYTES,
                "max_hello_bytes": MIN_MAX_MESSAGE_BYTES, "max_members": DEFAULT_MAX_MEMBERS,
                "max_npy_header_bytes": DEFAULT_MAX_NPY_HEADER_BYTES, "max_image_pixels": 1920 * 1200,
                "max_workspace_extent_m": 2.0, "max_privileged_objects": 256, "max_detect_s": 60.0,
                "max_queue": 64, "log_text_chars": 200, "log_lines_per_minute": 120}
    _INTS = ("max_connections", "backlog", "max_message_bytes", "max_hello_bytes", "max_members",
             "max_npy_header_bytes", "max_image_pixels", "max_privileged_objects", "max_queue", "log_text_chars",
             "log_lines_per_minute")

    def __init__(self, **values):
        unknown = sorted(set(values) - set(self.DEFAULTS))
        if unknown:
            raise TypeError("unknown server limit(s) {}; known: {}".format(
                ", ".join(unknown), ", ".join(self.__slots__)))
        for key in self.__slots__:
            v = values.get(key, self.DEFAULTS[key])
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
                raise TypeError("server limit {} must be a number, got {!r}".format(key, v))
            v = int(v) if key in self._INTS else float(v)
            if not v > 0 or v != v:
                raise ValueError("server limit {} must be positive, got {}".format(key, v))
            object.__setattr__(self, key, v)
        if self.max_message_bytes < MIN_MAX_MESSAGE_BYTES:
            raise ValueError("max_message_bytes must be at least {} bytes, got {}".format(
                MIN_MAX_MESSAGE_BYTES, self.max_message_bytes))
        if self.max_hello_bytes > self.max_message_bytes:
            object.__setattr__(self, "max_hello_bytes", self.max_message_bytes)

    def __setattr__(self, key, value):
        raise AttributeError("ServerLimits is frozen: use limits.replace({}=...)".format(key))

    def replace(self, **changes) -> "ServerLimits":
        """A copy with ``changes`` applied."""
        d = self.as_dict()
        d.update(changes)
        return ServerLimits(**d)

    def as_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__slots__}

    def hello_entries(self) -> dict:
        """The limits a client must respect, as stated in HELLO_REPLY."""
        return {"max_image_pixels": self.max_image_pixels, "max_workspace_extent_m": self.max_workspace_extent_m,
                "max_privileged_objects": self.max_privileged_objects, "max_detect_s": self.max_detect_s,
                "idle_timeout_s": self.idle_timeout_s, "read_timeout_s": self.read_timeout_s}

    def __eq__(self, other) -> bool:
        return isinstance(other, ServerLimits) and self.as_dict() == other.as_dict()

    def __hash__(self) -> int:
        return hash(tuple(self.as_dict().items()))

    def __repr__(self) -> str:
        return "ServerLimits({})".format(", ".join("{}={!r}".format(k, v) for k, v in self.as_dict().items()))


# ----------------------------------------------------------------------------- text in logs


def clean_text(value, limit: int = 200) -> str:
    """``value`` as one printable line: control characters (newlines, ANSI escapes, bidi
    overrides) escaped as ``\\xNN`` / ``\\uNNNN``, cut to ``limit`` characters (the rest counted)."""
    s = value if isinstance(value, str) else str(value)
    more = len(s) - limit
    if more > 0:
        s = s[:limit]
    out = s if s.isprintable() else "".join(ch if ch.isprintable() else ascii(ch)[1:-1] for ch in s)
    return out + ("...(+{} chars)".format(more) if more > 0 else "")


def _reply_text(value, limit: int = 2000) -> str:
    """An error message for a reply: the message only, cut to ``limit`` characters."""
    s = str(value)
    return s if len(s) <= limit else s[:limit] + "...(+{} chars)".format(len(s) - limit)


# ----------------------------------------------------------------------------- payloads


def pack_payload(arrays: dict):
    """A ``.npz`` archive (``numpy.savez``, uncompressed) of ``arrays``; values become arrays.

    Returns a bytes-like object (a memoryview of the archive, not a copy of it).
    """
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getbuffer()


def _zip_directory(data, max_members: int) -> None:
    """Check the archive's end record before zipfile parses it: member count and directory size."""
    tail_start = max(0, len(data) - (22 + 65535))
    i = bytes(data[tail_start:]).rfind(b"PK\x05\x06")
    if i < 0:
        raise WireFormatError("payload is not an .npz archive (no zip end record)")
    rec = bytes(data[tail_start + i:tail_start + i + 22])
    if len(rec) < 22:
        raise WireFormatError("payload is not an .npz archive (truncated zip end record)")
    entries, cd_size = struct.unpack("<H", rec[10:12])[0], struct.unpack("<I", rec[12:16])[0]
    if entries == 0xFFFF or cd_size == 0xFFFFFFFF:
        raise WireFormatError("payload is a zip64 archive with too many members, over the limit of {} "
                              "arrays".format(max_members))
    if entries > max_members:
        raise WireFormatError("payload has {} members, over the limit of {} arrays".format(entries, max_members))
    if cd_size > max_members * (46 + 2 * _MAX_MEMBER_NAME_CHARS + 64):
        raise WireFormatError("payload's zip directory is {} bytes, too large for {} arrays".format(
            cd_size, max_members))


def _read_npy(f, key: str, max_header_bytes: int, budget: int):
    """One ``.npy`` member read from ``f`` without numpy's loader: version, a header of at most
    ``max_header_bytes``, a plain dtype, a shape whose bytes fit ``budget``. Returns (array, bytes)."""
    magic = f.read(8)
    if len(magic) < 8 or magic[:6] != _NPY_MAGIC:
        raise WireFormatError("payload entry {!r} is not an .npy array".format(key))
    major = magic[6]
    if major == 1:
        size_bytes, encoding = 2, "latin1"
    elif major in (2, 3):
        size_bytes, encoding = 4, "latin1" if major == 2 else "utf8"
    else:
        raise WireFormatError("payload entry {!r} has .npy format version {}, not 1-3".format(key, major))
    raw = f.read(size_bytes)
    if len(raw) < size_bytes:
        raise WireFormatError("payload entry {!r} is truncated".format(key))
    hlen = struct.unpack("<H" if size_bytes == 2 else "<I", raw)[0]
    if hlen > max_header_bytes:
        raise WireFormatError("payload entry {!r} has an .npy header of {} bytes, over the limit of {} bytes".format(
            key, hlen, max_header_bytes))
    header = f.read(hlen)
    if len(header) < hlen:
        raise WireFormatError("payload entry {!r} is truncated".format(key))
    try:
        d = ast.literal_eval(header.decode(encoding))
    except Exception:  # noqa: BLE001 - SyntaxError, ValueError, MemoryError, RecursionError: all malformed
        d = None
    if not isinstance(d, dict) or set(d) != {"descr", "fortran_order", "shape"}:
        raise WireFormatError("payload entry {!r} has a malformed .npy header".format(key))
    descr, fortran, shape = d["descr"], d["fortran_order"], d["shape"]
    if not isinstance(descr, str):
        if "O" in repr(descr):
            raise WireFormatError("payload entry {!r} is an object array: refused (the wire format never "
                                  "unpickles; send numeric or string arrays)".format(key))
        raise WireFormatError("payload entry {!r} has a structured dtype, which the wire format does not "
                              "carry".format(key))
    try:
        dt = np.dtype(descr)
    except Exception:  # noqa: BLE001
        raise WireFormatError("payload entry {!r} has an unknown dtype {!r}".format(key, descr[:40])) from None
    if dt.hasobject or dt.kind == "O":
        raise WireFormatError("payload entry {!r} is an object array: refused (the wire format never unpickles; "
                              "send numeric or string arrays)".format(key))
    if dt.kind not in _ARRAY_KINDS or dt.fields is not None or dt.subdtype is not None:
        raise WireFormatError("payload entry {!r} has dtype {}, which the wire format does not carry".format(key, dt))
    if not isinstance(fortran, bool) or not isinstance(shape, tuple) or len(shape) > 32 \
            or not all(type(n) is int and n >= 0 for n in shape):
        raise WireFormatError("payload entry {!r} has a malformed .npy header (shape {!r})".format(
            key, clean_text(shape, 60)))
    count = 1
    for n in shape:
        count *= n
    nbytes = count * dt.itemsize
    if nbytes > budget:
        raise MessageTooLarge("payload entry {!r} declares {} bytes ({} {}), more than the payload holds".format(
            key, nbytes, dt, shape), nbytes, budget)
    buf = bytearray(nbytes)
    got = f.readinto(buf) if nbytes else 0
    if got != nbytes:
        raise WireFormatError("payload entry {!r} is truncated ({} of {} bytes)".format(key, got, nbytes))
    if dt.itemsize == 0 or count == 0:
        arr = np.zeros(shape, dtype=dt)
    else:
        arr = np.frombuffer(buf, dtype=dt, count=count).reshape(shape, order="F" if fortran else "C")
    return arr, nbytes


def peek_depth_shape(head) -> tuple | None:
    """The shape of the ``depth_m`` member from the first bytes of a payload (np.savez writes it
    near the start), or None when those bytes do not show it; lets the server refuse an image
    over its limit before receiving the rest."""
    head = bytes(head)
    off = 0
    for _ in range(8):
        if head[off:off + 4] != b"PK\x03\x04" or off + 30 > len(head):
            return None
        flags, csize, nlen, xlen = (struct.unpack("<H", head[off + 6:off + 8])[0],
                                    struct.unpack("<I", head[off + 18:off + 22])[0],
                                    *struct.unpack("<HH", head[off + 26:off + 30]))
        name = head[off + 30:off + 30 + nlen]
        start = off + 30 + nlen + xlen
        if name == b"depth_m.npy":
            npy = head[start:]
            if npy[:6] != _NPY_MAGIC or len(npy) < 10:
                return None
            hlen, skip = (struct.unpack("<H", npy[8:10])[0], 10) if npy[6] == 1 else \
                (struct.unpack("<I", npy[8:12])[0], 12)
            if skip + hlen > len(npy) or hlen > DEFAULT_MAX_NPY_HEADER_BYTES:
                return None
            try:
                shape = ast.literal_eval(npy[skip:skip + hlen].decode("latin1")).get("shape")
            except Exception:  # noqa: BLE001 - malformed: the full parse will say why
                return None
            ok = isinstance(shape, tuple) and len(shape) == 2 and all(type(x) is int and x >= 0 for x in shape)
            return shape if ok else None
        if flags & 0x8:  # sizes after the data: cannot skip ahead
            return None
        if csize == 0xFFFFFFFF:  # zip64 (np.savez): the sizes are in the extra field
            extra, i, csize = head[off + 30 + nlen:start], 0, None
            while i + 4 <= len(extra):
                tag, size = struct.unpack("<HH", extra[i:i + 4])
                if tag == 1 and size >= 16:
                    csize = struct.unpack("<Q", extra[i + 12:i + 20])[0]
                    break
                i += 4 + size
            if csize is None:
                return None
        off = start + csize
    return None


def unpack_payload(payload, max_bytes: int | None = None, max_members: int = DEFAULT_MAX_MEMBERS,
                   max_header_bytes: int = DEFAULT_MAX_NPY_HEADER_BYTES) -> dict:
    """The arrays of a ``.npz`` payload, read without numpy's loader and never unpickling.

    Raises :class:`WireFormatError` for anything that is not a plain ``.npz`` of numeric / string
    arrays: not a zip archive, over ``max_members`` members, duplicate or non-``.npy`` member
    names, compressed or encrypted members, an ``.npy`` header over ``max_header_bytes``, an
    object or structured array, and members whose bytes, counted as they are read, exceed the
    payload itself (overlapping members) or ``max_bytes``.
    """
    data = payload if isinstance(payload, (bytes, bytearray)) else bytes(payload)
    if data[:4] not in (b"PK\x03\x04", b"PK\x05\x06"):
        raise WireFormatError("payload is not an .npz archive (it starts with {!r})".format(bytes(data[:8])))
    budget = len(data) if max_bytes is None else min(len(data), int(max_bytes))
    _zip_directory(data, max_members)
    out = {}
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as z:
            infos = z.infolist()
            if len(infos) > max_members:
                raise WireFormatError("payload has {} members, over the limit of {} arrays".format(
                    len(infos), max_members))
            used = 0
            for info in infos:
                name = info.filename
                if len(name) > _MAX_MEMBER_NAME_CHARS or not name.endswith(".npy"):
                    raise WireFormatError("payload member {!r} is not an .npy array".format(
                        clean_text(name, 80)))
                key = name[:-4]
                if key in out:
                    raise WireFormatError("payload has two members named {!r}: refused".format(name))
                if info.flag_bits & 0x1:
                    raise WireFormatError("payload member {!r} is encrypted".format(name))
                if info.compress_type != zipfile.ZIP_STORED:
                    raise WireFormatError("payload member {!r} is compressed: refused (the wire format stores "
                                          "arrays as np.savez does; a compressed member could expand a thousand "
                                          "times)".format(name))
                with z.open(info) as f:
                    arr, nbytes = _read_npy(f, key, max_header_bytes, budget - used)
                used += nbytes
                out[key] = arr
    except WireFormatError:
        raise
    except Exception as exc:  # noqa: BLE001 - any failure to parse is a format error
        raise WireFormatError("payload is not a readable .npz archive ({}: {})".format(
            type(exc).__name__, clean_text(exc, 200))) from None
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


def number(arrays: dict, key: str, default: float | None = None) -> float:
    """A finite real entry (0-d) of a payload."""
    if key not in arrays:
        if default is not None:
            return default
        raise WireFormatError("payload lacks the entry {!r}".format(key))
    a = arrays[key]
    if a.ndim != 0 or a.dtype.kind not in "iuf":
        raise WireFormatError("payload entry {!r} must be a real scalar, got {} {}".format(key, a.dtype, a.shape))
    v = float(a[()])
    if v != v or v in (float("inf"), float("-inf")):
        raise WireFormatError("payload entry {!r} must be finite, got {}".format(key, v))
    return v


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


def recv_exact(sock, n: int, deadline: float | None = None, first: bytes = b"") -> bytearray:
    """Exactly ``n`` bytes (``first``: those already read); raises :class:`PeerClosed` at end of
    stream and ``socket.timeout`` once ``deadline`` (``time.monotonic()``) has passed.

    The buffer grows with the bytes that arrive, never to a declared length ahead of them: a
    header that announces 64 MiB and sends nothing costs nothing.
    """
    buf = bytearray(first)
    while len(buf) < n:
        if deadline is not None:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise socket.timeout("timed out")
            sock.settimeout(remaining)
        chunk = sock.recv(min(n - len(buf), _RECV_CHUNK))
        if not chunk:
            raise PeerClosed("the peer closed the connection after {} of {} bytes".format(len(buf), n), len(buf), n)
        buf += chunk
    return buf


def parse_header(raw, max_bytes: int | None = None) -> tuple:
    """(wire version, kind, payload length) of a 16-byte header; checks the magic and the limit."""
    magic, version, kind, n = HEADER.unpack(bytes(raw))
    if magic != MAGIC:
        raise WireFormatError("not an sbgrasp detector message (magic {!r}, expected {!r})".format(bytes(magic), MAGIC))
    if max_bytes is not None and n > max_bytes:
        raise MessageTooLarge("a {} message of {} bytes is over the limit of {} bytes (max_message_bytes)".format(
            KIND_NAMES.get(kind, "kind-{}".format(kind)), n, max_bytes), n, max_bytes)
    return version, kind, n


def read_header(sock, max_bytes: int | None = None, deadline: float | None = None) -> tuple:
    """(wire version, kind, payload length) of the next message; checks the magic and the limit."""
    return parse_header(recv_exact(sock, HEADER_BYTES, deadline), max_bytes)


def read_message(sock, max_bytes: int | None = None, deadline: float | None = None) -> tuple:
    """(wire version, kind, payload bytes) of the next message."""
    version, kind, n = read_header(sock, max_bytes, deadline)
    payload = recv_exact(sock, n, deadline) if n else bytearray()
    return version, kind, payload


# ----------------------------------------------------------------------------- authentication


def load_auth_token(path=None, env: str | None = AUTH_TOKEN_ENV) -> bytes | None:
    """The shared secret: the stripped contents of the file ``path`` if given, else of the
    environment variable ``env`` if set, else None. At least 16 characters (ValueError)."""
    if path is not None and str(path) != "":
        try:
            with open(str(path), "rb") as f:
                token = f.read(1 << 16).strip()
        except OSError as exc:
            raise ValueError("cannot read the authentication token file {}: {}".format(
                path, exc.strerror or exc)) from None
        where = "the token file {}".format(path)
    elif env and os.environ.get(env):
        token = os.environ[env].strip().encode("utf-8")
        where = "${}".format(env)
    else:
        return None
    if len(token) < MIN_AUTH_TOKEN_CHARS:
        raise ValueError("the authentication token in {} has {} characters; use at least {} (e.g. "
                         "`python -c \"import secrets; print(secrets.token_hex(32))\"`)".format(
                             where, len(token), MIN_AUTH_TOKEN_CHARS))
    return token


def auth_digest(token: bytes, role: str, challenge: str, nonce: str) -> str:
    """HMAC-SHA256 (hex) with which ``role`` ("client" / "server") proves it knows ``token``:
    over the server's ``challenge`` and the client's ``nonce`` (both hex)."""
    msg = "sbgrasp-detector-auth/1|{}|{}|{}".format(role, challenge, nonce).encode("ascii", "replace")
    return hmac.new(token, msg, hashlib.sha256).hexdigest()


# ----------------------------------------------------------------------------- observations


class PrivilegedInfo:
    """Ground truth about one object (the attributes of ``sbgrasp.core.PrivilegedObject``)."""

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
    On a server, ``deadline`` is the request's deadline (``time.monotonic()`` seconds, None
    elsewhere): a long detector may check :meth:`time_left_s` and stop early.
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
        self.deadline = None

    def time_left_s(self) -> float:
        """Seconds until the request's deadline (inf when it has none)."""
        return float("inf") if self.deadline is None else self.deadline - time.monotonic()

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
        """Points (N, 3) from the valid depth pixels (finite and > 0), in the camera or the world frame
        (the same computation as ``DetectorInput.point_cloud``)."""
        d = self.depth_m[::stride, ::stride]
        K = self.intrinsics
        v, u = np.nonzero(np.isfinite(d) & (d > 0))  # as sbgrasp.core.camera.depth_to_points_cam: 0, < 0, inf, nan dropped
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


def _wire_value(v):
    if isinstance(v, str):
        return np.array(v)
    if isinstance(v, bool):
        return np.bool_(v)
    if isinstance(v, float):
        return np.float64(v)
    return np.int64(v)


def _error_payload(message: str, error_type: str, error_kind: str, extra: dict | None = None):
    """An ERROR payload: the message only (``traceback`` stays empty: tracebacks go to the server's log)."""
    d = {"message": np.array(_reply_text(message)), "error_type": np.array(error_type),
         "error_kind": np.array(error_kind), "traceback": np.array(""),
         "wire_version": np.int64(SBGRASP_WIRE_VERSION)}
    for k, v in (extra or {}).items():
        d[k] = _wire_value(v)
    return pack_payload(d)


def _json_default(o):
    if hasattr(o, "item"):
        return o.item()
    if hasattr(o, "tolist"):
        return o.tolist()
    return str(o)


def _errnos(*names) -> frozenset:
    return frozenset(getattr(errno, n) for n in names if hasattr(errno, n))


# accept() failures: out of descriptors or memory (make room, go on), one connection's trouble (go on)
_NO_ROOM_ERRNOS = _errnos("EMFILE", "ENFILE", "ENOBUFS", "ENOMEM")
_ONE_CONNECTION_ERRNOS = _errnos("ECONNABORTED", "ECONNRESET", "EINTR", "EAGAIN", "EWOULDBLOCK", "EPROTO", "EPERM",
                                 "ENETDOWN", "ENETUNREACH", "ENOPROTOOPT", "EHOSTDOWN", "EHOSTUNREACH", "ENONET",
                                 "EOPNOTSUPP", "ETIMEDOUT")


def _set_async_exc(thread_id: int, exc) -> int:
    """Raise ``exc`` in the thread ``thread_id`` at its next bytecode (``exc=None`` clears a pending
    one); CPython only (returns 0 elsewhere): the threads it modified."""
    try:
        import ctypes

        fn = ctypes.pythonapi.PyThreadState_SetAsyncExc
        return int(fn(ctypes.c_ulong(thread_id), ctypes.py_object(exc) if exc is not None else None))
    except Exception:  # noqa: BLE001 - no ctypes / not CPython: cooperative deadlines only
        return 0


class _Conn:
    """One client connection's state: ``state`` is "handshake" (before HELLO_REPLY), "idle"
    (between messages), "reading" (a message arriving) or "busy" (its request at the detector)."""

    __slots__ = ("sock", "who", "state", "since", "opened", "hello", "busy_s", "challenge", "evicted")

    def __init__(self, sock, who: str):
        self.sock = sock
        self.who = who
        self.state = "handshake"
        self.opened = self.since = time.monotonic()
        self.hello = False
        self.busy_s = 0.0  # the detector's time spent on this connection's requests (fair service)
        self.challenge = None
        self.evicted = False


class _Job:
    """One DETECT request on its way through the scheduler."""

    __slots__ = ("obs", "conn", "deadline", "pixels", "seq", "state", "out", "error", "tb", "stats", "detect_s",
                 "done", "tid", "injected")

    def __init__(self, obs, conn, deadline: float, pixels: int):
        self.obs = obs
        self.conn = conn
        self.deadline = deadline
        self.pixels = int(pixels)
        self.seq = 0
        self.state = "queued"  # -> running -> done, or queued -> cancelled
        self.out = self.error = self.stats = None
        self.tb = ""
        self.detect_s = 0.0
        self.done = threading.Event()
        self.tid = None
        self.injected = False


class _Scheduler:
    """Detect calls on ``len(detectors)`` worker threads, each with its (fn, detector object).

    Waiting requests (at most ``max_queue``) are served least-served connection first (the
    detector seconds its earlier requests took), then smaller depth image first, then in order
    of arrival; so a client that sends expensive requests waits behind the others, not they
    behind it. :meth:`cancel` drops a waiting request or interrupts a running one.
    """

    def __init__(self, detectors: list, max_queue: int, log):
        self._detectors = detectors
        self._max_queue = int(max_queue)
        self._log = log
        self._cv = threading.Condition()
        self._pending = []
        self._current = [None] * len(detectors)
        self._seq = 0
        self._stop = False
        self._threads = []

    def start(self) -> None:
        for i in range(len(self._detectors)):
            t = threading.Thread(target=self._worker_main, args=(i,), daemon=True, name="sbgrasp-detect-{}".format(i))
            t.start()
            self._threads.append(t)

    def close(self) -> None:
        with self._cv:
            self._stop = True
            for job in self._pending:
                job.state = "cancelled"
                job.done.set()
            self._pending = []
            self._cv.notify_all()

    def load(self) -> tuple:
        """(running, waiting) requests."""
        with self._cv:
            return sum(j is not None for j in self._current), len(self._pending)

    def submit(self, job: _Job) -> bool:
        """Queue ``job``; False when ``max_queue`` requests already wait."""
        with self._cv:
            if self._stop or len(self._pending) >= self._max_queue:
                return False
            self._seq += 1
            job.seq = self._seq
            self._pending.append(job)
            self._cv.notify()
            return True

    def cancel(self, job: _Job) -> str:
        """Stop working on ``job``: "dropped" (it was waiting), "interrupted" (a RequestCancelled
        was raised in its detect call), "uninterruptible" (that is not possible here) or "done"."""
        with self._cv:
            if job.state == "queued":
                self._pending.remove(job)
                job.state = "cancelled"
                job.done.set()
                return "dropped"
            if job.state == "running" and job.tid is not None:
                if job.injected:
                    return "interrupted"
                job.injected = True
                n = _set_async_exc(job.tid, RequestCancelled)
                if n > 1:  # never expected: undo
                    _set_async_exc(job.tid, None)
                return "interrupted" if n == 1 else "uninterruptible"
            return "done"

    # -- workers

    def _worker_main(self, idx: int) -> None:
        me = threading.get_ident()
        while True:
            try:
                if not self._worker_loop(idx, me):
                    return
            except RequestCancelled:  # landed outside the detect call: finish the job here
                self._finish(idx, me, None, RequestCancelled(), "", None, 0.0)
            except Exception as exc:  # noqa: BLE001 - a bug here must not cost the worker
                self._log("detect worker {}: internal error {}: {}".format(idx, type(exc).__name__, exc), True)
                self._finish(idx, me, None, exc, "", None, 0.0)

    def _worker_loop(self, idx: int, me: int) -> bool:
        fn, det = self._detectors[idx]
        while True:
            with self._cv:
                while not self._pending and not self._stop:
                    self._cv.wait()
                if self._stop:
                    return False
                job = min(self._pending, key=lambda j: (j.conn.busy_s, j.pixels, j.seq))
                self._pending.remove(job)
                job.state = "running"
                job.tid = me
                self._current[idx] = job
            out = stats = error = None
            tb = ""
            t0 = time.perf_counter()
            try:
                try:
                    out = fn(job.obs)
                    stats = getattr(det, "last_stats", None)
                    stats = dict(stats) if stats else None
                except RequestCancelled:
                    error = RequestCancelled()
                except Exception as exc:  # noqa: BLE001 - the detector's failure goes back to the client
                    error = exc
                    tb = "".join(traceback.format_tb(exc.__traceback__))
            except RequestCancelled:  # landed in the handlers above
                error = RequestCancelled()
            self._finish(idx, me, out, error, tb, stats, time.perf_counter() - t0)

    def _finish(self, idx: int, me: int, out, error, tb: str, stats, detect_s: float) -> None:
        with self._cv:
            job = self._current[idx]
            self._current[idx] = None
            if job is not None:
                injected = job.injected
                job.tid = None
                if job.state == "running":
                    job.state = "done"
                    job.out, job.error, job.tb, job.stats, job.detect_s = out, error, tb, stats, detect_s
                    job.conn.busy_s += detect_s
                if injected:
                    _set_async_exc(me, None)  # a RequestCancelled not yet raised must not hit the next job
                job.done.set()


class DetectorServer:
    """A detector behind a listening socket (``docs/guide/remote_detectors.md``: the protocol,
    the limits, authentication, tunnels).

    ``detect``: a function ``observation -> (N, 17) array`` (None counts as no grasp), or an
    object with such a ``detect`` method (and optionally ``name``, ``privileged`` and a
    ``last_stats`` dict, sent along with each reply), or a list of such objects, one per worker
    thread. ``workers``: detect calls that run at once (default 1; with one detector object,
    more than one needs ``concurrent=True``, which says the object is thread-safe and defaults
    to 4 workers). ``limits``: a :class:`ServerLimits` (``max_message_bytes``, if given,
    overrides its field). ``auth_token``: a shared secret (bytes; :func:`load_auth_token`)
    that every client must prove it knows (HMAC challenge in the handshake).
    ``ground_truth_dirs``: the folders whose files a request's ``privileged_mesh_paths`` may
    name (default: none, so a request names no file on this machine). The socket is bound when
    the server is built (``port=0`` picks a free port: read :attr:`port`); :meth:`serve_forever`
    blocks, :meth:`start` serves from a background thread, :meth:`close` stops; :attr:`failure`
    is the error that stopped it, if one did. ``inputs``: the optional images the detector uses
    (of ``OPTIONAL_INPUTS``); the client sends only those.
    """

    def __init__(self, detect, port: int = DEFAULT_PORT, host: str = DEFAULT_HOST, name: str | None = None,
                 version: str = "", privileged: bool | None = None, allow_remote: bool = False,
                 max_message_bytes: int | None = None, concurrent: bool = False,
                 inputs=OPTIONAL_INPUTS, quiet: bool = False, log=None, limits: ServerLimits | None = None,
                 workers: int | None = None, auth_token=None, ground_truth_dirs=()):
        objs = list(detect) if isinstance(detect, (list, tuple)) else [detect]
        if not objs:
            raise ValueError("detect must be a detector, or a non-empty list of them (one per worker)")
        pairs = []
        for obj in objs:
            fn = getattr(obj, "detect", None)
            if fn is None or not callable(fn):
                fn = obj
            if not callable(fn):
                raise TypeError("detect must be a function observation -> (N, 17) array, or an object with .detect")
            pairs.append((fn, obj))
        if len(pairs) > 1:
            if workers is not None and int(workers) != len(pairs):
                raise ValueError("workers={} but {} detector objects were given (one per worker)".format(
                    workers, len(pairs)))
            workers = len(pairs)
        else:
            workers = int(workers) if workers is not None else (4 if concurrent else 1)
            if workers < 1:
                raise ValueError("workers must be at least 1, got {}".format(workers))
            if workers > 1 and not concurrent:
                raise ValueError("workers={} with one detector object needs concurrent=True (it says the detector "
                                 "is thread-safe); or pass one detector object per worker".format(workers))
        if host is None or str(host).strip() == "":
            raise ValueError("host must be an address; give 0.0.0.0 (with allow_remote=True) to listen on all")
        host = str(host)
        if not _is_loopback(host) and not allow_remote:
            raise ValueError(
                "refusing to listen on {}: anyone who can reach it could run the detector; it binds to 127.0.0.1 "
                "unless allow_remote=True (--allow-remote) is given (with a shared secret, --auth-token-file; an "
                "SSH tunnel to 127.0.0.1 is the safer way to reach another machine)".format(host))
        limits = ServerLimits() if limits is None else limits
        if not isinstance(limits, ServerLimits):
            raise TypeError("limits must be a ServerLimits, got {!r}".format(type(limits).__name__))
        if max_message_bytes is not None and int(max_message_bytes) != limits.max_message_bytes:
            limits = limits.replace(max_message_bytes=int(max_message_bytes))
        inputs = tuple(inputs) if not isinstance(inputs, str) else tuple(i for i in inputs.split(",") if i)
        unknown = [i for i in inputs if i not in OPTIONAL_INPUTS]
        if unknown:
            raise ValueError("inputs must be among {}, got {}".format(", ".join(OPTIONAL_INPUTS), ", ".join(unknown)))
        if isinstance(auth_token, str):
            auth_token = auth_token.encode("utf-8")
        if auth_token is not None and len(auth_token) < MIN_AUTH_TOKEN_CHARS:
            raise ValueError("auth_token must have at least {} characters".format(MIN_AUTH_TOKEN_CHARS))
        if isinstance(ground_truth_dirs, (str, bytes)) or hasattr(ground_truth_dirs, "__fspath__"):
            ground_truth_dirs = [ground_truth_dirs]
        roots = []
        for d in ground_truth_dirs or ():
            r = os.path.realpath(os.fspath(d))
            if not os.path.isdir(r):
                raise ValueError("ground-truth directory {} is not a directory".format(d))
            roots.append(r)
        self.inputs = tuple(i for i in OPTIONAL_INPUTS if i in inputs)
        self._detector = objs[0]
        self._fn = pairs[0][0]
        self.name = str(name or getattr(objs[0], "name", None) or getattr(pairs[0][0], "__name__", None) or "detector")
        self.version = str(version)
        if privileged is None:
            privileged = bool(getattr(objs[0], "privileged", False))
        self.privileged = bool(privileged)
        self.host = host
        self.allow_remote = bool(allow_remote)
        self.limits = limits
        self.max_message_bytes = limits.max_message_bytes
        self.concurrent = bool(concurrent)
        self.workers = workers
        self.ground_truth_dirs = tuple(roots)
        self.quiet = bool(quiet)
        self._token = auth_token
        self._log = log
        self._stop = threading.Event()
        self._conns = set()
        self._conns_lock = threading.Lock()
        self._threads = []
        self._thread = None
        self._sched = _Scheduler([pairs[i % len(pairs)] for i in range(workers)], limits.max_queue, self._say)
        self._log_lock = threading.Lock()
        self._log_window = (time.monotonic(), 0, 0)  # window start, lines, suppressed
        self._reserve_fd = None
        self._fd_cap = limits.max_connections  # lowered when the descriptor limit is met first
        b"sbgw".decode("cp437")  # zipfile's codec for member names, imported now, not when descriptors run out
        self.failure = None  # the exception that stopped the server, if any
        self.requests = 0  # DETECT requests answered (grasps or error)
        self.refused = 0  # connections refused or closed to make room
        self._sock = self._bind(host, int(port), limits.backlog)
        self.port = int(self._sock.getsockname()[1])

    # -- setup

    @staticmethod
    def _bind(host: str, port: int, backlog: int = 128):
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
            sock.listen(backlog)
        except OSError as exc:
            sock.close()
            raise OSError(exc.errno, "cannot listen on {}:{}: {}".format(host, port, exc.strerror or exc)) from None
        sock.settimeout(0.25)  # the accept loop checks for close() this often
        return sock

    @property
    def address(self) -> str:
        h = self.host
        return "[{}]:{}".format(h, self.port) if ":" in h and not h.startswith("[") else "{}:{}".format(h, self.port)

    @property
    def auth(self) -> str:
        """The authentication clients must pass: "hmac-sha256" or "none"."""
        return AUTH_SCHEME if self._token is not None else "none"

    def info(self) -> dict:
        """The HELLO_REPLY entries (also what a client records about this server)."""
        d = {"wire_version": SBGRASP_WIRE_VERSION, "name": self.name, "version": self.version, "frame": FRAME,
             "camera_convention": CAMERA_CONVENTION, "grasp_format": GRASP_FORMAT, "privileged": self.privileged,
             "max_message_bytes": self.max_message_bytes, "inputs": ",".join(self.inputs),
             "server": SERVER_SOFTWARE, "auth": self.auth, "workers": self.workers}
        d.update(self.limits.hello_entries())
        return d

    def _say(self, msg: str, force: bool = False) -> None:
        if self._log is not None:
            self._log(msg)
        elif force or not self.quiet:
            print("[sbgrasp serve] " + msg, file=sys.stderr, flush=True)

    def _c(self, value) -> str:
        """Client text for the log: escaped, cut to ``log_text_chars``."""
        return clean_text(value, self.limits.log_text_chars)

    def _say_client(self, msg: str, force: bool = False) -> None:
        """A line a client caused: escaped as a whole, and at most ``log_lines_per_minute`` of them."""
        now = time.monotonic()
        note = None
        with self._log_lock:
            start, lines, suppressed = self._log_window
            if now - start >= 60.0:
                if suppressed:
                    note = "({} more client log lines suppressed in the last minute: log_lines_per_minute={})".format(
                        suppressed, self.limits.log_lines_per_minute)
                start, lines, suppressed = now, 0, 0
            if lines >= self.limits.log_lines_per_minute:
                self._log_window = (start, lines, suppressed + 1)
                return
            self._log_window = (start, lines + 1, suppressed)
        if note:
            self._say(note, force)
        self._say(clean_text(msg, 8 * self.limits.log_text_chars), force)

    # -- running

    def announce(self) -> None:
        """Print the start line (and the warning for a non-loopback address)."""
        L = self.limits
        self._say("serving detector {!r} (version {!r}{}) on {} - wire version {}, max message {} bytes, {}; "
                  "connect with --detector remote:{}".format(
                      self.name, self.version, ", privileged" if self.privileged else "", self.address,
                      SBGRASP_WIRE_VERSION, self.max_message_bytes,
                      "one detect call at a time" if self.workers == 1 else "{} detect calls at once{}".format(
                          self.workers, " (shared detector)" if self.concurrent else ""), self.address))
        self._say("limits: {} connections, timeouts {:g} s handshake / {:g} s idle / {:g} s per message, images up "
                  "to {} pixels, workspace up to {:g} m, {:g} s per request, {} requests waiting; authentication: {}"
                  "{}".format(L.max_connections, L.handshake_timeout_s, L.idle_timeout_s, L.read_timeout_s,
                              L.max_image_pixels, L.max_workspace_extent_m, L.max_detect_s, L.max_queue, self.auth,
                              "; ground truth read from {}".format(", ".join(self.ground_truth_dirs))
                              if self.ground_truth_dirs else ""))
        if not _is_loopback(self.host):
            if self._token is None:
                self._say("WARNING: listening on {}, which other machines can reach, without authentication: anyone "
                          "who can connect can send observations to this detector and read its grasps. Give a shared "
                          "secret (--auth-token-file), use a trusted network only, or prefer an SSH tunnel.".format(
                              self.address), force=True)
            else:
                self._say("WARNING: listening on {}, which other machines can reach; clients must prove the shared "
                          "secret, but the traffic is not encrypted (use an SSH tunnel or stunnel for that)".format(
                              self.address), force=True)
        try:
            import resource

            soft = resource.getrlimit(resource.RLIMIT_NOFILE)[0]
            if 0 < soft < L.max_connections + 32:
                self._say("note: the descriptor limit (RLIMIT_NOFILE={}) is below max_connections={} plus room; "
                          "when descriptors run out the server closes the longest-idle connection".format(
                              soft, L.max_connections), force=True)
        except (ImportError, OSError, ValueError):
            pass

    def serve_forever(self, announce: bool = True) -> None:
        """Accept and serve clients until :meth:`close` (or Ctrl-C, which closes and returns);
        raises :class:`ServerFailed` when the listening socket fails."""
        if announce:
            self.announce()
        self._serve_loop()
        if self.failure is not None:
            raise ServerFailed("the detector server on {} stopped: {}: {}".format(
                self.address, type(self.failure).__name__, self.failure)) from self.failure

    def start(self, announce: bool = False) -> "DetectorServer":
        """Serve from a daemon thread; returns self (``running`` says whether it still serves)."""
        if announce:
            self.announce()
        self._thread = threading.Thread(target=self._serve_loop, daemon=True, name="sbgrasp-serve-accept")
        self._thread.start()
        return self

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def wait(self, timeout: float | None = None) -> bool:
        """Wait for a :meth:`start` ed server to stop; True once it has."""
        if self._thread is not None:
            self._thread.join(timeout)
        return not self.running

    def _serve_loop(self) -> None:
        try:
            self._reserve_fd = os.open(os.devnull, os.O_RDONLY)
        except OSError:
            self._reserve_fd = None
        self._sched.start()
        try:
            while not self._stop.is_set():
                try:
                    conn, peer = self._sock.accept()
                except socket.timeout:
                    continue
                except OSError as exc:
                    if self._stop.is_set():
                        break
                    if exc.errno in _NO_ROOM_ERRNOS:
                        self._no_room(exc)
                        continue
                    if exc.errno in _ONE_CONNECTION_ERRNOS:
                        continue
                    self.failure = exc
                    self._say("the listening socket failed ({}: {}); the server stops".format(
                        type(exc).__name__, exc), force=True)
                    break
                try:
                    self._admit(conn, peer)
                except Exception as exc:  # noqa: BLE001 - one connection's trouble, not the server's
                    self._say_client("could not serve a new connection: {}: {}".format(type(exc).__name__, exc), True)
                    self._close_quietly(conn)
                    time.sleep(0.01)
        except KeyboardInterrupt:
            self._say("interrupted; stopping", force=True)
        except BaseException as exc:  # noqa: BLE001 - anything else ends the server: say so, exit non-zero
            self.failure = exc
            self._say("the accept loop failed ({}: {}); the server stops".format(type(exc).__name__, exc), force=True)
        finally:
            self.close()

    @staticmethod
    def _close_quietly(sock) -> None:
        try:
            sock.close()
        except OSError:
            pass

    def _pick_victim(self):
        """The connection to close to make room: one that has not finished its handshake, else the
        one idle longest; None when every connection is reading or at the detector. Under _conns_lock."""
        best = None
        for c in self._conns:
            if c.evicted or (c.hello and c.state != "idle"):
                continue
            key = (c.hello, c.since)
            if best is None or key < best[0]:
                best = (key, c)
        return None if best is None else best[1]

    def _evict(self, c: _Conn, why: str) -> None:
        c.evicted = True
        self.refused += 1
        self._say_client("client {}: closing its {} connection {}".format(
            c.who, "idle" if c.hello else "unfinished", why))
        try:
            c.sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass

    def _refuse(self, sock, why: str) -> None:
        """Tell a connection the server is busy, without waiting on it, and close it."""
        self.refused += 1
        try:
            sock.setblocking(False)
            payload = _error_payload("server busy: {}; try again later".format(why), "ServerBusy", "busy")
            sock.send(HEADER.pack(MAGIC, SBGRASP_WIRE_VERSION, KIND_ERROR, len(payload)) + bytes(payload))
            sock.shutdown(socket.SHUT_WR)
            while sock.recv(65536):  # what has arrived already, so that close() does not reset the reply
                pass
        except OSError:
            pass
        self._close_quietly(sock)

    def _admit(self, sock, peer) -> None:
        who = "{}:{}".format(peer[0], peer[1]) if isinstance(peer, tuple) and len(peer) >= 2 else str(peer)
        c = _Conn(sock, who)
        cap = min(self.limits.max_connections, self._fd_cap)
        victim = None
        with self._conns_lock:
            full = sum(not x.evicted for x in self._conns) >= cap
            if full:
                victim = self._pick_victim()
            if not full or victim is not None:
                self._conns.add(c)
        if full and victim is None:
            self._say_client("refusing a connection from {}: {} connections open, all of them busy "
                             "(max_connections={})".format(who, cap, cap))
            self._refuse(sock, "{} connections are open and busy (max_connections)".format(cap))
            return
        if victim is not None:
            self._evict(victim, "to make room (max_connections={})".format(cap))
        t = threading.Thread(target=self._handle, args=(c,), daemon=True, name="sbgrasp-serve-{}".format(who))
        try:
            t.start()
        except BaseException:
            with self._conns_lock:
                self._conns.discard(c)
            raise
        with self._conns_lock:
            self._threads = [x for x in self._threads if x.is_alive()] + [t]

    def _no_room(self, exc: OSError) -> None:
        """accept() ran out of descriptors (or memory): from now on serve at most 16 fewer
        connections than are open (room for files and sockets the detector opens), closing the
        longest-idle ones down to that; if none can be closed, take the waiting connection with
        the reserve descriptor and refuse it. Never stop serving."""
        victims = []
        with self._conns_lock:
            open_now = sum(not x.evicted for x in self._conns)
            if exc.errno in (errno.EMFILE, errno.ENFILE) and open_now - 16 < self._fd_cap:
                self._fd_cap = max(1, open_now - 16)
                lowered = True
            else:
                lowered = False
            while open_now - len(victims) > self._fd_cap or not victims:
                v = self._pick_victim()
                if v is None:
                    break
                v.evicted = True  # (so that _pick_victim moves on; _evict logs and closes it)
                victims.append(v)
        self._say_client("cannot accept a connection: {} with {} connections open; {}{}".format(
            exc.strerror or exc, open_now, "serving at most {} connections from now on; ".format(self._fd_cap)
            if lowered else "", "closing {} idle ones".format(len(victims)) if victims else "refusing the waiting one"),
            True)
        if victims:
            for v in victims:
                self._evict(v, "to free a descriptor")
            time.sleep(0.02)
            return
        if self._reserve_fd is not None:
            os.close(self._reserve_fd)
            self._reserve_fd = None
            try:
                sock, _ = self._sock.accept()
                self._refuse(sock, "out of descriptors")
            except OSError:
                pass
            finally:
                try:
                    self._reserve_fd = os.open(os.devnull, os.O_RDONLY)
                except OSError:
                    self._reserve_fd = None
        time.sleep(0.05)

    def close(self) -> None:
        """Stop accepting, drop the connected clients and close the socket."""
        self._stop.set()
        self._close_quietly(self._sock)
        self._sched.close()
        with self._conns_lock:
            conns = list(self._conns)
            threads = list(self._threads)
        for c in conns:
            try:
                c.sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
        if self._reserve_fd is not None:
            try:
                os.close(self._reserve_fd)
            except OSError:
                pass
            self._reserve_fd = None
        me = threading.current_thread()
        for t in threads + ([self._thread] if self._thread is not None else []):
            if t is not me and t.is_alive():
                t.join(timeout=2.0)

    def __enter__(self) -> "DetectorServer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- one client

    def _send(self, c: _Conn, kind: int, payload: bytes) -> None:
        c.sock.settimeout(self.limits.read_timeout_s)  # a client that does not read cannot hold the thread
        write_message(c.sock, kind, payload)

    def _send_error(self, c: _Conn, message: str, error_type: str, error_kind: str, extra: dict | None = None) -> None:
        self._send(c, KIND_ERROR, _error_payload(message, error_type, error_kind, extra))

    def _handle(self, c: _Conn) -> None:
        sock, who, L = c.sock, c.who, self.limits
        try:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        except OSError:
            pass
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                c.state, c.since = ("idle" if c.hello else "handshake"), now
                if c.hello:
                    wait_s, what = L.idle_timeout_s, "sent no message for {:g} s (idle_timeout_s)".format(
                        L.idle_timeout_s)
                else:
                    wait_s = c.opened + L.handshake_timeout_s - now
                    what = "did not finish its handshake within {:g} s (handshake_timeout_s)".format(
                        L.handshake_timeout_s)
                try:
                    if wait_s <= 0:
                        raise socket.timeout("timed out")
                    sock.settimeout(wait_s)
                    first = sock.recv(HEADER_BYTES)
                except socket.timeout:
                    self._say_client("client {} {}; closing the connection".format(who, what))
                    return
                if not first:
                    return
                if c.hello:
                    c.state = "reading"
                deadline = time.monotonic() + L.read_timeout_s
                if not c.hello:
                    deadline = min(deadline, c.opened + L.handshake_timeout_s)
                limit = L.max_message_bytes if c.hello else L.max_hello_bytes
                try:
                    version, kind, n = parse_header(recv_exact(sock, HEADER_BYTES, deadline, first), limit)
                    if version == SBGRASP_WIRE_VERSION:
                        payload = b""
                        if c.hello and kind == KIND_DETECT and n > 4096:
                            payload = recv_exact(sock, 4096, deadline)
                            shape = peek_depth_shape(payload)
                            if shape is not None and shape[0] * shape[1] > L.max_image_pixels:
                                self._refuse_early(c, shape)
                                return
                        payload = recv_exact(sock, n, deadline, payload) if n else b""
                except MessageTooLarge as exc:
                    why = str(exc) if c.hello else "{} before the handshake (max_hello_bytes)".format(exc)
                    self._say_client("client {}: {}; closing the connection".format(who, why))
                    self._send_error(c, "request refused: {}".format(why), "MessageTooLarge", "protocol")
                    self._linger_close(sock)
                    return
                except WireFormatError as exc:
                    self._say_client("client {}: {}; closing the connection".format(who, exc))
                    return
                except socket.timeout:
                    self._say_client("client {}: a message did not arrive within {:g} s ({}); closing the "
                                     "connection".format(who, L.read_timeout_s if c.hello else L.handshake_timeout_s,
                                                         "read_timeout_s" if c.hello else "handshake_timeout_s"))
                    return
                if version != SBGRASP_WIRE_VERSION:
                    msg = ("wire version mismatch: this server ({}) speaks version {}, the client sent version {}; "
                           "use matching versions of sbgrasp / remote_server.py on both sides".format(
                               SERVER_SOFTWARE, SBGRASP_WIRE_VERSION, version))
                    self._say_client("client {}: {}".format(who, msg))
                    self._send_error(c, msg, "WireVersionError", "protocol")
                    self._linger_close(sock)
                    return
                try:
                    arrays = unpack_payload(payload, limit, L.max_members, L.max_npy_header_bytes)
                except WireFormatError as exc:
                    self._send_error(c, "malformed {} message: {}".format(KIND_NAMES.get(kind, kind), exc),
                                     type(exc).__name__, "protocol")
                    continue
                finally:
                    payload = None
                try:
                    if kind == KIND_HELLO:
                        if not self._hello(c, arrays):
                            return
                    elif kind == KIND_DETECT:
                        if not c.hello:
                            self._send_error(c, "send HELLO before DETECT", "WireFormatError", "protocol")
                            continue
                        if not self._detect(c, arrays):
                            return
                    else:
                        self._send_error(c, "unknown message kind {}".format(kind), "WireFormatError", "protocol")
                except WireFormatError as exc:
                    self._send_error(c, "malformed {} message: {}".format(KIND_NAMES.get(kind, kind), exc),
                                     type(exc).__name__, "protocol")
        except (ConnectionError, OSError) as exc:
            if not self._stop.is_set() and not c.evicted:
                self._say_client("client {}: connection lost ({})".format(who, exc))
        except Exception as exc:  # noqa: BLE001 - a bug here must cost one connection, not the server
            self._say_client("client {}: closing the connection after an internal error: {}: {}\n{}".format(
                who, type(exc).__name__, self._c(exc), traceback.format_exc()), force=True)
        finally:
            with self._conns_lock:
                self._conns.discard(c)
            self._close_quietly(sock)

    def _refuse_early(self, c: _Conn, shape: tuple) -> None:
        """Refuse an image over max_image_pixels from its header, without receiving the rest."""
        H, W = shape
        msg = ("request refused: the depth image is {} x {} = {} pixels, over this server's max_image_pixels={} "
               "(stated in its HELLO reply); the rest of the message was not read and the connection is "
               "closed".format(W, H, H * W, self.limits.max_image_pixels))
        self._say_client("client {}: {}".format(c.who, msg))
        self._send_error(c, msg, "LimitExceeded", "protocol")
        self._linger_close(c.sock)

    def _linger_close(self, sock) -> None:
        """Close after an error reply without resetting it away: stop writing, drain briefly."""
        try:
            sock.shutdown(socket.SHUT_WR)
            sock.settimeout(0.5)
            end = time.monotonic() + 1.0
            while time.monotonic() < end and sock.recv(_RECV_CHUNK):
                pass
        except OSError:
            pass

    def _hello(self, c: _Conn, arrays: dict) -> bool:
        """Answer a HELLO (with the authentication challenge first, if the server has a token);
        False when the connection must close."""
        client_version = integer(arrays, "wire_version", SBGRASP_WIRE_VERSION)
        if client_version != SBGRASP_WIRE_VERSION:
            self._send_error(c, "wire version mismatch: this server speaks version {}, the client's HELLO says "
                             "version {}".format(SBGRASP_WIRE_VERSION, client_version), "WireVersionError", "protocol")
            self._linger_close(c.sock)
            return False
        client_name = text(arrays, "client", "unknown client")
        extra = {}
        if self._token is not None:
            if "auth_response" not in arrays or c.challenge is None:
                if c.challenge is not None:  # a second HELLO without the answer
                    self._send_error(c, "authentication failed: no answer to the challenge", "AuthFailed", "auth")
                    self._linger_close(c.sock)
                    return False
                c.challenge = os.urandom(32).hex()
                self._send_error(c, "this detector server requires authentication ({}): give the client the "
                                 "shared secret (--detector-arg auth_token_file=PATH, or ${})".format(
                                     AUTH_SCHEME, AUTH_TOKEN_ENV), "AuthRequired", "auth",
                                 {"auth_challenge": c.challenge, "auth_scheme": AUTH_SCHEME})
                return True
            response = text(arrays, "auth_response")
            nonce = text(arrays, "auth_nonce")
            ok = 16 <= len(nonce) <= 128 and all(ch in "0123456789abcdef" for ch in nonce)
            expected = auth_digest(self._token, "client", c.challenge, nonce)
            if not (ok and hmac.compare_digest(expected.encode("ascii"), response.encode("utf-8", "replace"))):
                self._say_client("client {} ({}): authentication failed; closing the connection".format(
                    c.who, self._c(client_name)), True)
                self._send_error(c, "authentication failed: the client's token is not this server's", "AuthFailed",
                                 "auth")
                self._linger_close(c.sock)
                return False
            extra["auth_proof"] = auth_digest(self._token, "server", c.challenge, nonce)
        self._say_client("client {} connected ({})".format(c.who, self._c(client_name)))
        reply = dict(self.info())
        reply.update(extra)
        self._send(c, KIND_HELLO_REPLY, pack_payload({k: _wire_value(v) for k, v in reply.items()}))
        c.hello = True
        return True

    def check_request(self, obs: Observation) -> None:
        """Refuse (:class:`LimitExceeded`) a request over the limits; resolve its mesh paths
        inside the ground-truth directories (refused outside them)."""
        L = self.limits
        H, W = obs.depth_m.shape
        if H * W > L.max_image_pixels:
            raise LimitExceeded("the depth image is {} x {} = {} pixels, over this server's max_image_pixels={} "
                                "(stated in its HELLO reply)".format(W, H, H * W, L.max_image_pixels))
        lo, hi = np.asarray(obs.workspace_min_m), np.asarray(obs.workspace_max_m)
        if np.any(hi < lo):
            raise WireFormatError("the workspace box is inverted: workspace_min_m {} is above workspace_max_m {} "
                                  "on some axis".format(tuple(lo), tuple(hi)))
        extent = float(np.max(hi - lo))
        if extent > L.max_workspace_extent_m:
            raise LimitExceeded("the workspace box spans {:.4g} m on its longest axis, over this server's "
                                "max_workspace_extent_m={:g} m (stated in its HELLO reply)".format(
                                    extent, L.max_workspace_extent_m))
        if len(obs.privileged) > L.max_privileged_objects:
            raise LimitExceeded("the request has {} ground-truth objects, over this server's "
                                "max_privileged_objects={}".format(len(obs.privileged), L.max_privileged_objects))
        for i, o in enumerate(obs.privileged):
            if o.mesh_path:
                o.mesh_path = self._ground_truth_path(o.mesh_path, i)

    def _ground_truth_path(self, path: str, i: int) -> str:
        if not self.ground_truth_dirs:
            raise LimitExceeded("privileged_mesh_paths[{}] names a file, but this server opens no file a request "
                                "names (it was started without a ground-truth directory, --ground-truth-dir DIR); "
                                "send ground truth in the request's arrays only".format(i))
        refused = LimitExceeded("privileged_mesh_paths[{}] is outside this server's ground-truth directories; "
                                "it opens no other file".format(i))
        if "\x00" in path or len(path) > 4096:
            raise refused
        inside = None
        for root in self.ground_truth_dirs:
            full = os.path.realpath(path if os.path.isabs(path) else os.path.join(root, path))
            if full == root or full.startswith(root.rstrip(os.sep) + os.sep):
                if os.path.isfile(full):
                    return full
                inside = inside or full
        if inside is None:
            raise refused
        return inside

    def _detect(self, c: _Conn, arrays: dict) -> bool:
        """Answer a DETECT; False when the client has gone (the connection closes)."""
        self.requests += 1
        arrived = time.monotonic()
        try:
            obs = decode_observation(arrays)
            self.check_request(obs)
            budget = self.limits.max_detect_s
            if "deadline_s" in arrays:
                budget = min(budget, max(0.0, number(arrays, "deadline_s")))
        except LimitExceeded as exc:
            self._say_client("client {}: request refused: {}".format(c.who, exc))
            self._send_error(c, "request refused: {}".format(exc), "LimitExceeded", "protocol")
            return True
        except WireFormatError as exc:
            self._send_error(c, "malformed DETECT message: {}".format(exc), "WireFormatError", "protocol")
            return True
        arrays = None
        job = _Job(obs, c, arrived + budget, obs.depth_m.size)
        obs.deadline = job.deadline
        c.state = "busy"
        if not self._sched.submit(job):
            self._say_client("client {}: request refused: {} requests are waiting (max_queue)".format(
                c.who, self.limits.max_queue))
            self._send_error(c, "server busy: {} requests are waiting for the detector (max_queue); try again "
                             "later".format(self.limits.max_queue), "ServerBusy", "busy")
            return True
        outcome = self._wait(c, job)
        if outcome in ("gone", "stopped"):
            if outcome == "gone":
                self._say_client("client {} left while its request (trial {} attempt {}) was {}; the server stopped "
                                 "working on it".format(c.who, obs.trial, obs.attempt,
                                                        "running" if job.tid is not None else "waiting"))
            return False
        if outcome == "deadline" or isinstance(job.error, RequestCancelled):
            how = self._sched.cancel(job)
            self._say_client("client {}: trial {} attempt {} passed its deadline of {:g} s; {}".format(
                c.who, obs.trial, obs.attempt, budget,
                "it was interrupted" if how == "interrupted" else "it never started" if how == "dropped"
                else "it is inside a call that cannot be interrupted and stops when that call returns"
                if how == "uninterruptible" else "it had just finished"))
            self._send_error(c, "the detector did not answer within {:g} s (the request's deadline: the server's "
                             "max_detect_s={:g} s or the client's deadline_s); the server stopped working on it".format(
                                 budget, self.limits.max_detect_s), "DeadlineExceeded", "detector")
            return True
        if job.error is not None:
            exc = job.error
            self._say_client("trial {} attempt {}: detect raised {}: {}\n{}".format(
                obs.trial, obs.attempt, type(exc).__name__, self._c(exc),
                "".join("    | " + self._c(line) + "\n" for line in job.tb.splitlines())).rstrip())
            self._send_error(c, "{}: {}".format(type(exc).__name__, exc), type(exc).__name__, "detector")
            return True
        out = job.out
        try:
            grasps = np.zeros((0, GRASP_ROW_LEN)) if out is None else np.asarray(out, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            self._send_error(c, "detect returned {} which is not a numeric (N, 17) array ({})".format(
                type(out).__name__, exc), type(exc).__name__, "detector")
            return True
        reply = {"grasps": grasps, "detect_s": np.float64(job.detect_s)}
        if job.stats:
            try:
                reply["stats_json"] = np.array(json.dumps(job.stats, default=_json_default))
            except (TypeError, ValueError, RecursionError):
                pass
        payload = pack_payload(reply)
        if len(payload) > self.max_message_bytes:
            self._send_error(c, "the reply ({} grasps, {} bytes) is over the server's max_message_bytes={}".format(
                len(grasps), len(payload), self.max_message_bytes), "MessageTooLarge", "protocol")
            return True
        self._send(c, KIND_GRASPS, payload)
        return True

    def _wait(self, c: _Conn, job: _Job) -> str:
        """Wait for ``job``: "done", "deadline", "gone" (the client closed) or "stopped" (the server)."""
        while True:
            left = job.deadline - time.monotonic()
            if job.done.wait(min(0.2, max(0.0, left))):
                return "done"
            if self._stop.is_set():
                self._sched.cancel(job)
                return "stopped"
            if time.monotonic() >= job.deadline:
                return "deadline"
            if self._client_gone(c.sock):
                self._sched.cancel(job)
                return "gone"

    @staticmethod
    def _client_gone(sock) -> bool:
        try:
            r, _, _ = select.select([sock], [], [], 0)
            if not r:
                return False
            sock.settimeout(0.0)
            return sock.recv(1, socket.MSG_PEEK) == b""
        except (BlockingIOError, InterruptedError):
            return False
        except (OSError, ValueError):
            return True


def serve(detect, port: int = DEFAULT_PORT, host: str = DEFAULT_HOST, name: str | None = None, version: str = "",
          privileged: bool = False, allow_remote: bool = False, max_message_bytes: int | None = None,
          concurrent: bool = False, inputs=OPTIONAL_INPUTS, quiet: bool = False, background: bool = False,
          limits: ServerLimits | None = None, workers: int | None = None, auth_token=None, ground_truth_dirs=()):
    """Serve ``detect`` (``observation -> (N, 17) array``, an object with ``.detect``, or a list
    of such objects, one per worker); the other arguments as for :class:`DetectorServer`.

    Blocks until Ctrl-C (raises :class:`ServerFailed` if the server cannot go on), or with
    ``background=True`` returns the running :class:`DetectorServer` (``.port``, ``.close()``).
    Binds to 127.0.0.1 unless ``allow_remote=True`` (any other ``host`` without it: ValueError).
    Exceptions inside ``detect`` go back to the client as ERROR replies (the message; the
    traceback goes to this server's log); the server keeps serving. ``privileged=True`` asks the
    harness for ground truth (sent only when the user also enables it on the client side).
    ``inputs``: the optional images ``detect`` uses, of ``("rgb", "segmentation")`` (default
    both; ``()`` for a depth-only detector halves the bytes per attempt).
    """
    first = detect[0] if isinstance(detect, (list, tuple)) and detect else detect
    server = DetectorServer(detect, port=port, host=host, name=name, version=version,
                            privileged=privileged or bool(getattr(first, "privileged", False)),
                            allow_remote=allow_remote, max_message_bytes=max_message_bytes,
                            concurrent=concurrent, inputs=inputs, quiet=quiet, limits=limits, workers=workers,
                            auth_token=auth_token, ground_truth_dirs=ground_truth_dirs)
    if background:
        server.announce()
        return server.start()
    server.serve_forever()
    return server
