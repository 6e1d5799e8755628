"""The Ray backend on a real two-node Ray cluster, on loopback only (:mod:`ray_cluster`).

One cluster for the module: a head and a worker node with one CPU each, bound to 127.0.0.1,
with token authentication. The tests, in order:

0. without ``--address`` the run's own Ray registers under 127.0.0.1 and listens and connects
   on loopback only;
1. every node registers under 127.0.0.1, no process of the cluster talks to or listens on an
   address other than loopback, and ``sbgrasp trials --backend ray --address HEAD`` with two
   workers runs trials on both nodes and gives attempts identical to the local backend's;
2. a client without the cluster's token (none, or a wrong one) is refused with one line;
3. the worker node killed (every process of it, SIGKILL) while it runs a trial: the run still
   finishes, every trial exactly once, the lost trial run again (``retries`` 1), attempts
   identical to the local run;
4. the run's driver killed mid-run, then ``--resume`` on the cluster (the head alone now):
   every trial exactly once, attempts identical to the local run.

Skipped, with the reason, where Ray is not installed (``pip install 'sbgrasp[ray]'``).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("ray", reason="the Ray backend's cluster tests need Ray: pip install 'sbgrasp[ray]'")

from ray_cluster import REPO, WORKER_RESOURCE, LoopbackCluster  # noqa: E402

TRIALS = 6
TASK = "_ray_trial"  # the Ray task's function name: its worker process is titled ray::_ray_trial while it runs
#: row fields that are wall-clock times or process ids (they differ between any two runs)
VOLATILE = {"attempt": {"timings_s"}, "trial": {"started_at", "wall_s", "reset_s", "worker_pid", "video_render_s"}}
RUN_TIMEOUT_S = 240


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "sbgrasp.cli", "trials", "isolated", "--detector", "antipodal",
            "--trials", str(TRIALS), "--no-report", *args]


def _rows(run: Path, name: str) -> list[dict]:
    return [json.loads(line) for line in (run / name).read_text().splitlines() if line.strip()]


def _comparable(rows: list[dict], kind: str, drop=()) -> dict:
    """{(trial, attempt): row without its volatile fields} (attempt -1 for a trial row)."""
    out = {}
    for r in rows:
        key = (r["trial"], r.get("attempt", -1) if kind == "attempt" else -1)
        assert key not in out, f"{kind} row {key} twice"
        out[key] = {k: v for k, v in r.items() if k not in VOLATILE[kind] and k not in drop}
    return out


def _assert_same_as_local(run: Path, local: Path, *, allow_retries: bool = False) -> None:
    trials = _rows(run, "trials.jsonl")
    indices = sorted(r["trial"] for r in trials)
    assert indices == list(range(TRIALS)), f"trial indices {indices}: each of 0..{TRIALS - 1} exactly once"
    assert all(r["status"] == "done" for r in trials), [r.get("error") for r in trials if r["status"] != "done"]
    assert _comparable(_rows(run, "attempts.jsonl"), "attempt") == _comparable(_rows(local, "attempts.jsonl"),
                                                                                 "attempt")
    drop = ("retries",) if allow_retries else ()
    assert _comparable(trials, "trial", drop) == _comparable(_rows(local, "trials.jsonl"), "trial", drop)


def _run_watching(cmd: list[str], env: dict, cluster: LoopbackCluster, on_busy=None) -> tuple[int, str, dict]:
    """Run ``cmd``; while it runs, watch the worker node: ``seen`` says whether a trial ran there
    and what the cluster's connections and listening sockets were then. ``on_busy(proc)`` is
    called once, the first time the worker node runs a trial."""
    seen: dict = {"worker_ran_a_trial": False, "remote_peers": None, "listeners": None}
    proc = subprocess.Popen(cmd, env=env, cwd=str(REPO), stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    deadline = time.monotonic() + RUN_TIMEOUT_S
    try:
        while proc.poll() is None and time.monotonic() < deadline:
            if not seen["worker_ran_a_trial"] and "worker" in cluster.procs and cluster.procs["worker"].poll() is None \
                    and cluster.busy_task("worker", TASK):
                seen["worker_ran_a_trial"] = True
                seen["remote_peers"] = cluster.remote_peers()
                seen["listeners"] = cluster.foreign_listeners()
                if on_busy is not None:
                    on_busy(proc)
            time.sleep(0.2)
        if proc.poll() is None:
            proc.kill()
            pytest.fail(f"{' '.join(cmd)} did not finish within {RUN_TIMEOUT_S} s")
    finally:
        out = proc.communicate()[0].decode(errors="replace")
    return proc.returncode, out, seen


LOCAL_RAY = """
import json, psutil, ray
from sbgrasp.trials import backends
backends._ray_init(ray, None, 1)
addresses = sorted({n["NodeManagerAddress"] for n in ray.nodes()})
foreign = []
for p in psutil.Process().children(recursive=True):
    for c in p.net_connections(kind="tcp"):
        ends = [c.laddr.ip] + ([c.raddr.ip] if c.raddr else [])
        if not all(e.startswith("127.") or e in ("::1", "::ffff:127.0.0.1") for e in ends):
            foreign.append(f"{p.name()} {c.laddr} {c.raddr} {c.status}")
