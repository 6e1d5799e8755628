"""The ``sbgrasp`` command line: a thin dispatcher over the modules that do the work.

Each command group lives next to its code (``sbgrasp.assets.commands`` and so on)
and exposes ``register(subparsers)``; importing this module stays cheap.

Exit status: 0 on success; 2 for a user error (a bad argument, a missing or malformed file,
an unknown detector / object / keyword, a results directory already in use): one line on
stderr, ``sbgrasp: error: ...``, and no traceback; 1 for a run that failed (every trial
errored, a benchmark regression, a build in which objects failed), also with a one-line
message; 130 when interrupted. User errors are :class:`UserError` and the ``ValueError`` /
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

EXIT_OK = 0
EXIT_RUN_FAILED = 1
EXIT_USER_ERROR = 2
EXIT_INTERRUPTED = 130

# modules with register(subparsers); a module that is not (yet) part of the package is skipped
COMMAND_MODULES = (
    "sbgrasp.assets.commands",
    "sbgrasp.trials.commands",
    "sbgrasp.data.commands",
    "sbgrasp.evaluation.commands",
    "sbgrasp.training.commands",
    "sbgrasp.bench.commands",
)


class UserError(Exception):
    """A mistake in what the user asked for: reported as one line, exit status 2."""

    exit_code = EXIT_USER_ERROR


class UsageError(UserError):
    """A command-line argument argparse refused (unknown option, bad value, missing argument)."""

    def __init__(self, message: str, prog: str = "sbgrasp"):
        self.prog = prog
        sub = prog.split(None, 1)[1] if " " in prog else ""
        text = f"{sub}: {message}" if sub else message
        super().__init__(f"{text} (see '{prog} --help')")


class RunFailedError(UserError):
    """The command ran but produced nothing usable (e.g. every trial errored): exit status 1."""

    exit_code = EXIT_RUN_FAILED


# ----------------------------------------------------------------------------- argument types


def _int(text: str) -> int:
    try:
        return int(str(text).strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    value = _int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}")
    return value


def non_negative_int(text: str) -> int:
    """argparse type: an integer >= 0."""
    value = _int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be a non-negative integer, got {text!r}")
    return value


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    import math

    try:
        value = float(str(text).strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return value


def _blocking_file(path) -> str | None:
    """The first existing ancestor of ``path`` that is a file (so ``path`` cannot be made), if any."""
    from pathlib import Path

    parent = Path(path).parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    return str(parent) if parent.exists() and not parent.is_dir() else None


def check_output_dir(path, option: str = "--out") -> None:
    """An output folder argument: a folder or a path that can become one (raises :class:`UserError`)."""
    from pathlib import Path

    p = Path(path)
    if p.exists() and not p.is_dir():
        raise UserError(f"{option} {path} is a file, not a folder; choose another {option}")
    blocker = None if p.exists() else _blocking_file(p)
    if blocker:
        raise UserError(f"{option} {path} cannot be created: {blocker} is a file")


def check_output_file(path, option: str = "--out") -> None:
    """An output file argument: not a folder, and its folder exists or can be made."""
    from pathlib import Path

    p = Path(path)
    if p.is_dir():
        raise UserError(f"{option} {path} is a folder; give a file name")
    blocker = None if p.parent.is_dir() else _blocking_file(p)
    if blocker:
        raise UserError(f"{option} {path} cannot be written: {blocker} is a file")


def check_input_dir(path, option: str, what: str = "folder") -> None:
    """An input folder argument that must exist."""
    from pathlib import Path

    p = Path(path)
    if not p.exists():
        raise UserError(f"{option} {path}: no such {what}")
    if not p.is_dir():
        raise UserError(f"{option} {path} is a file, not a {what}")


def non_negative_float(text: str) -> float:
    """argparse type: a finite number >= 0."""
    import math

    try:
        value = float(str(text).strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"must be a non-negative number, got {text!r}")
    return value


def needs_subcommand(parser: argparse.ArgumentParser):
    """The ``func`` of a command group run without its sub-command: prints the group's help on
    stdout, then one error line (exit status 2)."""
    def run(args) -> int:
        parser.print_help()
        raise UsageError("give a command" if " " not in parser.prog else "give a sub-command", parser.prog)

    return run


class ArgumentParser(argparse.ArgumentParser):
    """argparse with one-line errors: :meth:`error` raises :class:`UsageError` (main prints it).

    Sub-parsers are made with the parent's class, so every ``sbgrasp`` sub-command has it."""

    def error(self, message: str):  # noqa: D401 - argparse's API
        raise UsageError(message, self.prog)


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


if __name__ == "__main__":
    # ``python -m sbgrasp.cli``: run the importable module's main, so that the exception classes the
    # command modules raise (imported from ``sbgrasp.cli``) are the ones main catches
    from sbgrasp.cli import main as _main

    sys.exit(_main())
