"""The trial runner: a protocol x a detector -> results directory (config, JSON lines, summary, report).

Every attempt row is appended and flushed the moment it arrives, so a killed run
loses nothing that was finished; ``resume=True`` skips finished trials and never
duplicates one. The summary does not depend on the backend or worker count
(trials are independent and seeded from the protocol alone).

A trial whose detector raises (an in-process exception, malformed grasps, a remote detector
that timed out, dropped the connection or went away) is retried once, then recorded in
trials.jsonl with status "error" and ``error_kind: "detector"``; the run goes on, or, with
``stop_on_detector_error``, hands out no further trial and raises :class:`RunStopped` once the
trials in flight are done (the others stay unstarted). ``resume=True`` runs the unstarted
trials and, unless ``retry_errors=False``, the errored ones again: their error rows (and
attempt rows) are removed first, so each trial has one row and the summary counts it once.
"""

from __future__ import annotations

import datetime as _dt
import os
import platform
import sys
from dataclasses import dataclass, field
from pathlib import Path

from sbgrasp.core.numerics import numerics_mismatch
from sbgrasp.trials.backends import Job, LocalPool, WorkerCrash, check_ray_address, run_local, run_ray
from sbgrasp.trials.protocol import Protocol, trial_list
from sbgrasp.trials.records import TrialRecord
from sbgrasp.trials.results import ResultsWriter, finished_trials, load_config, prepare_resume


class RunStopped(RuntimeError):
    """The run stopped after a detector error (``stop_on_detector_error``); the results written
    so far are complete and ``resume=True`` finishes the run. ``summary``: the summary dict;
    ``trial``: the index of the trial that stopped it; ``unstarted``: trials not run."""

    def __init__(self, message: str, summary: dict, trial: int, unstarted: int, reason: str = ""):
        super().__init__(message)
        self.summary = summary
        self.trial = trial
        self.unstarted = unstarted
        self.reason = reason  # the last line of the detector error


@dataclass
class RunOptions:
    """How to run: out directory, trial limit, workers, backend, videos, resume."""

    out_dir: str
    limit: int | None = None
    workers: int = 1
    backend: str = "local"          # local | ray
    ray_address: str | None = None
    video: str = "none"             # none | failures | all
    resume: bool = False
    detector_kwargs: dict = field(default_factory=dict)
    progress: bool = True
    report: bool = True
    attribute_failures: bool = False  # after each failed attempt, ask the physics oracle whether the cell could
    stop_on_detector_error: bool = False  # after a trial's detector error: hand out no further trial
    retry_errors: bool = True       # a resume runs the trials that ended in an error again
    save_observations: str | None = None  # write each attempt's observation to DIR/trial{T:04d}_attempt{A:02d}.npz


def environment_config(protocol: Protocol) -> dict:
    """Every physics / camera / gripper / attempt setting the protocol's trials run with."""
    from sbgrasp.trials.episode import make_env

    env = make_env(protocol)
    try:
        cfg = env.unwrapped.config_dict()
        cfg["renderer"] = env.unwrapped.renderer
    finally:
        env.close()
    return cfg


def detector_setting_changes(old: dict, new: dict) -> list[str]:
    """What a resumed run's detector would change: ``"key: old -> new"`` for every keyword passed
    differently that changes what the detector runs with, every recorded setting the two records
    share (the weights by their sha256), and for a learned detector the can steps (absent from a
    run made before them: off). A keyword passed now that leaves the settings as they were (the
    default given explicitly) changes nothing. Empty: the same."""
    from sbgrasp.detectors.learned import LEARNED_DETECTORS, can_step_settings

    os_, ns = old.get("settings") or {}, new.get("settings") or {}
    learned = str(new.get("name", "")).partition("@")[0] in LEARNED_DETECTORS and bool(ns)
    steps_old, steps_new = can_step_settings(recorded=os_), can_step_settings(recorded=ns)

    def setting(k, rec):
        v = rec.get(k)
        return v.get("sha256") if k == "weights" and isinstance(v, dict) else v

    def same_effect(k) -> bool:
        if k in os_ and k in ns:
            return setting(k, os_) == setting(k, ns)
        return learned and k in steps_old and steps_old[k] == steps_new[k]

    out = []
    ok, nk = old.get("kwargs") or {}, new.get("kwargs") or {}
    for k in sorted(set(ok) | set(nk)):
        if ok.get(k, "<not passed>") != nk.get(k, "<not passed>") and not same_effect(k):
            out.append(f"{k}: {ok.get(k, '<not passed>')!r} -> {nk.get(k, '<not passed>')!r}")
    passed = set(ok) | set(nk)  # a keyword passed is reported once, above
    out += [f"{k}: {setting(k, os_)!r} -> {setting(k, ns)!r}" for k in sorted(set(os_) & set(ns))
            if k not in passed and not same_effect(k)]
    if learned:
        out += [f"{k}: {steps_old[k]!r} -> {steps_new[k]!r}" for k in steps_old
                if steps_old[k] != steps_new[k] and k not in os_ and k not in passed]
    return out


