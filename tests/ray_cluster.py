"""A two-node Ray cluster on this machine, on loopback only, for the Ray backend's tests.

:class:`LoopbackCluster` starts a head (``ray start --head``) and one worker node
(``ray start --address``) as two ``ray start --block`` processes, each in its own session, so
that a node (with every process it started) is killed by its process group id: a node that
dies is a machine that is lost. What keeps every Ray address on 127.0.0.1 (Ray 2.61):

* ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0``: without it, ``ray start`` replaces a
  ``--node-ip-address`` of 127.0.0.1 with the machine's interface address ("make sure
  localhost isn't resolved to the loopback ip", ``ray._private.services``), and every node
  registers under that address;
* ``--node-ip-address 127.0.0.1`` on both nodes, the head's address given as 127.0.0.1, the
  dashboard off (its minimal head process still binds to ``--dashboard-host`` 127.0.0.1);
* every port chosen free on 127.0.0.1 (two nodes on one machine would otherwise share the
  fixed defaults) and ``--temp-dir`` a fresh short directory (Ray's socket paths have a length
  limit), so nothing is shared with another Ray on the machine;
* token authentication (the default of 2.61 for every cluster) with a token made for this
  cluster, passed in ``RAY_AUTH_TOKEN`` (never written to ``~/.ray``).

With the node address 127.0.0.1, Ray's servers (GCS, raylets, object managers, agents, the
client server) listen on 127.0.0.1 only (with the interface address they listen on the
wildcard address); :meth:`LoopbackCluster.foreign_listeners` and
:meth:`LoopbackCluster.remote_peers` list every listening socket and connection of the
cluster's processes on an address other than loopback (the tests assert there is none). The health checks are tightened
(``RAY_health_check_*``: 0.5 s period, 3 failures) so that a killed node is declared dead in
about 2 s instead of about 15 s.
"""

from __future__ import annotations

import ipaddress
import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
WORKER_RESOURCE = "sbgrasp_test_worker_node"
OBJECT_STORE_BYTES = 100 * 1024 * 1024  # per node (trial results are kilobytes; Ray's default is 30 % of RAM)

#: the environment of the cluster's nodes: token authentication, no usage stats, quick health checks
NODE_ENV = {
    "RAY_AUTH_MODE": "token",
    "RAY_USAGE_STATS_ENABLED": "0",
    "RAY_health_check_initial_delay_ms": "500",
    "RAY_health_check_period_ms": "500",
    "RAY_health_check_timeout_ms": "500",
    "RAY_health_check_failure_threshold": "3",
}


#: ``ray start``, with this machine's address as Ray finds it pinned to 127.0.0.1. A worker node
#: cannot use RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0 (``ray start --address`` refuses to start with
#: it), and without it ``ray start`` replaces ``--node-ip-address 127.0.0.1`` and the head's
#: 127.0.0.1 in ``--address`` by the address of the interface that routes to the internet.
_RAY_START = ("import sys; import ray._private.services as s; "
              "s.node_ip_address_from_perspective = lambda address=None: '127.0.0.1'; "
              "from ray.scripts.scripts import main; sys.argv[0] = 'ray'; main()")


