"""Detectors served over a socket, end to end: ``sbgrasp serve-detector`` + ``--detector remote:HOST:PORT``.

- the shipped ``baseline`` served over the socket gives the in-process ``baseline``'s outcomes,
  trial by trial (isolated and clutter, same seeds);
- a server killed during a run: detector errors recorded, the run goes on (continue) or stops
  (stop); after a restart ``--resume`` completes it, no trial lost or duplicated;
- ``--save-observations`` files read back, and a detector run on them (``npy:DIR``) repeats the run;
- the command line's one-line errors (no server, 0.0.0.0 without --allow-remote, remote-only options).

Servers run as subprocesses (``serve-detector --port 0``, the port read from its stdout) where the
test kills them, else in a thread (``serve_spec(background=True)``). Runs are small: 4 isolated
trials, 2 clutter scenes of 3 objects with at most 3 attempts.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from sbgrasp.cli import main
from sbgrasp.detectors.remote import load_observation
from sbgrasp.detectors.serving import serve_spec
from sbgrasp.trials.protocol import Protocol
from sbgrasp.trials.results import load_run
from sbgrasp.trials.runner import RunOptions, RunStopped, run_trials

REPO = Path(__file__).resolve().parents[1]
NOISE_PREFIXES = ("pybullet build time:",)  # native libraries' banners on stderr
ISOLATED = Protocol(name="remote_isolated", kind="isolated", seed=2022, objects=("fork", "dice"), poses_per_object=2)
CLUTTER = Protocol(name="remote_clutter", kind="clutter", seed=5, scenes=2, num_objects=(3, 3), max_attempts=3)


def _env(**extra) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("SBGRASP_TRACEBACK", "SBGRASP_INLINE")}
    return dict(env, PYTHONPATH=str(REPO), OMP_NUM_THREADS="1", **extra)


class Server:
    """``sbgrasp serve-detector SPEC --port PORT`` in a subprocess of its own session (killable)."""

    def __init__(self, spec: str, port: int = 0, timeout: float = 180.0, **env):
        self.proc = subprocess.Popen([sys.executable, "-m", "sbgrasp.cli", "serve-detector", spec, "--port", str(port)],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO,
                                     env=_env(**env), start_new_session=True)
        line = self.proc.stdout.readline()  # "listening on 127.0.0.1:PORT: ..." once it is bound
        m = re.search(r"listening on 127\.0\.0\.1:(\d+)", line)
        if not m:
            self.kill()
            raise AssertionError(f"serve-detector did not start: {line!r} {self.proc.stderr.read()}")
        self.port = int(m.group(1))
        self.spec = f"remote:127.0.0.1:{self.port}"

    def kill(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
        self.proc.wait(30)
        for f in (self.proc.stdout, self.proc.stderr):
            f.close()

    def __enter__(self) -> "Server":
        return self

    def __exit__(self, *exc) -> None:
        self.kill()


def _trials_cmd(kind: str, proto_file: Path, detector: str, out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "sbgrasp.cli", "trials", kind, "--protocol", str(proto_file), "--detector", detector,
            "--out", str(out), "--no-report", *extra]


def _error_lines(err: str) -> list[str]:
    return [ln for ln in err.splitlines() if ln.strip() and not ln.startswith(NOISE_PREFIXES)]


def _trial_rows(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "trials.jsonl").read_text().splitlines() if line.strip()]


def _wait_for_trials(out: Path, n: int, proc: subprocess.Popen, timeout: float = 300.0) -> None:
    deadline = time.time() + timeout
    path = out / "trials.jsonl"
    while time.time() < deadline:
        if path.exists() and len(path.read_text().splitlines()) >= n:
            return
        if proc.poll() is not None:
            raise AssertionError(f"the run ended before {n} trial(s) were written: {proc.stderr.read()}")
        time.sleep(0.2)
    raise AssertionError(f"no {n} trial row(s) in {path} within {timeout} s")


def _outcomes(out: Path) -> tuple[list, list]:
    """Per attempt and per trial, what must not depend on where the detector runs (not timings)."""
    run = load_run(out)
    attempts = [(a["trial"], a["attempt"], a["seed"], a["outcome"], a["candidates"], a["target_object"],
                 a["grasp"], a.get("grasp_rank"), a.get("detector_stats")) for a in run.attempts]
    trials = [(t["trial"], t["seed"], t["status"], t["objects"], t["removed"], t["attempts"], t["successes"],
               t.get("end_reason")) for t in run.trials]
    return attempts, trials


# ----------------------------------------------------------------------------- same outcomes


def test_served_baseline_gives_the_in_process_outcomes_trial_by_trial(tmp_path):
    """isolated (4 trials) and clutter (2 scenes, 3 objects, at most 3 attempts), same seeds."""
    with Server("baseline") as srv:
        for proto in (ISOLATED, CLUTTER):
            local = run_trials(proto, "baseline", RunOptions(out_dir=str(tmp_path / f"{proto.kind}_local"),
                                                             progress=False, report=False))
            remote = run_trials(proto, srv.spec, RunOptions(out_dir=str(tmp_path / f"{proto.kind}_remote"),
                                                            progress=False, report=False))
            a_local, t_local = _outcomes(tmp_path / f"{proto.kind}_local")
            a_remote, t_remote = _outcomes(tmp_path / f"{proto.kind}_remote")
            assert len(t_local) == (4 if proto.kind == "isolated" else 2)
            assert all(t[2] == "done" for t in t_remote)
            assert a_remote == a_local and t_remote == t_local
            assert any(a[4] > 0 for a in a_remote)  # the detector did find grasps (not a trivial match)
            keys = ("attempts", "successes", "sr", "objects_placed", "objects_removed", "per_outcome")
            assert {k: remote.get(k) for k in keys} == {k: local.get(k) for k in keys}
            cfg = json.loads((tmp_path / f"{proto.kind}_remote" / "config.json").read_text())["detector"]
            assert cfg["name"] == srv.spec and cfg["privileged"] is False
            assert cfg["remote"]["server"]["name"] == "baseline" and cfg["remote"]["server"]["frame"] == "camera"
            assert cfg["remote"]["port"] == srv.port and cfg["remote"]["wire_version"] == 1


# ----------------------------------------------------------------------------- a server that dies


def test_a_killed_server_is_recorded_then_resume_completes_the_run(tmp_path):
    """continue: the trials after the kill are detector errors and the run ends normally; stop: no
    trial starts after the first detector error. A restart on the same port + --resume completes
    both runs, every trial once. The served detector (the oracle, slowed down) is privileged, so
    this also needs --send-privileged."""
    proto_file = tmp_path / "p.json"
    proto_file.write_text(json.dumps(ISOLATED.to_dict()))
    runs = {"continue": tmp_path / "continue", "stop": tmp_path / "stop"}
    port = 0
    for mode, out in runs.items():
        srv = Server("tests.crashing_detectors:SlowOracle", port=port, SBGRASP_TEST_DELAY_S="1.5")
        port = srv.port
        try:
            cmd = _trials_cmd("isolated", proto_file, srv.spec, out, "--send-privileged", "--on-detector-error", mode)
            proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO,
                                    env=_env(), start_new_session=True)
            _wait_for_trials(out, 1, proc)
        finally:
            srv.kill()  # during the next trial's detect (1.5 s of sleep) or its reset
        stdout, stderr = proc.communicate(timeout=300)
        rows = _trial_rows(out)
        idx = [r["trial"] for r in rows]
        assert len(idx) == len(set(idx)), idx
        done = [r for r in rows if r["status"] == "done"]
        errors = [r for r in rows if r["status"] == "error"]
        assert done and errors, rows
        for r in errors:
            assert r["error_kind"] == "detector" and "RemoteDetectorError" in r["error"], r["error"]
            assert f"127.0.0.1:{port}" in r["error"]
        if mode == "continue":
            assert proc.returncode == 0, stderr
            assert sorted(idx) == [0, 1, 2, 3]
            assert "errored (--resume runs them again)" in stdout
        else:
            assert proc.returncode == 1, stderr
            lines = _error_lines(stderr)
            assert lines and "Traceback" not in stderr
            assert "stopped after a detector error" in lines[-1] and "--resume" in lines[-1], lines
            assert len(errors) == 1 and len(rows) < 4  # the rest stayed unstarted
            assert f"{4 - len(rows)} trial(s) not started" in lines[-1]
        summary = json.loads((out / "summary.json").read_text())
        assert summary["trials"] == len(done) and summary["trials_errored"] == len(errors)

    # the server comes back (same port, no delay): --resume completes both runs
    with Server("tests.crashing_detectors:SlowOracle", port=port, SBGRASP_TEST_DELAY_S="0") as srv:
        for mode, out in runs.items():
            before = {r["trial"]: r for r in _trial_rows(out) if r["status"] == "done"}
            errored = sorted(r["trial"] for r in _trial_rows(out) if r["status"] == "error")
            p = subprocess.run(_trials_cmd("isolated", proto_file, srv.spec, out, "--send-privileged", "--resume"),
                               capture_output=True, text=True, cwd=REPO, env=_env(), timeout=300)
            assert p.returncode == 0, p.stderr
            rows = _trial_rows(out)
            idx = [r["trial"] for r in rows]
            assert sorted(idx) == [0, 1, 2, 3], idx  # every trial once: the error rows were replaced
            assert all(r["status"] == "done" for r in rows)
            assert {r["trial"]: r for r in rows if r["trial"] in before} == before  # finished ones untouched
            run = load_run(out)
            assert not run.warnings, run.warnings
            assert len(run.attempts) == 4 and sorted(a["trial"] for a in run.attempts) == [0, 1, 2, 3]
            summary = json.loads((out / "summary.json").read_text())
            assert summary["trials"] == 4 and summary["trials_errored"] == 0 and summary["attempts"] == 4
            resume = json.loads((out / "config.json").read_text())["resumes"][-1]
            assert resume["trials_finished_before"] == len(before)
            assert resume["errored_trials_retried"] == errored


def test_resume_checks_the_served_detector_and_follows_a_new_address(tmp_path, monkeypatch):
    """A resumed remote run must reach the same detector (name, version, privileged), at whatever
    address; a server now serving another detector is refused before anything runs."""
    monkeypatch.setenv("SBGRASP_INLINE", "1")
    det = "tests.crashing_detectors:empty_detector"  # one quick no_grasp attempt per trial
    out = tmp_path / "run"
    first = serve_spec(det, port=0, quiet=True, background=True)
    try:
        run_trials(ISOLATED, f"remote:127.0.0.1:{first.port}", RunOptions(out_dir=str(out), limit=1, progress=False,
                                                                         report=False))
    finally:
        first.close()
    other = serve_spec("antipodal", port=0, quiet=True, background=True)
    try:
        with pytest.raises(ValueError, match="now serves detector 'antipodal'.*made with '" + re.escape(det) + "'"):
            run_trials(ISOLATED, f"remote:127.0.0.1:{other.port}",
                       RunOptions(out_dir=str(out), limit=2, resume=True, progress=False, report=False))
    finally:
        other.close()
    again = serve_spec(det, port=0, quiet=True, background=True)
    try:
        summary = run_trials(ISOLATED, f"remote:127.0.0.1:{again.port}",
                             RunOptions(out_dir=str(out), limit=2, resume=True, progress=False, report=False))
    finally:
        again.close()
    assert summary["trials"] == 2 and summary["attempts"] == 2
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["detector"]["name"] == f"remote:127.0.0.1:{first.port}"  # the run keeps its name
    assert cfg["detector"]["remote_resumed"][-1]["port"] == again.port


def test_stop_mode_in_process_raises_run_stopped_and_leaves_the_rest_unstarted(tmp_path, monkeypatch):
    """The library API of --on-detector-error stop (a detector that raises on trial 0, in-process)."""
    monkeypatch.setenv("SBGRASP_INLINE", "1")
    out = tmp_path / "stop"
    with pytest.raises(RunStopped, match="detector error in trial 0.*3 trial\\(s\\) not started") as info:
        run_trials(ISOLATED, "tests.crashing_detectors:RaiseOnTrialZero",
                   RunOptions(out_dir=str(out), progress=False, report=False, stop_on_detector_error=True))
    assert info.value.unstarted == 3 and info.value.summary["trials_errored"] == 1
    rows = _trial_rows(out)
    assert [(r["trial"], r["status"], r["error_kind"], r["retries"]) for r in rows] == [(0, "error", "detector", 1)]


def test_a_worker_starts_while_the_server_is_down_and_its_trial_is_a_detector_error():
    """A worker (re)started while the server is away does not fail to start: the detector is loaded
    again at the first attempt, and what that raises is flagged a detector error."""
    from sbgrasp.detectors.remote import RemoteDetectorError
    from sbgrasp.trials.backends import Job, _WorkerDetector, error_kind

    job = Job(protocol=ISOLATED.to_dict(), detector="remote:127.0.0.1:1",
              detector_kwargs={"retry_delay_s": 0.01}, privileged=True)
    det = _WorkerDetector(job)
    assert det.privileged is True and getattr(det, "rehearses", False) is False
    assert getattr(det, "last_stats", None) is None
    with pytest.raises(RemoteDetectorError, match="127.0.0.1:1 is unreachable") as info:
        det.detect(None)
    assert error_kind(info.value) == "detector" and error_kind(RuntimeError("physics")) == "trial"
    det.close()


# ----------------------------------------------------------------------------- observation files


def test_saved_observations_read_back_and_replay_the_run(tmp_path, monkeypatch):
    """--save-observations writes every attempt's input; antipodal run offline on the files, as
    npy:DIR, repeats the run's outcomes."""
    from sbgrasp.detectors.registry import load_detector
    from sbgrasp.grasp import save_grasps

    monkeypatch.setenv("SBGRASP_INLINE", "1")
    obs_dir, npy_dir = tmp_path / "obs", tmp_path / "npy"
    rc = main(["trials", "isolated", "--detector", "antipodal", "--trials", "2", "--objects", "fork", "dice",
               "--out", str(tmp_path / "live"), "--no-report", "--save-observations", str(obs_dir)])
    assert rc == 0
    files = sorted(obs_dir.glob("*.npz"))
    assert [f.name for f in files] == ["trial0000_attempt00.npz", "trial0001_attempt00.npz"]
    cfg = json.loads((tmp_path / "live" / "config.json").read_text())
    assert cfg["save_observations"] == str(obs_dir)
    det = load_detector("antipodal")
    for f in files:
        inp = load_observation(f)
        h, w = inp.depth_m.shape
        cam = cfg["env"]["cell"]["camera"]["intrinsics"]
        assert inp.depth_m.dtype == np.float32 and (h, w) == (cam["height"], cam["width"])
        assert np.allclose(inp.intrinsics[[0, 1, 0, 1], [0, 1, 2, 2]], [cam["fx"], cam["fy"], cam["cx"], cam["cy"]])
        assert inp.intrinsics.shape == (3, 3) and inp.T_world_cam.shape == (4, 4)
        assert np.asarray(inp.workspace_min_m).shape == (3,) and np.asarray(inp.workspace_max_m).shape == (3,)
        assert f.name == f"trial{inp.trial:04d}_attempt{inp.attempt:02d}.npz"
        assert inp.privileged == []  # no ground truth in the files
        assert inp.segmentation.shape == (h, w) and inp.segmentation.dtype == np.int32  # the cell renders it
        assert inp.rgb is None  # the cell renders no colour image (with_rgb false)
        npy_dir.mkdir(exist_ok=True)
        save_grasps(npy_dir / f.with_suffix(".npy").name, det.detect(inp))
    rc = main(["trials", "isolated", "--detector", f"npy:{npy_dir}", "--trials", "2", "--objects", "fork", "dice",
               "--out", str(tmp_path / "replay"), "--no-report"])
    assert rc == 0
    live, replay = _outcomes(tmp_path / "live"), _outcomes(tmp_path / "replay")
    assert live[1] == replay[1]
    # the same attempts; the grasp files are float32 (save_grasps), and npy:DIR reports no stats
    assert [a[:6] + a[7:8] for a in live[0]] == [a[:6] + a[7:8] for a in replay[0]]
    assert np.allclose([a[6] for a in live[0]], [a[6] for a in replay[0]], atol=1e-6)


