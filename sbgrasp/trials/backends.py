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
import traceback
from dataclasses import dataclass, field
from multiprocessing.connection import wait
from pathlib import Path
from typing import Callable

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


class _TrialWorker:
    """Lives in a worker: one environment and one detector, reused across trials."""

    def __init__(self, job: Job):
        os.environ.setdefault("OMP_NUM_THREADS", str(job.threads_per_worker))
        from sbgrasp.trials.episode import make_env

        self.job = job
        self.protocol = Protocol.from_dict(job.protocol)
        self.detector = _WorkerDetector(job)
        self.env = make_env(self.protocol, render=job.video != "none")
        self.attribution = None
        if job.attribute_failures:
            from sbgrasp.detectors.physics_oracle import attribution_oracle

            self.attribution = attribution_oracle()
        try:
            import torch

            torch.set_num_threads(job.threads_per_worker)
        except ImportError:
            pass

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


def _worker_main(conn, job: Job) -> None:
    try:
        worker = _TrialWorker(job)
    except Exception:
        conn.send(("fatal", None, traceback.format_exc()))
        return
    conn.send(("ready", None, None))
    while True:
        msg = conn.recv()
        if msg is None:
            break
        spec = TrialSpec(**msg)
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


def run_local(job: Job, specs: list[TrialSpec], workers: int, on_attempt, on_trial, on_error,
              max_retries: int = 1, should_stop: Callable[[], bool] | None = None) -> None:
    """Run ``specs`` in ``workers`` processes (spawned, so each has its own simulator).

    Callbacks run in this process, in arrival order: ``on_attempt(row)``,
    ``on_trial(row)``, ``on_error(spec, message, retries, kind)`` (the final failure of a trial;
    ``kind`` in :data:`ERROR_KINDS`). Attempt rows of a trial that later fails are discarded by
    the caller (the trial row is what makes a trial count). ``should_stop``: see the module docstring.
    """
    if workers <= 1:
        _run_inline(job, specs, on_attempt, on_trial, on_error, max_retries, should_stop)
        return
    ctx = mp.get_context("spawn")
    pending = list(specs)
    retries: dict[int, int] = {}
    busy: dict = {}   # conn -> (process, spec or None)
    procs: list = []

    def spawn():
        parent, child = ctx.Pipe()
        p = ctx.Process(target=_worker_main, args=(child, job), daemon=True)
        p.start()
        child.close()
        busy[parent] = (p, None)
        procs.append(p)
        return parent

    def fail(spec: TrialSpec, message: str, kind: str) -> None:
        n = retries.get(spec.index, 0)
        if n < max_retries:
            retries[spec.index] = n + 1
            pending.insert(0, spec)
        else:
            on_error(spec, message, n, kind)

    def feed(conn) -> None:
        p, _ = busy[conn]
        if pending and not _stopping(should_stop):
            spec = pending.pop(0)
            busy[conn] = (p, spec)
            conn.send(spec.to_dict())
        else:
            conn.send(None)
            busy.pop(conn)

    for _ in range(min(workers, len(specs))):
        spawn()
    try:
        while busy:
            conns = list(busy)
            sentinels = {busy[c][0].sentinel: c for c in conns}
            ready = wait(conns + list(sentinels))
            for r in ready:
                conn = sentinels.get(r, r)
                if conn not in busy:
                    continue
                p, spec = busy[conn]
                try:
                    if r in sentinels and not conn.poll():
                        raise EOFError
                    kind, index, payload = conn.recv()
                except (EOFError, ConnectionError, OSError):
                    # the worker died (crash, kill, segfault): its trial is an error; replace the worker
                    busy.pop(conn)
                    p.join(timeout=1)
                    code = p.exitcode
                    if spec is not None:
                        fail(spec, f"worker process died (exit code {code}) during trial {spec.index}", "worker")
                    if pending and not _stopping(should_stop):
                        spawn()  # the replacement asks for work when it is ready
                    continue
                if kind == "fatal":
                    raise WorkerCrash("a worker could not start", payload)
                if kind == "ready":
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
    finally:
        for p in procs:
            if p.is_alive():
                p.terminate()
            p.join(timeout=2)