def run_trials(protocol: Protocol, detector: str, options: RunOptions) -> dict:
    """Run (or resume) a protocol with a detector; returns the summary dict."""
    from sbgrasp.catalogue import load_catalogue

    out = Path(options.out_dir)
    _check_options(options)
    _check_out_dir(out, options.resume)  # before anything slow: a re-run into a used --out fails at once
    if options.backend == "ray":  # Ray missing, a malformed --address or no cluster there: before anything is written
        check_ray_address(options.ray_address)
    catalogue = load_catalogue()
    specs = trial_list(protocol, catalogue, options.limit)
    if not specs:
        raise ValueError("the protocol yields no trials")
    job = Job(protocol=protocol.to_dict(), detector=detector, detector_kwargs=options.detector_kwargs,
              video=options.video, video_dir=str(out / "videos"), attribute_failures=options.attribute_failures,
              save_observations=str(options.save_observations) if options.save_observations else None)
    done_before = _finished_before(out, options)
    n_todo = sum(1 for s in specs if s.index not in done_before)
    pool = None
    if options.backend == "local" and n_todo and os.environ.get("SBGRASP_INLINE") != "1":
        # the workers start now: their start-up overlaps the detector load and the checks below
        pool = LocalPool(job, min(options.workers, n_todo))
    try:
        return _run(protocol, detector, options, out, specs, job, pool)
    finally:
        if pool is not None:
            pool.close()


def _finished_before(out: Path, options: RunOptions) -> set:
    """The trials a resume will not run again (a guess for sizing the pool; the resume decides)."""
    if not options.resume or not (out / "trials.jsonl").exists():
        return set()
    try:
        return finished_trials(out, include_errors=not options.retry_errors)
    except Exception:  # noqa: BLE001 - a malformed file is reported by the resume itself
        return set()