# ----------------------------------------------------------------------------- command line


def test_no_server_is_exit_2_with_one_line_and_no_traceback(tmp_path):
    p = subprocess.run([sys.executable, "-m", "sbgrasp.cli", "trials", "isolated", "--detector", "remote:127.0.0.1:1",
                        "--trials", "1", "--out", str(tmp_path / "o")],
                       capture_output=True, text=True, cwd=REPO, env=_env(), timeout=120)
    assert p.returncode == 2, p.stderr
    assert "Traceback" not in p.stdout + p.stderr
    lines = _error_lines(p.stderr)
    assert len(lines) == 1 and lines[0].startswith("sbgrasp: error: "), p.stderr
    assert "127.0.0.1:1 is unreachable" in lines[0] and "serve-detector" in lines[0]
    assert not (tmp_path / "o").exists()  # nothing written before the detector answered


def _status(argv) -> int:
    try:
        return main(argv)
    except SystemExit as exc:
        return int(exc.code or 0)


@pytest.mark.parametrize("argv,fragment", [
    ("serve-detector antipodal --host 0.0.0.0 --port 0", "refusing to listen on 0.0.0.0"),
    ("serve-detector remote:127.0.0.1:5757 --port 0", "already a remote detector"),
    ("serve-detector nosuch --port 0", "unknown detector 'nosuch'"),
    ("serve-detector antipodal --port 70000", "--port must be in 0..65535"),
    ("serve-detector antipodal --port 0 --detector-arg bogus=1", "takes no keyword argument 'bogus'"),
    ("trials isolated --detector antipodal --detector-timeout 5 --out $T/o", "--detector-timeout applies to a remote"),
    ("trials isolated --detector antipodal --send-privileged --out $T/o", "--send-privileged applies to a remote"),
    ("trials isolated --detector remote:127.0.0.1:1 --detector-timeout 5 --detector-arg timeout_s=3 --out $T/o",
     "both set timeout_s"),
    ("trials isolated --detector remote:127.0.0.1 --out $T/o", "lacks the port"),
    ("trials isolated --detector remote:127.0.0.1:1 --detector-arg bogus=1 --out $T/o", "unknown option(s) bogus"),
    ("trials isolated --detector antipodal --keep-errors --out $T/o", "--keep-errors applies to --resume"),
    ("trials isolated --detector antipodal --on-detector-error maybe --out $T/o", "invalid choice"),
    ("eval-ap --grasps $T/g --data $T/d --detector antipodal --detector-timeout 3", "--detector-timeout applies"),
])
def test_remote_options_are_checked(argv, fragment, tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("SBGRASP_TRACEBACK", raising=False)
    rc = _status(argv.replace("$T", str(tmp_path)).split())
    out, err = capsys.readouterr()
    assert rc == 2, err
    lines = _error_lines(err)
    assert len(lines) == 1 and lines[0].startswith("sbgrasp: error: ") and fragment in lines[0], err
    assert not (tmp_path / "o").exists()


def test_a_privileged_server_needs_send_privileged(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("SBGRASP_TRACEBACK", raising=False)
    srv = serve_spec("oracle", port=0, quiet=True, background=True)
    try:
        rc = _status(["trials", "isolated", "--detector", f"remote:127.0.0.1:{srv.port}", "--trials", "1",
                      "--out", str(tmp_path / "o")])
    finally:
        srv.close()
    err = capsys.readouterr().err
    assert rc == 2
    lines = _error_lines(err)
    assert len(lines) == 1 and "is privileged" in lines[0] and "--send-privileged" in lines[0], err


def test_help_mentions_remote_detectors(capsys):
    for argv in (["trials", "--help"], ["eval-ap", "--help"], ["serve-detector", "--help"]):
        assert _status(argv) == 0
        text = " ".join(capsys.readouterr().out.split())
        assert "remote:HOST:PORT" in text, argv
