"""Where trials run: in worker processes on this machine, or on a Ray cluster.

Both backends run :func:`sbgrasp.trials.episode.run_trial` with the same inputs,
so the figures do not depend on the backend or the worker count. A worker that
dies (even from a segfault in the physics engine) costs only its trial, which is
recorded as an error and retried once.

A trial's final failure reaches ``on_error(spec, message, retries, kind)`` with ``kind`` one of
:data:`ERROR_KINDS`: ``"detector"`` (the detector's ``detect`` raised: an exception of an
in-process detector, malformed grasps, a remote detector that timed out, dropped the connection
or is not there), ``"worker"`` (the worker process died) or ``"trial"`` (anything else).
``should_stop()``, when given, is asked before each trial is handed out: once it is true no
further trial starts (those in flight finish), and the rest stay unstarted (a resume runs them).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import sys
import time
import traceback
from dataclasses import dataclass, field
from multiprocessing.connection import wait
from pathlib import Path
from typing import Callable

from sbgrasp.core.numerics import ChildEnvironment, child_environment, numerics_report
from sbgrasp.trials.protocol import Protocol, TrialSpec


@dataclass
class Job:
    """What a worker needs: protocol, detector spec and options, video settings."""

    protocol: dict
    detector: str
    detector_kwargs: dict = field(default_factory=dict)
    video: str = "none"            # none | failures | all
    video_dir: str | None = None
    threads_per_worker: int = 1
    attribute_failures: bool = False
    save_observations: str | None = None  # write each attempt's observation here (the wire format)
    privileged: bool = False              # the detector's flag, as the runner found it when it loaded it


ERROR_KINDS = ("detector", "worker", "trial")
_DETECTOR_ERROR_FLAG = "sbgrasp_detector_error"


def error_kind(exc: BaseException) -> str:
    """``"detector"`` for an exception raised by a worker's detector (see :class:`_WorkerDetector`),
    else ``"trial"``. The flag is an attribute of the exception, so it survives pickling (Ray)."""
    return "detector" if getattr(exc, _DETECTOR_ERROR_FLAG, False) else "trial"


def observation_path(folder, trial: int, attempt: int) -> Path:
    """Where ``--save-observations`` writes an attempt's observation: ``trial{T:04d}_attempt{A:02d}.npz``
    (beside ``npy:DIR``'s ``.npy`` names)."""
    return Path(folder) / f"trial{int(trial):04d}_attempt{int(attempt):02d}.npz"


class _WorkerDetector:
    """A worker's detector, as :func:`sbgrasp.trials.episode.run_trial` sees it.

    Whatever ``detect`` raises is flagged a detector error (:func:`error_kind`). A remote detector
    whose server does not answer when the worker starts is loaded again at the trial's first
    attempt, so a server that is down then costs that trial (a recorded detector error), not the
    worker. With ``job.save_observations`` each attempt's observation is written first (no ground
    truth). Every other attribute is the loaded detector's.
    """

    def __init__(self, job: Job):
        self._job = job
        self._det = None
        self._save_dir = job.save_observations
        try:
            self._load()
        except OSError as exc:
            from sbgrasp.detectors.remote import RemoteDetectorError

            if not (isinstance(exc, RemoteDetectorError) and job.detector.startswith("remote:")):
                raise

    def _load(self):
        from sbgrasp.detectors.registry import load_detector

        self._det = load_detector(self._job.detector, **self._job.detector_kwargs)
        return self._det

    def __getattr__(self, name):
        if name.startswith("_"):
            raise AttributeError(name)
        det = self.__dict__.get("_det")
        if det is None:
            if name == "privileged":
                return bool(self._job.privileged)
            raise AttributeError(name)
        return getattr(det, name)

    def detect(self, inp):
        if self._save_dir:
            from sbgrasp.detectors.remote import save_observation

            save_observation(observation_path(self._save_dir, inp.trial, inp.attempt), inp)
        try:
            det = self._det if self._det is not None else self._load()
            return det.detect(inp)
        except Exception as exc:
            try:
                setattr(exc, _DETECTOR_ERROR_FLAG, True)
            except Exception:  # noqa: BLE001 - an exception type that takes no attributes stays a trial error
                pass
            raise

    def close(self) -> None:
        inner = getattr(self._det, "inner", None)
        if hasattr(inner, "close"):
            try:
                inner.close()
            except Exception:  # noqa: BLE001
                pass


def _warm_up_in_background(detector):
    """A started thread running the loaded detector's ``warm_up()`` (see
    :class:`sbgrasp.detectors.base.Detector`), or None where it has none. The thread's ``seconds``
    is how long the warm-up took; an error in it is left for the first ``detect`` to raise."""
    import threading

    det = detector.__dict__.get("_det")
    warm = None
    for obj in (det, getattr(det, "inner", None)):
        warm = getattr(obj, "warm_up", None) if obj is not None else None
        if callable(warm):
            break
    if not callable(warm):
        return None

    def run():
        t = time.perf_counter()
        try:
            warm()
        except Exception:  # noqa: BLE001 - detect() raises the real error, as a trial's
            pass
        thread.seconds = round(time.perf_counter() - t, 4)

    thread = threading.Thread(target=run, name="sbgrasp-warm-up", daemon=True)
    thread.seconds = None
    thread.start()
    return thread


class _TrialWorker:
    """Lives in a worker: one environment and one detector, reused across trials.

    ``timings_s`` says where its start-up went (``env``: building the environment, with the
    renderer's context and the cell's assets; ``detector``: loading the detector)."""

    def __init__(self, job: Job):
        os.environ.setdefault("OMP_NUM_THREADS", str(job.threads_per_worker))
        from sbgrasp.trials.episode import make_env

        self.job = job
        self.protocol = Protocol.from_dict(job.protocol)
        t0 = time.perf_counter()
        self.detector = _WorkerDetector(job)
        warming = _warm_up_in_background(self.detector)   # (the detector's imports, beside the env's build)
        t1 = time.perf_counter()
        self.env = make_env(self.protocol, render=job.video != "none")
        t2 = time.perf_counter()
        if warming is not None:
            warming.join()
        self.attribution = None
        if job.attribute_failures:
            from sbgrasp.detectors.physics_oracle import attribution_oracle

            self.attribution = attribution_oracle()
        self.timings_s = {"detector": t1 - t0, "env": t2 - t1, "attribution": time.perf_counter() - t2}
        if warming is not None:
            self.timings_s["warm_up"] = warming.seconds
        torch = sys.modules.get("torch")  # only a detector that uses torch has loaded it: never import it here
        if torch is not None:
            torch.set_num_threads(job.threads_per_worker)

    def detector_info(self) -> dict:
        """What the runner records about the detector: ``loaded`` (False when a remote server did
        not answer at start-up), its ``privileged`` flag and, for a remote detector, ``remote``
        (address, options, handshake), and ``settings`` where the detector reports its effective
        options (the learned detectors: every keyword, defaults included, and the weights)."""
        det = self.detector.__dict__.get("_det")
        if det is None:
            return {"loaded": False}
        inner = getattr(det, "inner", det)
        return {"loaded": True, "privileged": bool(getattr(det, "privileged", False)),
                "remote": inner.config_dict() if hasattr(inner, "config_dict") else None,
                "settings": inner.settings() if hasattr(inner, "settings") else None}

    def env_config(self) -> dict:
        """Every setting of this worker's environment (what ``config.json`` records as ``env``)."""
        cfg = self.env.unwrapped.config_dict()
        cfg["renderer"] = self.env.unwrapped.renderer
        return cfg

    def run(self, spec: TrialSpec, on_attempt: Callable[[dict], None] | None = None):
        from sbgrasp.trials.episode import run_trial

        recorder = None
        if self.job.video != "none":
            from sbgrasp.trials.video import TrialRecorder

            recorder = TrialRecorder(self.job.video_dir, spec, keep=self.job.video)
        rows, trial = run_trial(self.env, self.detector, self.protocol, spec, recorder=recorder,
                                on_attempt=on_attempt, attribution=self.attribution)
        if recorder is not None:
            trial["video"] = recorder.finish(success=trial["successes"] == trial["attempts"] and trial["attempts"] > 0,
                                             all_removed=trial["objects_removed"] == trial["objects_placed"])
            trial["video_frames"] = recorder.frames if trial["video"] else 0
            trial["video_render_s"] = recorder.render_s
        return rows, trial

    def close(self):
        self.detector.close()
        self.env.close()


def _worker_main(conn, job: Job, spawned_at: float = 0.0) -> None:
    """A worker process: build the worker, say "ready" (with the environment's settings and where
    the start-up went), then run the trials it is sent until it is sent None."""
    entered = time.time()
    try:
        worker = _TrialWorker(job)
        info = {"env": worker.env_config(), "detector": worker.detector_info(), "pid": os.getpid(),
                "numerics": numerics_report(),
                "timings_s": {"process_start": entered - spawned_at if spawned_at else None, **worker.timings_s},
                "ready_at": time.time()}
    except Exception:
        conn.send(("fatal", None, traceback.format_exc()))
        return
    conn.send(("ready", None, info))
    while True:
        msg = conn.recv()
        if msg is None:
            break
        spec_dict, extras = msg
        spec = TrialSpec(**spec_dict)
        if "privileged" in extras:
            job.privileged = bool(extras["privileged"])
        try:
            rows, trial = worker.run(spec, on_attempt=lambda row: conn.send(("attempt", spec.index, row)))
            conn.send(("trial", spec.index, trial))
        except Exception as exc:
            conn.send(("error", spec.index, (traceback.format_exc(), error_kind(exc))))
    worker.close()


def _error_payload(payload) -> tuple[str, str]:
    """(message, kind) of an "error" message from a worker."""
    if isinstance(payload, tuple) and len(payload) == 2:
        return str(payload[0]), str(payload[1])
    return str(payload), "trial"


def _stopping(should_stop) -> bool:
    return bool(should_stop is not None and should_stop())


class WorkerCrash(RuntimeError):
    """A worker process could not start. The message is one line (the worker's error); ``detail``
    holds the worker's whole traceback."""

    def __init__(self, message: str, detail: str = ""):
        last = [line for line in str(detail).strip().splitlines() if line.strip()]
        super().__init__(f"{message}: {last[-1].strip()}" if last else message)
        self.detail = detail


#: thread counts a worker process is started with (unless set already): ``threads_per_worker``
#: BLAS / OpenMP / llvmpipe threads each, so that N workers use N cores and leave the runner its
#: own (no oversubscription). Rendered images do not depend on LP_NUM_THREADS (checked bit for bit).
_POOLED_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "LP_NUM_THREADS")


