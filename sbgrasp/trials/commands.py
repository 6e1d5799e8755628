"""``sbgrasp trials``, ``sbgrasp compare``, ``sbgrasp report`` and ``sbgrasp serve-detector``: run
protocols, read results, and serve a detector over a socket for ``--detector remote:HOST:PORT``."""

from __future__ import annotations

import json
import sys


DETECTOR_HELP = (
    "the detector: a built-in name (antipodal, oracle, physics-oracle), a learned detector with "
    "the shipped weights (baseline, full, full+fs, full+obs), NAME@WEIGHTS (a learned detector with "
    "other weights, e.g. full@runs/train/full/final.pt), module:callable (your class, detector "
    "object or function), npy:DIR (precomputed DIR/trial{T:04d}_attempt{A:02d}.npy grasps), or "
    "remote:HOST:PORT (a detector served over a socket by `sbgrasp serve-detector` or "
    "sbgrasp.detectors.remote_server.serve(), e.g. remote:127.0.0.1:5757; in its own environment or "
    "on another machine)")


def register(sub) -> None:
    from sbgrasp.cli_support import non_negative_int, positive_float, positive_int

    p = sub.add_parser("trials", help="run the isolated or clutter grasp-trial protocol with a detector",
                       description="Run a trial protocol with a detector into a results directory "
                                   "(config.json, attempts.jsonl, trials.jsonl, summary.json, report.md/html). "
                                   "Exit status 0; 1 when every trial errored; 2 for a bad argument or file.",
                       epilog=_protocols_epilog())
    p.add_argument("kind", choices=["isolated", "clutter"], help="the protocol kind")
    p.add_argument("--detector", required=True, help=DETECTOR_HELP)
    p.add_argument("--out", required=True,
                   help="results directory (new, or a killed run's with --resume)")
    p.add_argument("--protocol", help="protocol JSON (default benchmarks/protocols/<kind>.json)")
    p.add_argument("--trials", type=positive_int, metavar="N", help="run only the first N trials (N >= 1)")
    p.add_argument("--scenes", type=positive_int, metavar="N", help="clutter: number of scenes (N >= 1)")
    p.add_argument("--seed", type=non_negative_int, help="override the protocol seed")
    p.add_argument("--objects", nargs="+", metavar="NAME", help="override the protocol's object list")
    p.add_argument("--noise", choices=["d435", "kinect", "dexnet", "none"], help="override the depth noise model")
    p.add_argument("--realism", choices=["ideal", "realistic", "harsh"],
                   help="override the protocol's realism profile: ideal (every realism factor off, the default "
                        "cell), realistic (cited typical values of a real cell: calibration and execution error, "
                        "stereo depth of thin parts, object and pad friction, mass, pad compliance) or harsh "
                        "(the high end of each range); docs/guide/realism.md")
    p.add_argument("--workers", type=positive_int, default=1, metavar="N",
                   help="parallel worker processes (default 1); with --backend ray, trials in flight at once "
                        "(each takes one of the cluster's CPUs)")
    p.add_argument("--backend", choices=["local", "ray"], default="local",
                   help="where trials run: local worker processes (default) or a Ray cluster")
    p.add_argument("--address", metavar="HOST:PORT",
                   help="the Ray cluster's head (its GCS port, from `ray start --head --port`), with --backend ray "
                        "(default: start a local Ray on 127.0.0.1 with --workers CPUs); docs/guide/cluster.md")
    p.add_argument("--video", choices=["none", "failures", "all"], default="none",
                   help="record MP4 videos of no trial (default), the failed ones, or all")
    p.add_argument("--resume", action="store_true",
                   help="continue the run in --out (same protocol and detector); a larger --trials extends it")
    p.add_argument("--detector-arg", action="append", default=[], metavar="KEY=JSON",
                   help="keyword argument for the detector (repeatable), value parsed as JSON "
                        "(else taken as a string), e.g. seed=3 or collision_detection=false")
    p.add_argument("--no-report", action="store_true", help="skip report.md / report.html")
    p.add_argument("--attribute-failures", action="store_true",
                   help="after each failed attempt, search the same scene state with the physics oracle and "
                        "record whether the cell had a succeeding grasp (slow: up to 10 rehearsals per failure)")
    p.add_argument("--on-detector-error", choices=["continue", "stop"], default="continue",
                   help="when a trial's detector raises (after the trial's one retry; for a remote detector: "
                        "timed out, dropped the connection or went away), record the trial as an error and go "
                        "on (continue, the default) or start no further trial and exit 1 (stop); --resume runs "
                        "the errored and the unstarted trials")
    p.add_argument("--keep-errors", action="store_true",
                   help="with --resume: keep the trials that ended in an error as they are (by default a resume "
                        "runs them again, and the new row replaces the error row)")
    p.add_argument("--detector-timeout", type=positive_float, metavar="S",
                   help="remote:HOST:PORT only: seconds a remote detector may take per attempt (send, detect, "
                        "reply; default 60); past it the attempt is a detector error")
    p.add_argument("--send-privileged", action="store_true",
                   help="remote:HOST:PORT only: send ground truth (object poses, meshes) to a server whose "
                        "detector declares itself privileged; without it such a server is refused")
    p.add_argument("--save-observations", metavar="DIR",
                   help="write each attempt's observation to DIR/trial{T:04d}_attempt{A:02d}.npz (the remote "
                        "wire format, no ground truth; read with sbgrasp.detectors.remote.load_observation), to "
                        "develop a detector offline on real trial inputs")
    p.set_defaults(func=run_trials_cmd)

    s = sub.add_parser("serve-detector", help="serve a detector over a socket, for --detector remote:HOST:PORT",
                       description="Serve a detector the registry knows over a socket (wire format v1, "
                                   "docs/guide/remote_detectors.md) until Ctrl-C. Prints the address it "
                                   "listens on; run trials with --detector remote:HOST:PORT. Binds to 127.0.0.1 "
                                   "unless --allow-remote; clients authenticate with a shared secret when one is "
                                   "given (--auth-token-file or $SBGRASP_DETECTOR_TOKEN); no encryption (prefer an "
                                   "SSH tunnel). Each client's cost is bounded (the limits below, stated in the "
                                   "handshake). Exit status 0 when stopped; 1 when the server cannot go on; 2 for "
                                   "a bad argument or an address in use.")
    s.add_argument("spec", help="registered name (antipodal, baseline, ...), NAME@WEIGHTS or module:callable")
    s.add_argument("--port", type=non_negative_int, default=5757,
                   help="TCP port (default 5757; 0 = a free port, printed when the server starts)")
    s.add_argument("--host", default="127.0.0.1",
                   help="address to listen on (default 127.0.0.1; another one needs --allow-remote)")
    s.add_argument("--allow-remote", action="store_true",
                   help="allow listening on an address other machines can reach (no encryption: trusted networks "
                        "or a tunnel; give a shared secret with --auth-token-file)")
    s.add_argument("--auth-token-file", metavar="FILE",
                   help="a file holding a shared secret (>= 16 characters) that every client must prove it knows "
                        "(HMAC-SHA256 challenge); default: $SBGRASP_DETECTOR_TOKEN if set, else no authentication")
    s.add_argument("--detector-arg", action="append", default=[], metavar="KEY=JSON",
                   help="keyword argument for the detector (repeatable), value parsed as JSON (else a string), "
                        "e.g. seed=3 or all_seeds=true")
    s.add_argument("--max-message-mb", type=positive_float, metavar="MB",
                   help="the largest message received or sent, in MiB (default 64)")
    s.add_argument("--concurrent", action="store_true",
                   help="let detect calls of several clients overlap on one detector instance (it must be "
                        "thread-safe; 4 at once unless --workers)")
    s.add_argument("--workers", type=positive_int, metavar="N",
                   help="detect calls at once (default 1); without --concurrent each worker loads its own "
                        "detector instance (N times the memory)")
    s.add_argument("--ground-truth-dir", action="append", default=None, metavar="DIR",
                   help="privileged detectors: a folder whose files requests may name as meshes (repeatable; "
                        "default: the shipped and the user object libraries); no other file is opened")
    lim = s.add_argument_group("limits per client (stated in the handshake; requests above them are refused)")
    lim.add_argument("--max-connections", type=positive_int, metavar="N",
                     help="connections open at once (default 64); beyond it the longest-idle one is closed, or "
                          "the new one refused as busy")
    lim.add_argument("--handshake-timeout", type=positive_float, metavar="S",
                     help="seconds from connecting to the end of the handshake (default 10)")
    lim.add_argument("--idle-timeout", type=positive_float, metavar="S",
                     help="seconds a connection may wait between messages (default 300)")
    lim.add_argument("--read-timeout", type=positive_float, metavar="S",
                     help="seconds from a message's first byte to its last (default 60)")
    lim.add_argument("--max-detect-s", type=positive_float, metavar="S",
                     help="a request's deadline in seconds; past it the server stops working on it (default 60)")
    lim.add_argument("--max-queue", type=positive_int, metavar="N",
                     help="requests waiting for the detector (default 64); beyond it a request is refused as busy")
    lim.add_argument("--max-image-pixels", type=positive_int, metavar="N",
                     help="largest depth image, width x height (default 2304000 = 1920 x 1200)")
    lim.add_argument("--max-workspace-m", type=positive_float, metavar="M",
                     help="largest workspace box, metres per axis (default 2)")
    s.add_argument("--version-label", metavar="TEXT",
                   help="the detector version the handshake reports and runs record (default: sbgrasp's version)")
    s.set_defaults(func=run_serve_detector_cmd)

    c = sub.add_parser("compare", help="paired comparison of two runs of the same protocol")
    c.add_argument("a", metavar="RUN_A", help="results directory of the first run")
    c.add_argument("b", metavar="RUN_B", help="results directory of the second run")
    c.add_argument("--json", action="store_true", help="print the comparison as JSON")
    c.add_argument("--report", help="also write a Markdown comparison report here")
    c.set_defaults(func=run_compare_cmd)

    r = sub.add_parser("report", help="(re)write summary.json and the report of a results directory")
    r.add_argument("run_dir", metavar="RUN_DIR", help="results directory of `sbgrasp trials`")
    r.set_defaults(func=run_report_cmd)