def _run(protocol: Protocol, detector: str, options: RunOptions, out: Path, specs: list, job: Job,
         pool: "LocalPool | None") -> dict:
    from sbgrasp import __version__
    from sbgrasp.detectors.registry import load_detector
    from sbgrasp.trials.report import write_report
    from sbgrasp.trials.summary import write_summary

    ready = None
    if pool is not None:
        # the first worker's report: its detector and environment (this process loads neither)
        try:
            ready = pool.wait_ready()
        except WorkerCrash:
            load_detector(detector, **options.detector_kwargs)  # a bad detector spec: its own error, at once
            raise
    info = (ready or {}).get("detector") or {}
    if info.get("loaded"):
        privileged = bool(info.get("privileged"))
        detector_config = {"name": detector, "kwargs": options.detector_kwargs, "privileged": privileged}
        if info.get("remote"):
            detector_config["remote"] = info["remote"]
        if info.get("settings"):
            detector_config["settings"] = info["settings"]
    else:
        det = load_detector(detector, **options.detector_kwargs)  # fail fast on a bad detector spec
        privileged = bool(getattr(det, "privileged", False))
        detector_config = {"name": detector, "kwargs": options.detector_kwargs, "privileged": privileged}
        inner = getattr(det, "inner", det)
        if hasattr(inner, "settings"):
            detector_config["settings"] = inner.settings()
        if hasattr(inner, "config_dict"):  # a remote detector: its address, options and handshake
            detector_config["remote"] = inner.config_dict()
        if "remote" in detector_config:  # the workers open their own connections; this one would sit idle
            inner.close()
        del det, inner
    job.privileged = privileged
    config = {
        "protocol": protocol.to_dict(),
        "detector": detector_config,
        "env": None,
        "trials_requested": len(specs),
        "sbgrasp_version": __version__,
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "started": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "backend": options.backend,
        "workers": options.workers,
        "video": options.video,
        "attribute_failures": options.attribute_failures,
        "source": source_state(),
    }
    if options.save_observations:
        config["save_observations"] = str(options.save_observations)
    done: set[int] = set()
    if options.resume and (out / "config.json").exists():
        old = load_config(out)
        try:  # runs written before a protocol field existed hold its default
            old_protocol = Protocol.from_dict(old.get("protocol") or {}).to_dict()
        except Exception:  # noqa: BLE001 - a malformed or foreign config cannot be resumed either
            old_protocol = None
        old_detector = old.get("detector") if isinstance(old.get("detector"), dict) else {}
        # a remote detector may come back at another address: the handshake must match (below)
        moved = (str(old_detector.get("name", "")).startswith("remote:") and detector.startswith("remote:")
                 and bool(old_detector.get("remote")))
        if old_protocol != config["protocol"] or (old_detector.get("name") != detector and not moved):
            raise ValueError(f"cannot resume {out}: it holds a run of a different protocol or detector")
        changed = detector_setting_changes(old_detector, detector_config)
        if changed:
            raise ValueError(f"cannot resume {out}: its detector ran with other settings ({'; '.join(changed)}); "
                             "pass the run's settings as --detector-arg, or start a new run")
        if bool(old.get("attribute_failures", False)) != options.attribute_failures:
            raise ValueError(f"cannot resume {out}: it was run {'with' if old.get('attribute_failures') else 'without'} "
                             "--attribute-failures; resume it the same way")
        _check_same_remote(out, old_detector.get("remote"), detector_config.get("remote"))
        errored = finished_trials(out) - finished_trials(out, include_errors=False)
        done = prepare_resume(out, retry_errors=options.retry_errors)
        retried = sorted(errored - done)
        if done or retried:
            # the resumed run keeps its config; it records the trial count asked for now (a resume
            # with a larger --trials extends the run) and when it was resumed
            old["trials_requested"] = len(specs)
            old.setdefault("resumes", []).append({
                "at": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
                "trials_requested": len(specs), "trials_finished_before": len(done),
                "errored_trials_retried": retried, "backend": options.backend, "workers": options.workers})
            now = (ready or {}).get("numerics")
            if now is not None:  # the machine this part ran on: it may round differently
                old["resumes"][-1]["numerics"] = now
                warning = numerics_mismatch(old.get("numerics"), now)
                if warning:
                    print(f"sbgrasp: warning: resuming {out}: {warning}", file=sys.stderr)
            if "remote" in detector_config:  # the handshake of the server this part of the run used
                old["detector"].setdefault("remote_resumed", []).append(detector_config["remote"])
            config = old
    todo = _dispatch_order([s for s in specs if s.index not in done], protocol, pool)
    if not config.get("env"):  # a new run: every setting its trials run with
        if ready is not None and todo:
            config["env"] = ready["env"]
            config["numerics"] = ready.get("numerics")
            config["startup_s"] = _startup_report(pool, ready)
        else:
            config["env"] = environment_config(protocol)
            config["numerics"] = _inline_numerics(options)
    writer = ResultsWriter(out)
    writer.write_config(config)
    if pool is not None and not todo:
        pool.close()
    progress = _Progress(len(specs), len(specs) - len(todo), protocol.kind, enabled=options.progress,
                         finished=finished_counts(out) if done else None)

    def on_attempt(row: dict) -> None:
        writer.append_attempt(row)
        progress.attempt(row)

    def on_trial(row: dict) -> None:
        writer.append_trial(row)
        progress.trial(row)

    stopped: dict = {}
    ran: set[int] = set()

    def on_trial_seen(row: dict) -> None:
        ran.add(int(row["trial"]))
        on_trial(row)

    def on_error(spec, message: str, retries: int, kind: str = "trial") -> None:
        ran.add(spec.index)
        writer.append_trial(TrialRecord.error_row(spec, message, retries, kind))
        progress.error(spec, message)
        if kind == "detector" and options.stop_on_detector_error and not stopped:
            stopped.update(trial=spec.index, message=message)

    def should_stop() -> bool:
        return bool(stopped)

    try:
        if todo:
            if options.backend == "ray":
                run_ray(job, todo, options.workers, on_attempt, on_trial_seen, on_error, address=options.ray_address,
                        should_stop=should_stop)
            elif options.backend == "local":
                run_local(job, todo, options.workers, on_attempt, on_trial_seen, on_error, should_stop=should_stop,
                          pool=pool, extras={"privileged": privileged})
            else:
                raise ValueError(f"backend must be 'local' or 'ray', got {options.backend!r}")
    finally:
        writer.close()
        progress.close()
    summary = write_summary(out)
    if options.report:
        write_report(out)
    if stopped:
        unstarted = sum(1 for s in todo if s.index not in ran)
        last = [line.strip() for line in str(stopped["message"]).strip().splitlines() if line.strip()]
        reason = last[-1] if last else "no message"
        raise RunStopped(f"the run stopped after a detector error in trial {stopped['trial']} ({reason}); "
                         f"{unstarted} trial(s) not started; the results so far are in {out}, and a resume "
                         "finishes the run once the detector works again", summary, stopped["trial"], unstarted,
                         reason)
    return summary


