"""Detectors served over a socket: the ``remote:HOST:PORT`` client and observation files.

A detector that cannot be imported next to sbgrasp (its own environment, its own machine) runs
in its own process behind :func:`serve` (from :mod:`sbgrasp.detectors.remote_server`, a single
file that needs only the standard library and numpy); the harness talks to it through a
:class:`RemoteDetector`, which implements the detector protocol (``name``, ``privileged``,
``detect(inp)``). The wire format, the server's limits and the authentication are documented in
``docs/guide/remote_detectors.md``.
Serving a detector the registry loads (``sbgrasp serve-detector``) is
:func:`sbgrasp.detectors.serving.serve_spec`: the registry loads this module for ``remote:``
specs, so the server side, which loads detectors through the registry, lives apart from it.

Client behaviour:

- Lazy: nothing connects until the first ``detect``, ``connect()``, ``config_dict()`` or a read
  of ``privileged`` (the runner reads it before the first attempt, so a server that is not
  there fails at load time). The handshake is recorded in :attr:`RemoteDetector.server_info`.
- Each try of a request (connect + handshake if needed, send, receive) must finish within
  ``timeout_s``; past it the connection is closed and :class:`RemoteTimeout` raised (a timeout is
  not retried: the server may still be busy with the request).
- A dropped connection (refused, reset, closed mid-reply, or found closed before sending) is
  re-opened and the request re-sent, up to ``retries`` times, ``retry_delay_s`` apart; then
  :class:`RemoteDetectorError` names host:port. After a reconnect the server must report the
  same detector (name, version, privileged) as at first, else :class:`RemoteProtocolError`.
- Replies are validated like any in-process detector's (:func:`sbgrasp.grasp.validate_grasp_array`,
  the same :class:`~sbgrasp.grasp.GraspFormatError` messages as
  :class:`sbgrasp.detectors.registry.CheckedDetector`) and sorted by score.
- An exception inside the served detector comes back as :class:`RemoteDetectError` (its
  message; the traceback stays in the server's log); a refused request, or a reply that is
  malformed in any way (however deeply nested its stats, more than ``max_grasps`` rows), as
  :class:`RemoteProtocolError` naming the server. A busy server (``ServerBusy``) is retried like
  a dropped connection.
- Limits the server states in its handshake (image pixels, workspace extent) are checked before
  sending; each request carries ``deadline_s`` (``timeout_s``), after which the
  server stops working on it.
- Authentication: with a shared secret (``auth_token_file``, else ``$SBGRASP_DETECTOR_TOKEN``)
  the client answers the server's HMAC challenge and checks the server's proof; a server that
  does not authenticate is then refused, and so is a server that asks for a secret the client
  lacks.
- Ground truth is sent only when the server declares a privileged detector AND the client was
  built with ``send_privileged=True``; a privileged server without it fails the handshake.
  Of the optional images (rgb, segmentation) only those the server asks for (``inputs``) are sent.
- ``last_stats`` holds the served detector's own ``last_stats`` (as in-process), ``last_timing``
  the client's encode / round trip / decode times and the server's ``detect_s``.
"""

from __future__ import annotations

import hmac
import json
import os
import select
import socket
import threading
import time
from pathlib import Path

import numpy as np

from sbgrasp.detectors.remote_server import (  # noqa: F401  (re-exported: the server API)
    CAMERA_CONVENTION,
    DEFAULT_HOST,
    AUTH_SCHEME,
    AUTH_TOKEN_ENV,
    DEFAULT_MAX_MESSAGE_BYTES,
    DEFAULT_PORT,
    FRAME,
    GRASP_FORMAT,
    KIND_DETECT,
    KIND_ERROR,
    KIND_GRASPS,
    KIND_HELLO,
    KIND_HELLO_REPLY,
    KIND_NAMES,
    MIN_MAX_MESSAGE_BYTES,
    OPTIONAL_INPUTS,
    SBGRASP_WIRE_VERSION,
    DetectorServer,
    LimitExceeded,
    MessageTooLarge,
    Observation,
    PeerClosed,
    WireFormatError,
    decode_observation,
    encode_observation,
    flag,
    auth_digest,
    integer,
    load_auth_token,
    number,
    pack_payload,
    read_message,
    read_observation,
    serve,
    ServerLimits,
    text,
    unpack_payload,
    write_message,
    write_observation,
)
from sbgrasp.grasp import GraspFormatError, sort_by_score, validate_grasp_array