def _run_inline(job, specs, on_attempt, on_trial, on_error, max_retries, should_stop=None) -> None:
    """One worker: still a separate process per run, so a segfault cannot take the runner down."""
    if os.environ.get("SBGRASP_INLINE") == "1":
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
        return
    # a single subprocess worker, with the same crash handling as the pool
    _pool_of_one(job, specs, on_attempt, on_trial, on_error, max_retries, should_stop)


def _pool_of_one(job, specs, on_attempt, on_trial, on_error, max_retries, should_stop=None) -> None:
    ctx = mp.get_context("spawn")
    pending = list(specs)
    retries: dict[int, int] = {}
    while pending and not _stopping(should_stop):
        parent, child = ctx.Pipe()
        p = ctx.Process(target=_worker_main, args=(child, job), daemon=True)
        p.start()
        child.close()
        current = None
        try:
            while True:
                if not parent.poll(None) and not p.is_alive():
                    raise EOFError
                kind, index, payload = parent.recv()
                if kind == "fatal":
                    raise WorkerCrash("the worker could not start", payload)
                if kind in ("ready", "trial", "error"):
                    if kind == "trial":
                        payload["retries"] = retries.get(index, 0)
                        on_trial(payload)
                    elif kind == "error":
                        message, ekind = _error_payload(payload)
                        _retry_or_fail(current, message, retries, pending, on_error, max_retries, ekind)
                    current = None
                    if not pending or _stopping(should_stop):
                        parent.send(None)
                        break
                    current = pending.pop(0)
                    parent.send(current.to_dict())
                elif kind == "attempt":
                    on_attempt(payload)
        except (EOFError, ConnectionError, OSError):
            p.join(timeout=1)
            if current is not None:
                _retry_or_fail(current, f"worker process died (exit code {p.exitcode}) during trial {current.index}",
                               retries, pending, on_error, max_retries, "worker")
            if _stopping(should_stop):
                break
        finally:
            p.join(timeout=5)
            if p.is_alive():
                p.terminate()


def _retry_or_fail(spec, message, retries, pending, on_error, max_retries, kind: str = "trial") -> None:
    n = retries.get(spec.index, 0)
    if n < max_retries:
        retries[spec.index] = n + 1
        pending.insert(0, spec)
    else:
        on_error(spec, message, n, kind)


def run_ray(job: Job, specs: list[TrialSpec], workers: int, on_attempt, on_trial, on_error,
            address: str | None = None, max_retries: int = 1, should_stop: Callable[[], bool] | None = None) -> None:
    """Run trials as Ray tasks (a local Ray on loopback, or the cluster at ``address``).

    Each task builds a worker for its trial; attempt rows come back with the trial.
    A task whose process dies is retried once by Ray (``max_retries``). Once ``should_stop()``
    is true the tasks not finished yet are cancelled (their trials stay unstarted).
    """
    try:
        import ray
    except ImportError as exc:
        raise RuntimeError("the ray backend needs Ray: pip install 'sbgrasp[ray]'") from exc
    started_here = False
    if not ray.is_initialized():
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False,
                     _node_ip_address="127.0.0.1")
        started_here = True

    @ray.remote(max_retries=max_retries, num_cpus=1)
    def trial_task(job_dict, spec_dict):
        worker = _TrialWorker(Job(**job_dict))
        rows: list = []
        try:
            _, trial = worker.run(TrialSpec(**spec_dict), on_attempt=rows.append)
        finally:
            worker.close()
        return rows, trial

    import dataclasses

    refs = {trial_task.remote(dataclasses.asdict(job), s.to_dict()): s for s in specs}
    try:
        remaining = list(refs)
        while remaining:
            done, remaining = ray.wait(remaining, num_returns=1)
            for ref in done:
                spec = refs[ref]
                try:
                    rows, trial = ray.get(ref)
                except Exception as exc:  # task error or a worker that died past its retries
                    cause = getattr(exc, "cause", None) or exc  # a RayTaskError carries the task's exception
                    on_error(spec, f"{type(exc).__name__}: {exc}", max_retries, error_kind(cause))
                    if _stopping(should_stop):
                        for r in remaining:
                            ray.cancel(r)
                        remaining = []
                        break
                    continue
                for row in rows:
                    on_attempt(row)
                on_trial(trial)
    finally:
        if started_here:
            ray.shutdown()