class LocalPool:
    """Worker processes on this machine (spawned, so each has its own simulator), started as soon
    as the run knows its job so that their start-up (imports, renderer context, assets, detector)
    overlaps the runner's own; they are reused for every trial of the run.

    ``wait_ready()`` returns the first worker's "ready" report (its environment settings and
    start-up timings); ``run(specs, ...)`` hands trials out one at a time to whichever worker is
    free (so none idles while trials are left) and replaces a worker that dies; ``close()``
    stops them. A worker that cannot start raises :class:`WorkerCrash`.
    """

    def __init__(self, job: Job, workers: int):
        if workers < 1:
            raise ValueError(f"workers must be a positive integer, got {workers!r}")
        self.job = job
        self.workers = int(workers)
        self._ctx = mp.get_context("spawn")
        self._busy: dict = {}    # conn -> (process, spec or None)
        self._procs: list = []
        self._idle: list = []    # conns that said "ready" and wait for a trial
        self.ready_reports: list[dict] = []
        self.started_at = time.time()
        self.first_trial_at: float | None = None
        self._child_env = {k: str(job.threads_per_worker) for k in _POOLED_THREAD_VARS}
        self._child_env.update(child_environment())  # portable floating point (sbgrasp.core.numerics)
        for _ in range(self.workers):
            self._spawn()

    def _spawn(self):
        parent, child = self._ctx.Pipe()
        p = self._ctx.Process(target=_worker_main, args=(child, self.job, time.time()), daemon=True)
        with ChildEnvironment(self._child_env):
            p.start()
        child.close()
        self._busy[parent] = (p, None)
        self._procs.append(p)
        return parent

    def _receive(self, timeout=None):
        """[(conn, message or None if the worker died)] of the workers that have something to say."""
        conns = list(self._busy)
        sentinels = {self._busy[c][0].sentinel: c for c in conns}
        out = []
        for r in wait(conns + list(sentinels), timeout=timeout):
            conn = sentinels.get(r, r)
            if conn not in self._busy or any(conn is c for c, _ in out):
                continue
            try:
                if r in sentinels and not conn.poll():
                    raise EOFError
                out.append((conn, conn.recv()))
            except (EOFError, ConnectionError, OSError):
                out.append((conn, None))
        return out

    def _note_ready(self, conn, info) -> None:
        self.ready_reports.append(info if isinstance(info, dict) else {})
        self._idle.append(conn)

    def wait_ready(self) -> dict:
        """Block until one worker is ready and return its report; WorkerCrash if one cannot start
        (or every worker died before saying ready)."""
        while not self.ready_reports:
            if not self._busy:
                raise WorkerCrash("no worker could start")
            for conn, msg in self._receive():
                if msg is None:
                    p, _ = self._busy.pop(conn)
                    p.join(timeout=1)
                    raise WorkerCrash(f"a worker process died while starting (exit code {p.exitcode})")
                kind, _, payload = msg
                if kind == "fatal":
                    raise WorkerCrash("a worker could not start", payload)
                if kind == "ready":
                    self._note_ready(conn, payload)
        return self.ready_reports[0]

    def run(self, specs: list[TrialSpec], on_attempt, on_trial, on_error, max_retries: int = 1,
            should_stop: Callable[[], bool] | None = None, extras: dict | None = None) -> None:
        """Run ``specs`` on the pool; callbacks as for :func:`run_local`. ``extras`` travel with
        every trial (``privileged``: the detector's flag as the runner found it)."""
        pending = list(specs)
        retries: dict[int, int] = {}
        extras = dict(extras or {})

        def fail(spec: TrialSpec, message: str, kind: str) -> None:
            n = retries.get(spec.index, 0)
            if n < max_retries:
                retries[spec.index] = n + 1
                pending.insert(0, spec)
            else:
                on_error(spec, message, n, kind)

        def feed(conn) -> None:
            p, _ = self._busy[conn]
            if pending and not _stopping(should_stop):
                spec = pending.pop(0)
                self._busy[conn] = (p, spec)
                if self.first_trial_at is None:
                    self.first_trial_at = time.time()
                conn.send((spec.to_dict(), extras))
            else:
                conn.send(None)
                self._busy.pop(conn)

        idle, self._idle = self._idle, []
        for conn in idle:
            feed(conn)
        while self._busy:
            for conn, msg in self._receive():
                if conn not in self._busy:
                    continue
                p, spec = self._busy[conn]
                if msg is None:
                    # the worker died (crash, kill, segfault): its trial is an error; replace the worker
                    self._busy.pop(conn)
                    p.join(timeout=1)
                    if spec is not None:
                        fail(spec, f"worker process died (exit code {p.exitcode}) during trial {spec.index}", "worker")
                    if pending and not _stopping(should_stop):
                        self._spawn()  # the replacement asks for work when it is ready
                    continue
                kind, index, payload = msg
                if kind == "fatal":
                    raise WorkerCrash("a worker could not start", payload)
                if kind == "ready":
                    self.ready_reports.append(payload if isinstance(payload, dict) else {})
                    feed(conn)
                elif kind == "attempt":
                    on_attempt(payload)
                elif kind == "trial":
                    payload["retries"] = retries.get(index, 0)
                    on_trial(payload)
                    feed(conn)
                elif kind == "error":
                    fail(spec, *_error_payload(payload))
                    feed(conn)

    def close(self) -> None:
        """Stop every worker. A worker has sent all it had when it is told to stop (or is not
        needed): it is terminated rather than waited for while it tears its simulator down."""
        for conn in list(self._busy):
            try:
                conn.send(None)
            except (OSError, ValueError):
                pass
        for p in self._procs:
            if p.is_alive():
                p.terminate()
        for p in self._procs:
            p.join(timeout=2)
        self._busy.clear()
        self._idle = []

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def run_local(job: Job, specs: list[TrialSpec], workers: int, on_attempt, on_trial, on_error,
              max_retries: int = 1, should_stop: Callable[[], bool] | None = None,
              pool: LocalPool | None = None, extras: dict | None = None) -> None:
    """Run ``specs`` in ``workers`` processes (spawned, so each has its own simulator; one worker
    is still a separate process, so a segfault cannot take the runner down).

    Callbacks run in this process, in arrival order: ``on_attempt(row)``,
    ``on_trial(row)``, ``on_error(spec, message, retries, kind)`` (the final failure of a trial;
    ``kind`` in :data:`ERROR_KINDS`). Attempt rows of a trial that later fails are discarded by
    the caller (the trial row is what makes a trial count). ``should_stop``: see the module docstring.
    ``pool``: workers started earlier (:class:`LocalPool`; closed here). ``SBGRASP_INLINE=1``
    runs the trials in this process instead (tests).
    """
    if pool is None and os.environ.get("SBGRASP_INLINE") == "1":
        _run_inline(job, specs, on_attempt, on_trial, on_error, max_retries, should_stop)
        return
    pool = pool or LocalPool(job, max(1, min(workers, len(specs))))
    try:
        pool.run(specs, on_attempt, on_trial, on_error, max_retries=max_retries, should_stop=should_stop,
                 extras=extras)
    finally:
        pool.close()