SPEC_PREFIX = "remote:"
DEFAULT_MAX_GRASPS = 10000  # rows in one reply (the shipped detectors send at most a few hundred)
MAX_STATS_CHARS = 1 << 20  # the served detector's stats_json
MAX_STATS_DEPTH = 32


# ----------------------------------------------------------------------------- errors


class RemoteDetectorError(ConnectionError):
    """The remote detector cannot be reached or dropped the connection (after the retries)."""


class RemoteTimeout(RemoteDetectorError, TimeoutError):
    """The remote detector did not answer within ``timeout_s``."""


class RemoteProtocolError(RemoteDetectorError):
    """The server broke or refused the wire format: not an sbgrasp server, a message over a size
    limit, a malformed reply, another frame convention, or another detector after a reconnect."""


class RemoteVersionError(RemoteProtocolError):
    """The server speaks another wire version."""


class RemoteAuthError(RemoteProtocolError):
    """Authentication failed: a wrong or missing shared secret on either side."""


class RemoteBusy(RemoteDetectorError):
    """The server refused a connection or a request because it is full; retried like a drop."""


class RemoteDetectError(RuntimeError):
    """The served detector raised (its message and ``remote_traceback`` come from the server)."""

    def __init__(self, message: str, remote_type: str = "", remote_traceback: str = ""):
        super().__init__(message)
        self.remote_type = remote_type
        self.remote_traceback = remote_traceback


# ----------------------------------------------------------------------------- specs


def format_address(host: str, port: int) -> str:
    """``host:port`` (``[v6]:port`` for an IPv6 address)."""
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


def parse_remote_spec(spec: str) -> tuple[str, int]:
    """``"remote:HOST:PORT"`` (``remote:[::1]:PORT`` for IPv6) -> ``(host, port)``; ValueError if malformed."""
    if not isinstance(spec, str) or not spec.startswith(SPEC_PREFIX):
        raise ValueError(f"a remote detector spec is remote:HOST:PORT, got {spec!r}")
    rest = spec[len(SPEC_PREFIX):]
    if rest.startswith("["):
        host, sep, tail = rest[1:].partition("]")
        if not sep or not tail.startswith(":"):
            raise ValueError(f"remote detector spec {spec!r}: an IPv6 address is written remote:[ADDR]:PORT")
        port_s = tail[1:]
    else:
        host, sep, port_s = rest.rpartition(":")
        if not sep:
            raise ValueError(f"remote detector spec {spec!r} lacks the port: write remote:HOST:PORT "
                             f"(e.g. remote:127.0.0.1:{DEFAULT_PORT})")
        if ":" in host:
            raise ValueError(f"remote detector spec {spec!r}: write an IPv6 address in brackets, remote:[ADDR]:PORT")
    if not host:
        raise ValueError(f"remote detector spec {spec!r} lacks the host: write remote:HOST:PORT "
                         f"(e.g. remote:127.0.0.1:{port_s or DEFAULT_PORT})")
    try:
        port = int(port_s)
    except ValueError:
        raise ValueError(f"remote detector spec {spec!r}: the port {port_s!r} is not a number") from None
    if not 1 <= port <= 65535:
        raise ValueError(f"remote detector spec {spec!r}: the port {port} is outside 1..65535")
    return host, port