#: tracked paths whose changes cannot change a trial: the documentation, and what
#: ``sbgrasp experiments run`` / ``render`` write into the checkout (tables, plots, README blocks)
SOURCE_STATE_IGNORED = ("docs", "README.md", "CHANGELOG.md")


def source_state() -> dict | None:
    """The git commit sbgrasp runs from and whether its tracked files differ from it
    (``{"commit": sha, "dirty": bool}``; changes under :data:`SOURCE_STATE_IGNORED` do not count,
    so the tables an experiment run renders do not mark the runs after it), or None outside a
    git checkout (an installed wheel): what a test protocol's run records to show which frozen
    state it judged."""
    import subprocess

    root = Path(__file__).resolve().parents[2]
    if not (root / ".git").exists():
        return None
    try:
        commit = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
                                timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no", "--", ".",
                                *(f":(exclude){p}" for p in SOURCE_STATE_IGNORED)],
                               capture_output=True, text=True, timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return {"commit": commit, "dirty": bool(dirty)}


def _inline_numerics(options: RunOptions) -> dict | None:
    """What decides the floating point of trials that run in this process (``SBGRASP_INLINE=1``;
    None for the ray backend, whose actors do not report it)."""
    if options.backend != "local":
        return None
    from sbgrasp.core.numerics import numerics_report

    return numerics_report()


def _dispatch_order(todo: list, protocol: Protocol, pool: "LocalPool | None") -> list:
    """The order trials are handed out in: for several workers, clutter scenes with more objects
    (longer) first, so that no worker is left running a long scene alone at the end; otherwise
    the protocol's order. Results do not depend on it (each trial is seeded on its own)."""
    if pool is None or pool.workers < 2 or protocol.kind != "clutter":
        return todo
    from sbgrasp.sim.scenes import clutter_object_count

    n = tuple(protocol.num_objects)
    return sorted(todo, key=lambda s: -clutter_object_count(s.seed, n))  # stable: protocol order within a size


def _startup_report(pool: "LocalPool", ready: dict) -> dict:
    """Where the run's start-up went, as the first ready worker saw it (seconds): its process start
    (interpreter and imports up to the worker's entry), its detector load and its environment
    (renderer context, assets), and the pool's start to that worker's "ready"."""
    t = dict(ready.get("timings_s") or {})
    t["pool_start_to_ready"] = float(ready.get("ready_at", pool.started_at)) - pool.started_at
    return {k: (None if v is None else round(float(v), 4)) for k, v in t.items()}


def _check_same_remote(out: Path, old: dict | None, new: dict | None) -> None:
    """A resumed remote run must talk to the same detector (name, version, privileged) as before."""
    if not old or not new:
        return
    keys = ("name", "version", "privileged")
    was = {k: (old.get("server") or {}).get(k) for k in keys}
    now = {k: (new.get("server") or {}).get(k) for k in keys}
    if was != now:
        raise ValueError(f"cannot resume {out}: the server at {new.get('spec')} now serves detector "
                         f"{now['name']!r} version {now['version']!r} (privileged={now['privileged']}), "
                         f"the run was made with {was['name']!r} version {was['version']!r} "
                         f"(privileged={was['privileged']})")


