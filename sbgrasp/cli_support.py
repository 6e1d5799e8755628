"""The command line's shared toolkit, below the command front ends (``*/commands.py``) and
:mod:`sbgrasp.cli`, which re-exports it: exit codes, the error classes :func:`sbgrasp.cli.main`
turns into one line and an exit status, argparse types, checks of file and folder arguments,
and the one-line-error :class:`ArgumentParser`. Standard library only; nothing of sbgrasp.
"""

from __future__ import annotations

import argparse

EXIT_OK = 0
EXIT_RUN_FAILED = 1
EXIT_USER_ERROR = 2
EXIT_INTERRUPTED = 130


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