def _protocols_epilog() -> str:
    """The shipped protocols by split, for ``sbgrasp trials --help`` (reads the small JSON files)."""
    try:
        from sbgrasp.trials.protocol import builtin_protocol_dir

        split: dict = {"dev": [], "test": []}
        for path in sorted(builtin_protocol_dir().glob("*.json")):
            with open(path, encoding="utf-8") as f:
                split.setdefault(json.load(f).get("split", "dev"), []).append(path.stem)
    except (OSError, ValueError):
        return ""
    return (f"Shipped protocols (--protocol benchmarks/protocols/NAME.json). dev, where settings, thresholds and "
            f"weights are chosen (each file's 'chosen' lists what): {', '.join(split['dev'])}. test, sealed: run "
            f"on a frozen commit, once per shipped change of the cell, detector settings or weights; nothing is "
            f"chosen on them: {', '.join(split['test'])}.")


def _detector_kwargs(items: list[str]) -> dict:
    from sbgrasp.cli_support import UserError

    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise UserError(f"--detector-arg needs KEY=VALUE, got {item!r}")
        if not key.isidentifier():
            raise UserError(f"--detector-arg {item!r}: {key!r} is not a keyword name")
        if key in out:
            raise UserError(f"--detector-arg {key} is given twice")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


def _run_dir(path: str, what: str = "run directory") -> str:
    """A results directory argument: exists and is a directory (the loaders say what else is wrong)."""
    from pathlib import Path

    from sbgrasp.cli_support import UserError

    p = Path(path)
    if p.exists() and not p.is_dir():
        raise UserError(f"{path} is a file, not a {what}")
    if not p.exists():
        raise UserError(f"{path}: no such {what}")
    return path


