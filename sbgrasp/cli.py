"""The ``sbgrasp`` command line: a thin dispatcher over the modules that do the work.

Each command group lives next to its code (``sbgrasp.assets.commands`` and so on)
and exposes ``register(subparsers)``; importing this module stays cheap.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# modules with register(subparsers); a module that is not (yet) part of the package is skipped
COMMAND_MODULES = (
    "sbgrasp.assets.commands",
    "sbgrasp.trials.commands",
    "sbgrasp.data.commands",
    "sbgrasp.evaluation.commands",
    "sbgrasp.training.commands",
    "sbgrasp.bench.commands",
)


def build_parser() -> argparse.ArgumentParser:
    from sbgrasp import __version__

    parser = argparse.ArgumentParser(
        prog="sbgrasp",
        description="Scale-balanced grasp detection and a simulated Diana-7 grasp-trial harness.",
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


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except (ValueError, FileNotFoundError, KeyError, RuntimeError) as exc:
        # user-facing errors (bad grasp, missing asset, unknown object, corrupt file): one clear line
        msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"sbgrasp: error: {msg}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