ray.shutdown()
print("RESULT=" + json.dumps({"addresses": addresses, "foreign": foreign}))
"""


def test_a_run_without_address_starts_its_ray_on_loopback_only():
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    r = subprocess.run([sys.executable, "-c", "import ray; " + LOCAL_RAY], env=env, capture_output=True, text=True,
                       timeout=180, cwd=str(REPO))
    lines = [line for line in r.stdout.splitlines() if line.startswith("RESULT=")]
    assert r.returncode == 0 and lines, r.stdout + r.stderr
    result = json.loads(lines[0][len("RESULT="):])
    assert result == {"addresses": ["127.0.0.1"], "foreign": []}, result


@pytest.fixture(scope="module")
def cluster():
    with LoopbackCluster(head_cpus=1, worker_cpus=1) as c:
        yield c


@pytest.fixture(scope="module")
def local_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("local") / "run"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    r = subprocess.run(_cli("--workers", "1", "--out", str(out)), env=env, cwd=str(REPO), capture_output=True,
                       text=True, timeout=RUN_TIMEOUT_S)
    assert r.returncode == 0, r.stdout + r.stderr
    return out


def test_loopback_cluster_runs_trials_on_both_nodes_identical_to_local(cluster, local_run, tmp_path):
    nodes = cluster.nodes()
    assert len(nodes) == 2 and all(n["Alive"] for n in nodes), nodes
    assert {n["NodeManagerAddress"] for n in nodes} == {"127.0.0.1"}, nodes
    assert sum(1 for n in nodes if WORKER_RESOURCE in (n["Resources"] or {})) == 1, nodes
    out = tmp_path / "ray"
    rc, log, seen = _run_watching(_cli("--backend", "ray", "--address", cluster.address, "--workers", "2",
                                       "--out", str(out)), cluster.env, cluster)
    assert rc == 0, log
    assert seen["worker_ran_a_trial"], "no trial ran on the worker node:\n" + log
    assert seen["remote_peers"] == [], seen["remote_peers"]
    assert seen["listeners"] == [], seen["listeners"]
    assert cluster.remote_peers() == []
    _assert_same_as_local(out, local_run)
    config = json.loads((out / "config.json").read_text())
    assert config["backend"] == "ray" and config["workers"] == 2


@pytest.mark.parametrize("token", ["wrong", None])
def test_a_client_without_the_clusters_token_is_refused_with_one_line(cluster, tmp_path, token):
    env = {k: v for k, v in cluster.env.items() if k != "RAY_AUTH_TOKEN"}
    env["HOME"] = str(tmp_path)  # no ~/.ray/auth_token to fall back on
    if token:
        env["RAY_AUTH_TOKEN"] = token * 8
    out = tmp_path / "ray"
    r = subprocess.run(_cli("--backend", "ray", "--address", cluster.address, "--out", str(out)), env=env,
                       cwd=str(REPO), capture_output=True, text=True, timeout=120)
    err = [line for line in r.stderr.splitlines() if line.startswith("sbgrasp: error:")]
    assert r.returncode == 2, r.stdout + r.stderr
    assert len(err) == 1 and f"cannot join the Ray cluster at {cluster.address}" in err[0], r.stderr
    assert not (out / "trials.jsonl").exists()


def test_a_worker_node_killed_mid_trial_loses_and_duplicates_no_trial(cluster, local_run, tmp_path):
    out = tmp_path / "ray"
    killed = []

    def kill(_proc):
        cluster.kill_node("worker")
        killed.append(time.monotonic())

    rc, log, seen = _run_watching(_cli("--backend", "ray", "--address", cluster.address, "--workers", "2",
                                       "--out", str(out)), cluster.env, cluster, on_busy=kill)
    assert killed, "the worker node never ran a trial, so it was not killed:\n" + log
    assert rc == 0, log
    _assert_same_as_local(out, local_run, allow_retries=True)
    retried = [r["trial"] for r in _rows(out, "trials.jsonl") if r["retries"]]
    assert len(retried) >= 1, "the trial in flight on the killed node was not run again"
    alive = [n for n in cluster.nodes() if n["Alive"]]
    assert len(alive) == 1 and WORKER_RESOURCE not in alive[0]["Resources"], alive


def test_a_killed_run_resumed_on_the_cluster_loses_and_duplicates_no_trial(cluster, local_run, tmp_path):
    out = tmp_path / "ray"
    cmd = _cli("--backend", "ray", "--address", cluster.address, "--workers", "1", "--out", str(out))
    proc = subprocess.Popen(cmd, env=cluster.env, cwd=str(REPO), stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.monotonic() + RUN_TIMEOUT_S
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if (out / "trials.jsonl").exists() and len(_rows(out, "trials.jsonl")) >= 2:
                break
            time.sleep(0.2)
        assert proc.poll() is None, "the run finished before it could be killed"
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)  # the driver, as a lost machine or a Ctrl-\ would
        proc.wait(timeout=30)
    before = sorted(r["trial"] for r in _rows(out, "trials.jsonl"))
    assert 2 <= len(before) < TRIALS, before
    r = subprocess.run(cmd + ["--resume"], env=cluster.env, cwd=str(REPO), capture_output=True, text=True,
                       timeout=RUN_TIMEOUT_S)
    assert r.returncode == 0, r.stdout + r.stderr
    _assert_same_as_local(out, local_run)
    resumes = json.loads((out / "config.json").read_text()).get("resumes") or []
    assert len(resumes) == 1 and resumes[0]["backend"] == "ray", resumes