def _last_line(text) -> str:
    lines = [line.strip() for line in str(text or "").strip().splitlines() if line.strip()]
    return lines[-1] if lines else "no message"


def _pct(x) -> str:
    return "n/a" if x is None else f"{x:.1%}"


def run_trials_cmd(args) -> int:
    from sbgrasp.cli_support import RunFailedError, UserError, check_output_dir
    from sbgrasp.trials.protocol import resolve_protocol
    from sbgrasp.trials.runner import RunOptions, RunStopped, run_trials

    if args.kind == "isolated" and args.scenes is not None:
        raise UserError("--scenes applies to clutter runs; an isolated run takes --trials N")
    if args.address and args.backend != "ray":
        raise UserError("--address is the Ray cluster's address; it needs --backend ray")
    kwargs = _detector_kwargs(args.detector_arg)
    remote = args.detector.startswith("remote:")
    for option, given in (("--detector-timeout", args.detector_timeout is not None),
                          ("--send-privileged", args.send_privileged)):
        if given and not remote:
            raise UserError(f"{option} applies to a remote detector (--detector remote:HOST:PORT), "
                            f"not to {args.detector!r}")
    for option, key, value in (("--detector-timeout", "timeout_s", args.detector_timeout),
                               ("--send-privileged", "send_privileged", True if args.send_privileged else None)):
        if value is None:
            continue
        if key in kwargs:
            raise UserError(f"{option} and --detector-arg {key}=... both set {key}; give one")
        kwargs[key] = value
    if args.keep_errors and not args.resume:
        raise UserError("--keep-errors applies to --resume")
    if args.save_observations:
        check_output_dir(args.save_observations, "--save-observations")
    proto = resolve_protocol(args.kind, args.protocol)
    over = {"seed": args.seed, "noise": args.noise, "objects": tuple(args.objects) if args.objects else None,
            "realism": args.realism}
    if args.kind == "clutter" and args.scenes is not None:
        over["scenes"] = args.scenes
    proto = proto.with_overrides(**over)
    opts = RunOptions(out_dir=args.out, limit=args.trials, workers=args.workers, backend=args.backend,
                      ray_address=args.address, video=args.video, resume=args.resume,
                      detector_kwargs=kwargs, report=not args.no_report,
                      attribute_failures=args.attribute_failures,
                      stop_on_detector_error=args.on_detector_error == "stop", retry_errors=not args.keep_errors,
                      save_observations=args.save_observations)
    try:
        summary = run_trials(proto, args.detector, opts)
    except RunStopped as exc:
        raise RunFailedError(f"the run stopped after a detector error in trial {exc.trial} ({exc.reason}); "
                             f"{exc.unstarted} trial(s) not started; results so far in {args.out}; once the "
                             "detector works again (its server restarted), rerun the command with --resume "
                             "to finish the run") from exc
    errored = int(summary.get("trials_errored") or 0)
    if not summary.get("trials") and errored:
        first = (summary.get("errors") or [{}])[0]
        raise RunFailedError(f"every trial errored ({errored} of {errored}); trial {first.get('trial')}: "
                             f"{_last_line(first.get('error'))} (all errors: {args.out}/trials.jsonl)")
    lo, hi = (summary.get("sr_ci95") or [None, None])[:2]
    line = (f"{summary.get('protocol')} / {summary.get('detector')}: SR {_pct(summary.get('sr'))} "
            f"({summary.get('successes', 0)}/{summary.get('attempts', 0)}"
            + (f", 95% CI {_pct(lo)}-{_pct(hi)}" if lo is not None and hi is not None else "") + ")")
    if summary.get("scr") is not None:
        line += f", SCR {_pct(summary['scr'])} ({summary['objects_removed']}/{summary['objects_placed']})"
    if errored:
        line += f", {errored} trial(s) errored (--resume runs them again)"
    print(line)
    print(f"results in {args.out} (summary.json, attempts.jsonl"
          + (", report.md, report.html)" if not args.no_report else ")"))
    return 0