def _run_inline(job, specs, on_attempt, on_trial, on_error, max_retries, should_stop=None) -> None:
    """The trials in this process, one after another (``SBGRASP_INLINE=1``: tests)."""
    worker = _TrialWorker(job)
    try:
        for spec in specs:
            if _stopping(should_stop):
                break
            for k in range(max_retries + 1):
                try:
                    rows, trial = worker.run(spec, on_attempt=on_attempt)
                    trial["retries"] = k
                    on_trial(trial)
                    break
                except Exception as exc:
                    if k == max_retries:
                        on_error(spec, traceback.format_exc(), k, error_kind(exc))
    finally:
        worker.close()


#: a Ray worker process's trial worker, kept for the tasks that follow with the same job (Ray
#: reuses a task's worker process): (job key, :class:`_TrialWorker`)
_RAY_WORKER: list = []

#: seconds to wait for the head's TCP port to answer before a run on ``--address`` gives up
RAY_CONNECT_TIMEOUT_S = 10.0


class RayClusterUnreachable(ConnectionError):
    """The Ray cluster at ``--address`` does not answer, or refuses this client (token, version)."""


def _import_ray():
    try:
        import ray
    except ImportError as exc:
        raise RuntimeError("the ray backend needs Ray: pip install 'sbgrasp[ray]' (or 'ray[default]')") from exc
    return ray