def free_port() -> int:
    """A TCP port that is free on 127.0.0.1 now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _free_port_range(n: int) -> tuple[int, int]:
    """``n`` consecutive ports, each free on 127.0.0.1 now (Ray's worker port range)."""
    for _ in range(200):
        start = free_port()
        if start + n > 65535:
            continue
        socks = []
        try:
            for p in range(start, start + n):
                s = socket.socket()
                socks.append(s)
                s.bind(("127.0.0.1", p))
            return start, start + n - 1
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError(f"no {n} consecutive free ports on 127.0.0.1")


def _node_ports() -> list[str]:
    lo, hi = _free_port_range(24)
    return ["--node-manager-port", str(free_port()), "--object-manager-port", str(free_port()),
            "--dashboard-agent-listen-port", str(free_port()), "--dashboard-agent-grpc-port", str(free_port()),
            "--runtime-env-agent-port", str(free_port()), "--metrics-export-port", str(free_port()),
            "--min-worker-port", str(lo), "--max-worker-port", str(hi)]


class LoopbackCluster:
    """A head with ``head_cpus`` CPUs and a worker node with ``worker_cpus`` CPUs and the custom
    resource :data:`WORKER_RESOURCE`, both on 127.0.0.1. ``env`` is what a driver needs to join
    (the token, loopback, ``PYTHONPATH`` with this checkout first); ``address`` the head's
    ``127.0.0.1:PORT``. Use as a context manager: leaving it kills both nodes' process groups and
    removes the temporary directory."""

    def __init__(self, head_cpus: int = 1, worker_cpus: int = 1, start_timeout_s: float = 90.0):
        self.tmp = Path(tempfile.mkdtemp(prefix="sbray", dir="/tmp"))
        self.port = free_port()
        self.address = f"127.0.0.1:{self.port}"
        pythonpath = os.pathsep.join([str(REPO)] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p])
        self.node_env = {**os.environ, **NODE_ENV, "RAY_AUTH_TOKEN": secrets.token_hex(32), "PYTHONPATH": pythonpath}
        self.node_env.pop("RAY_ADDRESS", None)
        # a driver (ray.init(address=...)) finds its own address as 127.0.0.1 with this (it
        # starts no node, so the refusal of multi-node clusters that comes with it does not apply)
        self.env = {**self.node_env, "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}
        self.head_cpus, self.worker_cpus = int(head_cpus), int(worker_cpus)
        self.start_timeout_s = float(start_timeout_s)
        self.procs: dict[str, subprocess.Popen] = {}

    # -- nodes ---------------------------------------------------------------------------------
    def _start_node(self, name: str, args: list[str]) -> None:
        log = open(self.tmp / f"{name}.log", "wb")
        cmd = [sys.executable, "-c", _RAY_START, "start", "--block", "--node-ip-address", "127.0.0.1",
               "--temp-dir", str(self.tmp / "ray"), "--disable-usage-stats",
               "--object-store-memory", str(OBJECT_STORE_BYTES), *_node_ports(), *args]
        self.procs[name] = subprocess.Popen(cmd, env=self.node_env, stdout=log, stderr=subprocess.STDOUT,
                                            start_new_session=True, cwd=str(self.tmp))
        log.close()

    def start(self) -> "LoopbackCluster":
        """Start the head, then the worker node; wait until both are alive (RuntimeError, with
        the nodes' logs, when they are not within ``start_timeout_s``)."""
        self._start_node("head", ["--head", "--port", str(self.port), "--num-cpus", str(self.head_cpus),
                                  "--include-dashboard", "false", "--dashboard-host", "127.0.0.1",
                                  "--ray-client-server-port", str(free_port())])
        self._wait_alive(1)
        self._start_node("worker", ["--address", self.address, "--num-cpus", str(self.worker_cpus),
                                    "--resources", json.dumps({WORKER_RESOURCE: 1})])
        self._wait_alive(2)
        return self

    def _wait_alive(self, n: int) -> list[dict]:
        deadline = time.monotonic() + self.start_timeout_s
        last = ""
        while time.monotonic() < deadline:
            for name, p in self.procs.items():
                if p.poll() is not None:
                    raise RuntimeError(f"ray start ({name}) exited with {p.returncode}:\n{self.logs()}")
            try:
                nodes = self.nodes()
            except RuntimeError as exc:
                last = str(exc)
                time.sleep(1.0)
                continue
            if sum(1 for nd in nodes if nd["Alive"]) >= n:
                return nodes
            time.sleep(0.5)
        raise RuntimeError(f"the cluster did not have {n} live node(s) within {self.start_timeout_s:.0f} s "
                           f"({last}):\n{self.logs()}")

    def nodes(self) -> list[dict]:
        """``ray.nodes()`` of the cluster, read by a driver in a subprocess (the test process
        never joins the cluster): NodeManagerAddress, Alive, Resources per node."""
        code = ("import json, ray; ray.init(address=%r, log_to_driver=False); "
                "print('NODES=' + json.dumps([{k: n.get(k) for k in ('NodeID', 'NodeManagerAddress', "
                "'ObjectManagerPort', 'NodeManagerPort', 'Alive', 'Resources')} for n in ray.nodes()]))"
                % self.address)
        r = subprocess.run([sys.executable, "-c", code], env=self.env, capture_output=True, text=True, timeout=60,
                           cwd=str(self.tmp))
        for line in r.stdout.splitlines():
            if line.startswith("NODES="):
                return json.loads(line[len("NODES="):])
        raise RuntimeError(f"could not read the cluster's nodes (exit {r.returncode}): {r.stderr.strip()[-2000:]}")

    # -- processes -----------------------------------------------------------------------------
    def node_pids(self, name: str) -> list[int]:
        """Every live process of a node: its ``ray start --block`` process group and the
        descendants of that group's processes (Ray starts each worker process in a session of
        its own)."""
        psutil = _psutil()
        pgid = self.procs[name].pid
        out: set[int] = set()
        for p in psutil.process_iter(["pid"]):
            try:
                if os.getpgid(p.pid) == pgid:
                    out.add(p.pid)
                    out.update(c.pid for c in p.children(recursive=True))
            except (ProcessLookupError, PermissionError, psutil.NoSuchProcess):
                continue
        return sorted(out)

    def busy_task(self, name: str, task: str) -> bool:
        """Whether a worker process of the node runs ``task`` now (Ray's process title ``ray::TASK``)."""
        psutil = _psutil()
        for pid in self.node_pids(name):
            try:
                title = " ".join(psutil.Process(pid).cmdline())
            except (psutil.NoSuchProcess, psutil.AccessDenied):
                continue
            if title.startswith(f"ray::{task}"):
                return True
        return False

    def kill_node(self, name: str) -> None:
        """Kill a node the way a machine dies: SIGKILL to every process of it at once."""
        pids = self.node_pids(name)
        p = self.procs[name]
        try:
            os.killpg(p.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        for pid in pids:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        p.wait(timeout=30)

    def _connections(self, kind: str):
        """``(pid, process name, connection)`` for every ``kind`` socket of the cluster's processes."""
        psutil = _psutil()
        for name in self.procs:
            for pid in self.node_pids(name):
                try:
                    proc = psutil.Process(pid)
                    conns = proc.net_connections(kind=kind)
                    title = proc.name()
                except (psutil.NoSuchProcess, psutil.AccessDenied):
                    continue
                for c in conns:
                    yield pid, title, c

    def remote_peers(self) -> list[str]:
        """``pid name local -> remote`` of every inet connection of the cluster's processes whose
        remote or local address is not loopback (listening sockets excepted): none is expected."""
        return [f"{pid} {title} {c.laddr.ip}:{c.laddr.port} -> {c.raddr.ip}:{c.raddr.port}"
                for pid, title, c in self._connections("inet")
                if c.raddr and not (_loopback(c.raddr.ip) and _loopback(c.laddr.ip))]

    def foreign_listeners(self) -> list[str]:
        """``pid name address:port`` of every listening TCP socket of the cluster's processes on an
        address other than loopback (a wildcard address counts): none is expected."""
        listen = _psutil().CONN_LISTEN
        return [f"{pid} {title} {c.laddr.ip}:{c.laddr.port}" for pid, title, c in self._connections("tcp")
                if c.status == listen and not _loopback(c.laddr.ip)]

    def logs(self, tail_chars: int = 3000) -> str:
        parts = []
        for f in sorted(self.tmp.glob("*.log")):
            parts.append(f"--- {f.name}\n{f.read_text(errors='replace')[-tail_chars:]}")
        return "\n".join(parts)

    def stop(self) -> None:
        """Stop both nodes (SIGTERM to each ``ray start --block``, which stops what it started;
        after 10 s SIGKILL to whatever of them is left) and remove the directory."""
        pids = {name: self.node_pids(name) for name in self.procs}
        for p in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + 10
        for p in self.procs.values():
            try:
                p.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
        for pid in sorted({pid for group in pids.values() for pid in group}):
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        for p in self.procs.values():
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                pass
        shutil.rmtree(self.tmp, ignore_errors=True)

    def __enter__(self):
        try:
            return self.start()
        except BaseException:
            self.stop()
            raise

    def __exit__(self, *exc):
        self.stop()


def _psutil():
    """psutil (Ray brings it: ``import ray`` puts Ray's own copy on the path where none is installed)."""
    try:
        import psutil
    except ImportError:
        import ray  # noqa: F401

        import psutil
    return psutil


def _loopback(ip: str) -> bool:
    try:
        addr = ipaddress.ip_address(ip)
    except ValueError:
        return False
    if getattr(addr, "ipv4_mapped", None) is not None:
        addr = addr.ipv4_mapped
    return addr.is_loopback