def _check_options(options: RunOptions) -> None:
    """Counts that must be positive: a non-positive limit or worker count is a mistake, not a default."""
    if options.limit is not None and (isinstance(options.limit, bool) or int(options.limit) != options.limit
                                      or options.limit < 1):
        raise ValueError(f"the trial limit must be a positive integer, got {options.limit!r}")
    if isinstance(options.workers, bool) or int(options.workers) != options.workers or options.workers < 1:
        raise ValueError(f"workers must be a positive integer, got {options.workers!r}")
    if options.backend not in ("local", "ray"):
        raise ValueError(f"backend must be 'local' or 'ray', got {options.backend!r}")
    if options.video not in ("none", "failures", "all"):
        raise ValueError(f"video must be 'none', 'failures' or 'all', got {options.video!r}")


def _check_out_dir(out: Path, resume: bool) -> None:
    """The results directory can be written: not a file, not under a file, not a finished or
    started run unless resuming. Creates nothing."""
    if out.exists() and not out.is_dir():
        raise FileExistsError(f"results directory {out} is a file; choose another --out")
    if out.is_dir():
        # config.json alone: a run that never finished an attempt; starting it again loses nothing
        used = [f for f in ("attempts.jsonl", "trials.jsonl") if (out / f).exists()]
        if used and not resume:
            raise FileExistsError(f"{out} already holds results ({', '.join(used)}); pass --resume to continue "
                                  "that run or choose another --out")
        if not os.access(out, os.W_OK | os.X_OK):
            raise PermissionError(f"results directory {out} is not writable")
        return
    parent = out.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if parent.exists() and not parent.is_dir():
        raise NotADirectoryError(f"cannot create results directory {out}: {parent} is a file")
    if parent.exists() and not os.access(parent, os.W_OK | os.X_OK):
        raise PermissionError(f"cannot create results directory {out}: {parent} is not writable")


def finished_counts(out: str | os.PathLike) -> dict:
    """Attempts, successes, objects placed and removed of the finished ("done") trials of a run
    directory: where a resumed run's progress bar starts."""
    from sbgrasp.trials.results import load_run
    from sbgrasp.trials.summary import trial_units

    units = trial_units(load_run(out, warn=False))
    return {"attempts": sum(u["attempts"] for u in units), "successes": sum(u["successes"] for u in units),
            "placed": sum(u["objects_placed"] for u in units), "removed": sum(u["objects_removed"] for u in units)}


class _Progress:
    """A tqdm bar over trials with the running SR (and SCR for clutter); a resumed run's bar
    counts the trials finished before (``finished``: :func:`finished_counts`)."""

    def __init__(self, total: int, done: int, kind: str, enabled: bool = True, finished: dict | None = None):
        self.kind = kind
        self.attempts = self.successes = self.placed = self.removed = 0
        if finished:
            self.attempts = int(finished.get("attempts", 0))
            self.successes = int(finished.get("successes", 0))
            self.placed = int(finished.get("placed", 0))
            self.removed = int(finished.get("removed", 0))
        self.bar = None
        self.enabled = bool(enabled)
        # a bar on a terminal, or wherever SBGRASP_PROGRESS=1 asks for one (tqdm is not imported
        # where none is shown: a tenth of a second of every short run)
        if enabled and (sys.stderr.isatty() or os.environ.get("SBGRASP_PROGRESS") == "1"):
            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=done, unit="trial", dynamic_ncols=True)
            if done and self.attempts:
                self._post()

    def attempt(self, row: dict) -> None:
        self.attempts += 1
        self.successes += bool(row.get("success"))
        self._post()

    def trial(self, row: dict) -> None:
        self.placed += row.get("objects_placed", 0)
        self.removed += row.get("objects_removed", 0)
        if self.bar is not None:
            self.bar.update(1)
        self._post()

    def error(self, spec, message: str) -> None:
        line = f"trial {spec.index} failed: {message.strip().splitlines()[-1] if message.strip() else message}"
        if self.bar is not None:
            self.bar.update(1)
            self.bar.write(line)
        elif self.enabled:   # no bar shown: the line as the bar would write it
            print(line, flush=True)

    def _post(self) -> None:
        if self.bar is None:
            return
        sr = self.successes / self.attempts if self.attempts else 0.0
        post = {"SR": f"{sr:.0%}", "att": self.attempts}
        if self.kind == "clutter" and self.placed:
            post["SCR"] = f"{self.removed / self.placed:.0%}"
        self.bar.set_postfix(post, refresh=False)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