def _split_ray_address(address: str) -> tuple[str, int] | None:
    """(host, port) of a Ray address ``HOST:PORT`` or ``ray://HOST:PORT``; None for ``auto``
    (Ray finds the cluster itself). ValueError for anything else."""
    text = str(address).strip()
    if text == "auto":
        return None
    rest = text[len("ray://"):] if text.startswith("ray://") else text
    host, sep, port = rest.rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"--address must be HOST:PORT (the head's GCS port, 6379 unless `ray start --head "
                         f"--port` chose another), ray://HOST:PORT or auto, got {address!r}")
    return host, int(port)


def check_ray_address(address: str | None, timeout_s: float = RAY_CONNECT_TIMEOUT_S) -> None:
    """Fail fast, before a run writes anything, where ``--backend ray`` cannot work: Ray not
    installed (RuntimeError), a malformed address (ValueError), or nothing answering on the
    head's port within ``timeout_s`` seconds (:class:`RayClusterUnreachable`; Ray itself would
    keep retrying for minutes). ``address`` None: a local Ray is started, nothing to check."""
    import socket

    _import_ray()
    if not address:
        return
    hostport = _split_ray_address(address)
    if hostport is None:
        return
    try:
        with socket.create_connection(hostport, timeout=timeout_s):
            pass
    except OSError as exc:
        raise RayClusterUnreachable(
            f"no Ray cluster answers at {address} ({exc.strerror or exc}); start its head with "
            "`ray start --head --port PORT` (docs/guide/cluster.md) and give --address HOST:PORT") from exc