_SERVE_LIMIT_FLAGS = (("max_connections", "max_connections"), ("handshake_timeout", "handshake_timeout_s"),
                      ("idle_timeout", "idle_timeout_s"), ("read_timeout", "read_timeout_s"),
                      ("max_detect_s", "max_detect_s"), ("max_queue", "max_queue"),
                      ("max_image_pixels", "max_image_pixels"), ("max_workspace_m", "max_workspace_extent_m"))


def run_serve_detector_cmd(args) -> int:
    from pathlib import Path

    from sbgrasp.cli_support import RunFailedError, UserError
    from sbgrasp.detectors.remote_server import ServerLimits, load_auth_token
    from sbgrasp.detectors.serving import serve_spec

    if args.spec.startswith("remote:"):
        raise UserError(f"{args.spec!r} is already a remote detector; serve the detector itself where it runs")
    if not 0 <= args.port <= 65535:
        raise UserError(f"--port must be in 0..65535, got {args.port}")
    kwargs = _detector_kwargs(args.detector_arg)
    given = {field: getattr(args, flag) for flag, field in _SERVE_LIMIT_FLAGS if getattr(args, flag) is not None}
    if args.max_message_mb is not None:
        given["max_message_bytes"] = int(args.max_message_mb * 2 ** 20)
    try:
        limits = ServerLimits(**given)
        token = load_auth_token(args.auth_token_file)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    dirs = None
    if args.ground_truth_dir:
        dirs = [Path(d) for d in args.ground_truth_dir]
        for d in dirs:
            if not d.is_dir():
                raise UserError(f"--ground-truth-dir {d}: no such directory")
    if args.workers and args.workers > 1 and not args.concurrent:
        print(f"sbgrasp serve-detector: loading {args.workers} instances of {args.spec!r} (one per worker)",
              file=sys.stderr, flush=True)
    server = serve_spec(args.spec, port=args.port, host=args.host, allow_remote=args.allow_remote,
                        detector_kwargs=kwargs, concurrent=args.concurrent, version=args.version_label,
                        background=True, limits=limits, workers=args.workers, auth_token=token,
                        ground_truth_dirs=dirs)
    # stdout: the one line a script waits for (the port, when --port 0 picked one)
    print(f"listening on {server.address}: run with --detector remote:{server.address}", flush=True)
    try:
        while not server.wait(0.5):
            pass
    except KeyboardInterrupt:
        print("sbgrasp serve-detector: stopped", file=sys.stderr, flush=True)
    finally:
        server.close()
    if server.failure is not None:  # not a clean stop: a supervisor must see it and restart the server
        raise RunFailedError(f"the detector server on {server.address} cannot go on: "
                             f"{type(server.failure).__name__}: {server.failure}")
    return 0


def run_compare_cmd(args) -> int:
    from sbgrasp.cli_support import EXIT_USER_ERROR
    from sbgrasp.trials.compare import run_compare
    from sbgrasp.trials.results import load_config

    for path in (args.a, args.b):
        load_config(_run_dir(path))  # a missing or foreign directory: one line, exit 2
    rc = run_compare(args)
    # run_compare returns 1 when a run cannot be read (it printed why): a user error here
    return EXIT_USER_ERROR if rc == 1 else rc


def run_report_cmd(args) -> int:
    from sbgrasp.trials.report import write_report
    from sbgrasp.trials.results import load_config
    from sbgrasp.trials.summary import write_summary

    load_config(_run_dir(args.run_dir))
    write_summary(args.run_dir)
    md, html = write_report(args.run_dir)
    print(f"wrote {md} and {html}")
    return 0