def load_remote(spec: str, **kwargs) -> "RemoteDetector":
    """A :class:`RemoteDetector` for ``remote:HOST:PORT``; ``kwargs`` are its options
    (``timeout_s``, ``retries``, ``send_privileged``, ``connect_timeout_s``, ``retry_delay_s``,
    ``max_message_bytes``, ``max_grasps``, ``auth_token_file``). Does not connect."""
    host, port = parse_remote_spec(spec)
    unknown = sorted(set(kwargs) - set(RemoteDetector.OPTIONS))
    if unknown:
        raise ValueError(f"unknown option(s) {', '.join(unknown)} for the remote detector {spec!r}; "
                         f"known: {', '.join(RemoteDetector.OPTIONS)}")
    return RemoteDetector(host, port, **kwargs)


# ----------------------------------------------------------------------------- observations


def observation_to_input(obs: Observation):
    """The :class:`~sbgrasp.detectors.base.DetectorInput` of a decoded observation."""
    from sbgrasp.detectors.base import DetectorInput, PrivilegedObject

    truth = [PrivilegedObject(name=o.name, body_id=o.body_id, T_world_obj=o.T_world_obj, mesh_path=o.mesh_path,
                              scale_class=o.scale_class, mass_kg=o.mass_kg) for o in obs.privileged]
    return DetectorInput(depth_m=obs.depth_m, intrinsics=obs.intrinsics, T_world_cam=obs.T_world_cam,
                         rgb=obs.rgb, segmentation=obs.segmentation, workspace_min_m=obs.workspace_min_m,
                         workspace_max_m=obs.workspace_max_m, privileged=truth, trial=obs.trial,
                         attempt=obs.attempt)


def save_observation(path, inp, include_privileged: bool = False) -> Path:
    """Write ``inp`` (a DetectorInput) as an observation file: the DETECT payload, a ``.npz``.

    Ground truth goes in only with ``include_privileged``; the scene probe never does.
    The parent folder is created; the file is written atomically (temp file + rename).
    """
    import os

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    write_observation(tmp, inp, include_privileged=include_privileged)
    os.replace(tmp, path)
    return path


def load_observation(path):
    """The DetectorInput of an observation file (``np.load(..., allow_pickle=False)``).

    Raises :class:`~sbgrasp.detectors.remote_server.WireFormatError` (a ValueError) for a file
    that is not one.
    """
    return observation_to_input(read_observation(path))


# ----------------------------------------------------------------------------- the client


_DROPPED = (PeerClosed, ConnectionError, OSError)