def _ray_init(ray, address: str | None, workers: int) -> None:
    """Join the cluster at ``address``, or start a local Ray with ``workers`` CPUs on 127.0.0.1."""
    if address:
        check_ray_address(address)
        try:
            ray.init(address=address, log_to_driver=False)
        except ConnectionError as exc:  # ray.exceptions.AuthenticationError and friends
            raise RayClusterUnreachable(f"cannot join the Ray cluster at {address}: {exc}") from exc
    else:
        # Ray takes 127.0.0.1 as a request for "this machine" and registers the node under the address
        # of the outward interface, unless it believes it cannot form a multi-node cluster (its
        # RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0, read when ray is imported): the same switch, for this call
        try:
            from ray._private import ray_constants
        except ImportError:  # another Ray layout: its default
            ray_constants = None
        saved = getattr(ray_constants, "ENABLE_RAY_CLUSTER", None)
        if saved is not None:
            ray_constants.ENABLE_RAY_CLUSTER = False
        try:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False, _node_ip_address="127.0.0.1")
        finally:
            if saved is not None:
                ray_constants.ENABLE_RAY_CLUSTER = saved


def _ray_trial(job_dict: dict, spec_dict: dict):
    """A Ray task's body: run one trial with this process's worker (built at its first trial,
    reused while the job stays the same). Returns (attempt rows, trial row)."""
    import json

    key = json.dumps(job_dict, sort_keys=True, default=str)
    if _RAY_WORKER and _RAY_WORKER[0] != key:  # another run's job: its worker goes
        old = _RAY_WORKER[1]
        _RAY_WORKER.clear()
        old.close()
    if not _RAY_WORKER:
        _RAY_WORKER.extend([key, _TrialWorker(Job(**job_dict))])
    rows: list = []
    _, trial = _RAY_WORKER[1].run(TrialSpec(**spec_dict), on_attempt=rows.append)
    return rows, trial


