"""The ``sbgrasp`` command line: a thin dispatcher over the modules that do the work.

Each command group lives next to its code (``sbgrasp.assets.commands`` and so on)
and exposes ``register(subparsers)``; importing this module stays cheap.

Exit status: 0 on success; 2 for a user error (a bad argument, a missing or malformed file,
an unknown detector / object / keyword, a results directory already in use): one line on
stderr, ``sbgrasp: error: ...``, and no traceback; 1 for a run that failed (every trial
errored, a benchmark regression, a build in which objects failed), also with a one-line
message; 130 when interrupted. User errors are :class:`UserError` (from
:mod:`sbgrasp.cli_support`, with the exit codes and argument types the command modules share) and the ``ValueError`` /
``KeyError`` / ``OSError`` families the library raises for bad input (``ProtocolError``,
``DetectorSpecError``, ``CheckpointError``, ``FileNotFoundError``, ...; also
``RemoteDetectorError``, a ``ConnectionError``: a ``remote:HOST:PORT`` detector that cannot be
reached or refuses the handshake when the command starts); a ``RuntimeError`` is a failed run
(during ``sbgrasp trials`` a remote detector that fails is a recorded trial error instead). Any other exception is a bug and keeps its traceback; so do all of them
with ``SBGRASP_TRACEBACK=1`` in the environment.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from sbgrasp.cli_support import (  # noqa: F401  (re-exported: the toolkit of the command modules)
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_RUN_FAILED,
    EXIT_USER_ERROR,
    ArgumentParser,
    RunFailedError,
    UsageError,
    UserError,
    check_input_dir,
    check_output_dir,
    check_output_file,
    needs_subcommand,
    non_negative_float,
    non_negative_int,
    positive_float,
    positive_int,
)

# modules with register(subparsers); a module that is not (yet) part of the package is skipped
COMMAND_MODULES = (
    "sbgrasp.assets.commands",
    "sbgrasp.trials.commands",
    "sbgrasp.trials.sweep_commands",
    "sbgrasp.data.commands",
    "sbgrasp.evaluation.commands",
    "sbgrasp.training.commands",
    "sbgrasp.bench.commands",
    "sbgrasp.experiments.commands",
)


def build_parser() -> argparse.ArgumentParser:
    from sbgrasp import __version__

    parser = ArgumentParser(
        prog="sbgrasp",
        description="Scale-balanced grasp detection and a simulated Diana-7 grasp-trial harness.",
        epilog="Exit status: 0 success, 1 failed run (e.g. every trial errored), 2 user error "
               "(one line on stderr: 'sbgrasp: error: ...').",
    )
    parser.add_argument("--version", action="version", version=f"sbgrasp {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name and name.startswith(exc.name):
                continue
            raise
        module.register(sub)
    return parser


def _command_prog(args) -> str:
    """``sbgrasp trials``, ``sbgrasp bench run``, ...: the (sub-)command ``args`` were parsed for."""
    parts = ["sbgrasp"]
    command = getattr(args, "command", None)
    if command:
        parts.append(command)
        sub = getattr(args, f"{command.replace('-', '_')}_command", None)
        if sub:
            parts.append(sub)
    return " ".join(parts)


def _message(exc: BaseException) -> str:
    """The exception as one line (a KeyError's message without its quotes)."""
    msg = exc.args[0] if isinstance(exc, KeyError) and len(exc.args) == 1 else exc
    if isinstance(exc, OSError) and not isinstance(msg, str) and exc.strerror and exc.filename:
        msg = f"{exc.strerror}: {exc.filename}"
    if getattr(exc, "remote_traceback", None) is not None:  # a served detector's error: not its traceback
        msg = str(msg).split("\n--- server traceback ---", 1)[0]
    text = " ".join(str(msg).split())
    return text or type(exc).__name__


def _report(exc: BaseException) -> None:
    print(f"sbgrasp: error: {_message(exc)}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit status (see the module docstring)."""
    debug = os.environ.get("SBGRASP_TRACEBACK", "") not in ("", "0")
    try:
        parser = build_parser()
        args, extra = parser.parse_known_args(argv)
        if extra:  # named with the sub-command they were given to, for its --help
            raise UsageError(f"unrecognized arguments: {' '.join(extra)}", _command_prog(args))
        if not getattr(args, "func", None):
            needs_subcommand(parser)(args)
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("sbgrasp: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except UserError as exc:
        if debug:
            raise
        _report(exc)
        return exc.exit_code
    except (ValueError, KeyError, OSError) as exc:
        # bad input the library refused (ProtocolError, DetectorSpecError, CheckpointError, unknown
        # object, missing / unreadable / existing file, ...): one clear line
        if debug or _looks_like_a_bug(exc):
            raise
        _report(exc)
        return EXIT_USER_ERROR
    except RuntimeError as exc:
        # the work itself failed (a worker that could not start, objects that failed to build, ...)
        if debug or _looks_like_a_bug(exc):
            raise
        _report(exc)
        return EXIT_RUN_FAILED


def _looks_like_a_bug(exc: BaseException) -> bool:
    """Exceptions of the caught families that are programming errors, not messages for a user:
    they keep their traceback. A plain ``KeyError('name')`` is a failed dict lookup (the
    library's own KeyErrors for unknown names are sentences); recursion and unimplemented
    features are never the user's doing."""
    if isinstance(exc, (RecursionError, NotImplementedError)):
        return True
    if type(exc) is KeyError:
        key = exc.args[0] if exc.args else ""
        return not (isinstance(key, str) and " " in key.strip())
    return False


def run() -> None:
    """The ``sbgrasp`` program (the console script and ``python -m sbgrasp.cli``): :func:`main`, then
    the exit without the interpreter's teardown. Every result is on disk when ``main`` returns
    (written atomically, streams flushed here, the ``atexit`` handlers run: Ray's shutdown,
    multiprocessing's joins, logging); what is skipped is the freeing of about a thousand modules
    and a last garbage collection, 0.1-0.3 s of every short run (``benchmarks/bench_trials.py``).
    An exception out of ``main`` (a bug) exits as Python does, with its traceback."""
    import atexit

    code = main()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe: nothing left to say
            pass
    atexit._run_exitfuncs()
    os._exit(code)


if __name__ == "__main__":
    # ``python -m sbgrasp.cli``: the exception classes main catches are sbgrasp.cli_support's, the
    # ones the command modules raise
    run()