class RemoteDetector:
    """A detector served over a socket (``remote:HOST:PORT``); see the module docstring.

    ``timeout_s``: limit of each try of a request (connect, handshake, send, detect, reply);
    ``connect_timeout_s``: limit of the TCP connect within it; ``retries``: re-sends after a
    dropped connection, each after reconnecting; ``send_privileged``: send ground truth to a
    server that declares a privileged detector; ``max_message_bytes``: the largest message sent
    or received; ``max_grasps``: the most rows a reply may hold; ``auth_token_file``: a file with
    the shared secret (default: ``$SBGRASP_DETECTOR_TOKEN`` if set, else no authentication).
    """

    OPTIONS = ("timeout_s", "retries", "send_privileged", "connect_timeout_s", "retry_delay_s", "max_message_bytes",
               "max_grasps", "auth_token_file")
    rehearses = False  # a scene probe cannot cross the socket

    def __init__(self, host: str, port: int, timeout_s: float = 60.0, retries: int = 1, send_privileged: bool = False,
                 connect_timeout_s: float = 5.0, retry_delay_s: float = 0.5,
                 max_message_bytes: int = DEFAULT_MAX_MESSAGE_BYTES, max_grasps: int = DEFAULT_MAX_GRASPS,
                 auth_token_file: str | None = None):
        if not host:
            raise ValueError("RemoteDetector needs a host")
        port = int(port)
        if not 1 <= port <= 65535:
            raise ValueError(f"port {port} is outside 1..65535")
        if not float(timeout_s) > 0 or not float(connect_timeout_s) > 0:
            raise ValueError(f"timeout_s and connect_timeout_s must be positive, got {timeout_s}, {connect_timeout_s}")
        if int(retries) < 0:
            raise ValueError(f"retries must be >= 0, got {retries}")
        if int(max_message_bytes) < MIN_MAX_MESSAGE_BYTES:
            raise ValueError(f"max_message_bytes must be at least {MIN_MAX_MESSAGE_BYTES}, got {max_message_bytes}")
        if int(max_grasps) < 1:
            raise ValueError(f"max_grasps must be >= 1, got {max_grasps}")
        self.host = str(host).strip("[]")
        self.port = port
        self.address = format_address(self.host, port)
        self.name = SPEC_PREFIX + self.address
        self.timeout_s = float(timeout_s)
        self.connect_timeout_s = float(connect_timeout_s)
        self.retries = int(retries)
        self.retry_delay_s = float(retry_delay_s)
        self.send_privileged = bool(send_privileged)
        self.max_message_bytes = int(max_message_bytes)
        self.max_grasps = int(max_grasps)
        self.auth_token_file = str(auth_token_file) if auth_token_file else None
        self._token = load_auth_token(self.auth_token_file)  # ValueError: unreadable or too short
        self.server_info: dict | None = None  # the first handshake's HELLO_REPLY
        self.last_stats: dict | None = None   # the served detector's last_stats, when it sends them
        self.last_timing: dict = {}           # encode / round trip / server detect / decode seconds
        self.reconnects = 0
        self._sock = None
        self._lock = threading.RLock()

    # -- the detector protocol

    @property
    def privileged(self) -> bool:
        """Whether ground truth is sent: the server's detector is privileged (handshakes if needed)."""
        return bool(self.connect()["privileged"]) and self.send_privileged

    def detect(self, inp) -> np.ndarray:
        """Send ``inp`` (a DetectorInput or anything with its attributes), return the validated,
        score-sorted (N, 17) grasps in the camera frame."""
        with self._lock:
            t0 = time.perf_counter()
            info = self.connect()
            self._check_limits(inp, info)
            arrays = encode_observation(inp, include_privileged=self.privileged, inputs=info["inputs"])
            arrays["deadline_s"] = np.float64(self.timeout_s)  # the server stops working on it after this
            payload = pack_payload(arrays)
            limit = min(self.max_message_bytes, int(info.get("max_message_bytes", self.max_message_bytes)))
            if len(payload) > limit:
                raise RemoteProtocolError(
                    f"the observation of trial {getattr(inp, 'trial', -1)} attempt {getattr(inp, 'attempt', -1)} is "
                    f"{len(payload)} bytes, over the limit of {limit} bytes (client max_message_bytes="
                    f"{self.max_message_bytes}, server {info.get('max_message_bytes')}); nothing was sent to "
                    f"{self.address}")
            t1 = time.perf_counter()
            kind, arrays = self._request(KIND_DETECT, payload)
            t2 = time.perf_counter()
            if kind == KIND_ERROR:
                raise self._error_from(arrays, "DETECT")
            if kind != KIND_GRASPS:
                self._drop()
                raise RemoteProtocolError(f"{self.address} answered DETECT with a {KIND_NAMES.get(kind, kind)} message")
            if "grasps" not in arrays:
                raise RemoteProtocolError(f"the GRASPS reply from {self.address} lacks the entry 'grasps'")
            raw = arrays["grasps"]
            if raw.ndim >= 1 and raw.shape[0] > self.max_grasps:
                raise RemoteProtocolError(f"the GRASPS reply from {self.address} has {raw.shape[0]} grasps, over this "
                                          f"client's max_grasps={self.max_grasps} (--detector-arg max_grasps=N "
                                          "to allow more); refused")
            try:  # as CheckedDetector does for an in-process detector
                grasps = np.asarray(raw, dtype=np.float64)
            except (TypeError, ValueError):
                grasps = raw  # (a string array): validate_grasp_array names the problem
            try:
                grasps = validate_grasp_array(grasps, rotation_tol=1e-2)
            except GraspFormatError as exc:
                raise GraspFormatError(f"detector {self.name!r} returned malformed grasps: {exc}") from exc
            except (TypeError, ValueError) as exc:
                raise GraspFormatError(f"detector {self.name!r} returned malformed grasps: not an array of real "
                                       f"numbers (dtype {raw.dtype}: {exc})") from exc
            self.last_stats = self._stats_from(arrays)
            out = sort_by_score(grasps)
            t3 = time.perf_counter()
            try:
                server_s = number(arrays, "detect_s", float("nan"))
            except WireFormatError as exc:
                raise RemoteProtocolError(f"malformed GRASPS reply from {self.address}: {exc}") from None
            self.last_timing = {"encode_s": t1 - t0, "round_trip_s": t2 - t1, "server_detect_s": server_s,
                                "decode_s": t3 - t2, "total_s": t3 - t0,
                                "overhead_s": (t3 - t0) - (server_s if server_s == server_s else 0.0)}
            return out

    def _check_limits(self, inp, info: dict) -> None:
        """Refuse, before sending, an observation over a limit the server stated in its handshake."""
        where = f"trial {getattr(inp, 'trial', -1)} attempt {getattr(inp, 'attempt', -1)}"
        depth = np.asarray(inp.depth_m)
        cap = info.get("max_image_pixels")
        if cap and depth.ndim == 2 and depth.size > cap:
            raise RemoteProtocolError(
                f"the depth image of {where} is {depth.shape[1]} x {depth.shape[0]} = {depth.size} pixels, over the "
                f"max_image_pixels={cap} that the detector server at {self.address} accepts; nothing was sent")
        cap = info.get("max_workspace_extent_m")
        if cap:
            extent = float(np.max(np.asarray(inp.workspace_max_m, dtype=np.float64)
                                  - np.asarray(inp.workspace_min_m, dtype=np.float64)))
            if extent > cap:
                raise RemoteProtocolError(
                    f"the workspace box of {where} spans {extent:.4g} m, over the max_workspace_extent_m={cap:g} m "
                    f"that the detector server at {self.address} accepts; nothing was sent")

    def _stats_from(self, arrays: dict) -> dict | None:
        """The served detector's stats (``stats_json``); a malformed one is a RemoteProtocolError."""
        if "stats_json" not in arrays:
            return None
        bad = f"malformed GRASPS reply from {self.address}: stats_json"
        try:
            raw = text(arrays, "stats_json")
        except WireFormatError as exc:
            raise RemoteProtocolError(f"malformed GRASPS reply from {self.address}: {exc}") from None
        if len(raw) > MAX_STATS_CHARS:
            raise RemoteProtocolError(f"{bad} has {len(raw)} characters, over {MAX_STATS_CHARS}")
        try:
            stats = json.loads(raw)
        except RecursionError:
            raise RemoteProtocolError(f"{bad} is nested too deeply to read (at most {MAX_STATS_DEPTH} levels)") \
                from None
        except ValueError as exc:
            raise RemoteProtocolError(f"{bad} is not JSON ({exc})") from None
        if not isinstance(stats, dict):
            raise RemoteProtocolError(f"{bad} is a JSON {type(stats).__name__}, not an object")
        stack = [(stats, 1)]
        while stack:  # iteratively: the depth check itself must not recurse
            value, depth = stack.pop()
            if depth > MAX_STATS_DEPTH:
                raise RemoteProtocolError(f"{bad} is nested more than {MAX_STATS_DEPTH} levels deep")
            children = value.values() if isinstance(value, dict) else value if isinstance(value, list) else ()
            stack.extend((v, depth + 1) for v in children if isinstance(v, (dict, list)))
        return stats

    # -- connection

    def connect(self) -> dict:
        """Connect and handshake if not done yet; returns :attr:`server_info`."""
        with self._lock:
            if self.server_info is None:
                self._request(None, None)
            return self.server_info

    def close(self) -> None:
        """Close the connection (the next request reconnects)."""
        with self._lock:
            self._drop()

    def __enter__(self) -> "RemoteDetector":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        try:
            self._drop()
        except Exception:  # noqa: BLE001
            pass

    def __getstate__(self):
        state = dict(self.__dict__)
        state["_sock"] = None
        state["_lock"] = None
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._lock = threading.RLock()

    def _drop(self) -> None:
        sock, self._sock = getattr(self, "_sock", None), None
        if sock is not None:
            try:
                sock.close()
            except OSError:
                pass

    def _stale(self) -> bool:
        """Whether the idle connection was closed by the server (e.g. it restarted)."""
        try:
            r, _, _ = select.select([self._sock], [], [], 0)
            if not r:
                return False
            return True  # readable while idle: closed (b"") or out of step (unexpected bytes)
        except (OSError, ValueError):
            return True

    def _open(self, deadline: float) -> None:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise socket.timeout("timed out")
        sock = socket.create_connection((self.host, self.port), timeout=min(self.connect_timeout_s, remaining))
        try:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            from sbgrasp import __version__

            hello = {"wire_version": np.int64(SBGRASP_WIRE_VERSION),
                     "client": np.array(f"sbgrasp {__version__} RemoteDetector"),
                     "send_privileged": np.bool_(self.send_privileged)}
            sock.settimeout(max(1e-3, deadline - time.monotonic()))
            write_message(sock, KIND_HELLO, pack_payload(hello))
            kind, arrays = self._read_reply(sock, deadline, "HELLO")
            proof = None
            if kind == KIND_ERROR and self._kind_of(arrays) == "auth" and "auth_challenge" in arrays:
                if self._token is None:
                    raise RemoteAuthError(
                        f"the detector server at {self.address} requires authentication, and this client has no "
                        f"shared secret: give it with --detector-arg auth_token_file=PATH or ${AUTH_TOKEN_ENV}")
                challenge, nonce = self._text(arrays, "auth_challenge", "ERROR"), os.urandom(16).hex()
                hello.update(auth_response=np.array(auth_digest(self._token, "client", challenge, nonce)),
                             auth_nonce=np.array(nonce))
                sock.settimeout(max(1e-3, deadline - time.monotonic()))
                write_message(sock, KIND_HELLO, pack_payload(hello))
                kind, arrays = self._read_reply(sock, deadline, "HELLO")
                proof = auth_digest(self._token, "server", challenge, nonce)
        except BaseException:
            sock.close()
            raise
        if kind == KIND_ERROR:
            sock.close()
            raise self._error_from(arrays, "HELLO")
        if self._token is not None:
            got = arrays.get("auth_proof")
            if proof is None:
                sock.close()
                raise RemoteAuthError(f"the detector server at {self.address} does not authenticate, but this client "
                                      "has a shared secret (auth_token_file or $" + AUTH_TOKEN_ENV + "): refusing "
                                      "a server that cannot prove it knows the secret")
            if got is None or got.ndim != 0 or got.dtype.kind != "U" or not hmac.compare_digest(
                    str(got[()]).encode("utf-8", "replace"), proof.encode("ascii")):
                sock.close()
                raise RemoteAuthError(f"the detector server at {self.address} did not prove it knows the shared "
                                      "secret: refusing it")
        if kind != KIND_HELLO_REPLY:
            sock.close()
            raise RemoteProtocolError(f"{self.address} answered HELLO with a {KIND_NAMES.get(kind, kind)} message")
        try:
            self._parse_hello(arrays)
        except BaseException:
            sock.close()
            raise
        self._sock = sock

    def _parse_hello(self, arrays: dict) -> dict:
        try:
            info = {"wire_version": integer(arrays, "wire_version"), "name": text(arrays, "name"),
                    "version": text(arrays, "version", ""), "frame": text(arrays, "frame"),
                    "camera_convention": text(arrays, "camera_convention"),
                    "grasp_format": text(arrays, "grasp_format"), "privileged": flag(arrays, "privileged"),
                    "max_message_bytes": integer(arrays, "max_message_bytes", DEFAULT_MAX_MESSAGE_BYTES),
                    "inputs": [i for i in text(arrays, "inputs", ",".join(OPTIONAL_INPUTS)).split(",") if i],
                    "server": text(arrays, "server", ""), "auth": text(arrays, "auth", "none")}
            for key in ("max_image_pixels", "max_privileged_objects", "workers"):
                if key in arrays:
                    info[key] = integer(arrays, key)
            for key in ("max_workspace_extent_m", "max_detect_s", "idle_timeout_s", "read_timeout_s"):
                if key in arrays:
                    info[key] = number(arrays, key)
        except WireFormatError as exc:
            raise RemoteProtocolError(f"malformed handshake from {self.address}: {exc}") from None
        if info["wire_version"] != SBGRASP_WIRE_VERSION:
            raise RemoteVersionError(f"the detector server at {self.address} speaks wire version "
                                     f"{info['wire_version']}, "
                                     f"this client speaks version {SBGRASP_WIRE_VERSION}: use matching versions of "
                                     "sbgrasp / remote_server.py on both sides")
        want = (FRAME, CAMERA_CONVENTION, GRASP_FORMAT)
        got = (info["frame"], info["camera_convention"], info["grasp_format"])
        if got != want:
            raise RemoteProtocolError(f"the detector server at {self.address} sends grasps in frame {got[0]!r}, "
                                      f"camera convention {got[1]!r}, format {got[2]!r}; this harness takes "
                                      f"{want[0]!r} / {want[1]!r} / {want[2]!r}")
        if info["privileged"] and not self.send_privileged:
            raise RemoteProtocolError(
                f"the detector {info['name']!r} served at {self.address} is privileged (it needs ground truth), "
                "which this client sends only with send_privileged=True (sbgrasp trials --send-privileged)")
        if self.server_info is None:
            self.server_info = info
        else:
            keys = ("name", "version", "privileged")
            old = tuple(self.server_info[k] for k in keys)
            new = tuple(info[k] for k in keys)
            if old != new:
                raise RemoteProtocolError(
                    f"after reconnecting, {self.address} serves detector {new[0]!r} version {new[1]!r} "
                    f"(privileged={new[2]}), not {old[0]!r} version {old[1]!r} (privileged={old[2]}) as before")
        return info

    def _read_reply(self, sock, deadline: float, what: str) -> tuple:
        try:
            version, kind, payload = read_message(sock, self.max_message_bytes, deadline)
        except MessageTooLarge as exc:
            self._drop()
            raise RemoteProtocolError(
                f"the reply to {what} from {self.address} is {exc.size} bytes, over this client's "
                f"max_message_bytes={exc.limit} (a row of grasps is 136 bytes); the connection was closed") from None
        except WireFormatError as exc:
            raise RemoteProtocolError(f"{self.address} is not an sbgrasp detector server: {exc}") from None
        if version != SBGRASP_WIRE_VERSION:
            raise RemoteVersionError(f"the detector server at {self.address} answered in wire version {version}, "
                                     f"this client speaks version {SBGRASP_WIRE_VERSION}: use matching versions of "
                                     "sbgrasp / remote_server.py on both sides")
        try:
            arrays = unpack_payload(payload, self.max_message_bytes)
        except WireFormatError as exc:
            raise RemoteProtocolError(f"malformed {KIND_NAMES.get(kind, kind)} reply from {self.address}: {exc}") \
                from None
        return kind, arrays

    def _text(self, arrays: dict, key: str, what: str, default: str | None = None) -> str:
        try:
            return text(arrays, key, default)
        except WireFormatError as exc:
            raise RemoteProtocolError(f"malformed {what} reply from {self.address}: {exc}") from None

    def _kind_of(self, arrays: dict) -> str:
        return self._text(arrays, "error_kind", "ERROR", "detector")

    def _error_from(self, arrays: dict, what: str) -> Exception:
        message = self._text(arrays, "message", "ERROR", "(no message)")
        etype = self._text(arrays, "error_type", "ERROR", "")
        ekind = self._kind_of(arrays)
        tb = self._text(arrays, "traceback", "ERROR", "")
        if ekind == "busy":
            return RemoteBusy(f"the detector server at {self.address} is busy: {message}")
        if ekind == "auth":
            return RemoteAuthError(f"the detector server at {self.address} refused {what}: {message}")
        if ekind == "protocol":
            cls = RemoteVersionError if etype == "WireVersionError" else RemoteProtocolError
            return cls(f"the detector server at {self.address} refused {what}: {message}")
        name = self.server_info["name"] if self.server_info else "?"
        exc = RemoteDetectError(f"the remote detector {name!r} at {self.address} raised {message}"
                                + (f"\n--- server traceback ---\n{tb.rstrip()}" if tb else ""), etype, tb)
        return exc

    def _request(self, kind: int | None, payload: bytes | None) -> tuple:
        """Send one message and read its reply (``kind=None``: just connect and handshake),
        reconnecting and re-sending after a dropped connection."""
        tries = self.retries + 1
        last: BaseException | None = None
        for i in range(tries):
            if i:
                time.sleep(self.retry_delay_s)
            deadline = time.monotonic() + self.timeout_s
            try:
                if self._sock is not None and self._stale():
                    self._drop()
                if self._sock is None:
                    if self.server_info is not None:
                        self.reconnects += 1
                    self._open(deadline)
                if kind is None:
                    return KIND_HELLO_REPLY, {}
                self._sock.settimeout(max(1e-3, deadline - time.monotonic()))
                write_message(self._sock, kind, payload)
                reply = self._read_reply(self._sock, deadline, KIND_NAMES.get(kind, str(kind)))
                if reply[0] == KIND_ERROR and self._kind_of(reply[1]) == "busy":
                    raise self._error_from(reply[1], KIND_NAMES.get(kind, str(kind)))
                return reply
            except socket.timeout:
                self._drop()
                raise RemoteTimeout(f"the remote detector at {self.address} did not answer within "
                                    f"{self.timeout_s:g} s (timeout_s); the connection was closed") from None
            except RemoteBusy as exc:  # full: like a dropped connection, try again after retry_delay_s
                self._drop()
                last = exc
            except (RemoteDetectorError, RemoteDetectError):
                self._drop()
                raise
            except socket.gaierror as exc:
                self._drop()
                raise RemoteDetectorError(f"cannot resolve the remote detector host {self.host!r}: {exc}") from exc
            except _DROPPED as exc:
                self._drop()
                last = exc
        if isinstance(last, RemoteBusy):
            raise RemoteBusy(f"{last}; tried {tries} time(s)") from None
        raise RemoteDetectorError(
            f"the remote detector at {self.address} is unreachable or dropped the connection "
            f"({type(last).__name__}: {last}); tried {tries} time(s), reconnecting each time. "
            "Is its server (sbgrasp serve-detector / serve()) running?") from last

    # -- records

    def describe(self) -> str:
        """One line about the served detector (handshakes if needed)."""
        info = self.connect()
        return (f"{self.name}: detector {info['name']!r} version {info['version']!r}, "
                f"{'privileged' if info['privileged'] else 'not privileged'}, grasps in the {info['frame']} frame "
                f"({info['camera_convention']}), wire version {info['wire_version']}, {info['server']}")

    def config_dict(self) -> dict:
        """What a run's config.json records about this detector (handshakes if needed)."""
        info = self.connect()
        return {"spec": self.name, "host": self.host, "port": self.port, "timeout_s": self.timeout_s,
                "connect_timeout_s": self.connect_timeout_s, "retries": self.retries,
                "retry_delay_s": self.retry_delay_s, "send_privileged": self.send_privileged,
                "max_message_bytes": self.max_message_bytes, "max_grasps": self.max_grasps,
                "auth": AUTH_SCHEME if self._token is not None else "none", "wire_version": SBGRASP_WIRE_VERSION,
                "server": dict(info)}

    def __repr__(self) -> str:
        served = f" serving {self.server_info['name']!r}" if self.server_info else ""
        return f"RemoteDetector({self.address}{served})"