def _ray_error_kind(ray, exc: BaseException) -> str:
    """The :data:`ERROR_KINDS` kind of a failed Ray task: ``"worker"`` when its process or node
    died (or its result was lost with a node), else the task's own exception's kind."""
    lost = tuple(getattr(ray.exceptions, n) for n in ("WorkerCrashedError", "NodeDiedError", "ObjectLostError",
                                                      "OwnerDiedError", "LocalRayletDiedError",
                                                      "ActorDiedError", "TaskCancelledError")
                 if hasattr(ray.exceptions, n))
    if isinstance(exc, lost):
        return "worker"
    return error_kind(getattr(exc, "cause", None) or exc)  # a RayTaskError carries the task's exception


def run_ray(job: Job, specs: list[TrialSpec], workers: int, on_attempt, on_trial, on_error,
            address: str | None = None, max_retries: int = 1, should_stop: Callable[[], bool] | None = None) -> None:
    """Run trials as Ray tasks, at most ``workers`` at a time (a local Ray with ``workers`` CPUs
    on 127.0.0.1, or the cluster at ``address``: there ``workers`` is how many of its CPUs the run
    takes at once).

    Each task takes one CPU and runs one trial in a Ray worker process, which builds its
    environment and detector at its first trial and keeps them for the next ones (as a local
    worker does). Attempt rows come back with the trial, so a trial lost with its node leaves no
    row. A trial whose task fails (an exception, a worker process or node that died, a result
    lost with its node) is submitted again, up to ``max_retries`` times, by this process (Ray's
    own retries are off, so the count is the trial row's ``retries``, as with the local backend);
    then it is an error row (a resume runs it again). Once ``should_stop()`` is true no further
    trial is submitted (those in flight finish), so the rest stay unstarted for a resume. Callbacks
    as for :func:`run_local`. The callbacks run in this process; a run killed here loses only the
    trials in flight (Ray cancels the tasks of a driver that dies).
    """
    import dataclasses

    if workers < 1:
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    ray = _import_ray()
    started_here = False
    if not ray.is_initialized():
        _ray_init(ray, address, workers)
        started_here = True
    # portable floating point in the task processes, as in local workers (sbgrasp.core.numerics)
    trial_task = ray.remote(num_cpus=1, max_retries=0, runtime_env={"env_vars": child_environment()})(_ray_trial)
    job_dict = dataclasses.asdict(job)
    pending = list(specs)
    retries: dict[int, int] = {}
    in_flight: dict = {}  # ref -> spec
    try:
        while pending or in_flight:
            while pending and len(in_flight) < workers and not _stopping(should_stop):
                spec = pending.pop(0)
                in_flight[trial_task.remote(job_dict, spec.to_dict())] = spec
            if not in_flight:
                break  # stopped: the rest stay unstarted
            done, _ = ray.wait(list(in_flight), num_returns=1)
            for ref in done:
                spec = in_flight.pop(ref)
                try:
                    rows, trial = ray.get(ref)
                except Exception as exc:  # noqa: BLE001 - the trial's exception, or its process / node died
                    n = retries.get(spec.index, 0)
                    if n < max_retries:
                        retries[spec.index] = n + 1
                        pending.insert(0, spec)
                    else:
                        on_error(spec, f"{type(exc).__name__}: {exc}", n, _ray_error_kind(ray, exc))
                    continue
                for row in rows:
                    on_attempt(row)
                trial["retries"] = retries.get(spec.index, 0)
                on_trial(trial)
    finally:
        for ref in in_flight:
            try:
                ray.cancel(ref, force=True)
            except Exception:  # noqa: BLE001 - a task that finished or whose node is gone
                pass
        if started_here:
            ray.shutdown()
