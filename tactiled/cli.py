"""The `tactiled` command line.

Each subcommand is a module in ``tactiled/commands/`` that defines ``register(subparsers)``;
``register`` adds its parser and sets ``func(args) -> int``. Modules are found by name, so a
new command is one new file. User-facing errors are TactiledError subclasses: they print one
line and exit with their documented code (README "Exit codes"), never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

import tactiled
import tactiled.commands
from tactiled.errors import Exit, TactiledError

# Commands that only talk to a running daemon: their modules import no OpenCV, numpy, numba
# or canopen, and ``main`` registers only them, so an operator's `tactiled estop` starts in
# the time of a bare Python client (tests/test_client_imports.py checks sys.modules).
CLIENT_MODULES = {
    **dict.fromkeys(
        ("status", "watch", "grasp", "release", "reset", "estop", "lift", "wait-ready"),
        "client_cmds",
    ),
    "record": "record_cmd",
}


class _Formatter(argparse.HelpFormatter):
    """argparse's help formatter without its `shutil` import (with zlib, bz2, lzma: ~5 ms of
    a client's start by `python -X importtime`; argparse builds a formatter per argument).
    The width is shutil.get_terminal_size's: $COLUMNS, else the terminal's, else 80."""

    def __init__(
        self, prog: str, indent_increment: int = 2, max_help_position: int = 24, width=None
    ):
        super().__init__(prog, indent_increment, max_help_position, width or _columns() - 2)


def _columns() -> int:
    try:
        columns = int(os.environ.get("COLUMNS", "0"))
    except ValueError:
        columns = 0
    if columns <= 0:
        try:
            columns = os.get_terminal_size(sys.__stdout__.fileno()).columns
        except (AttributeError, ValueError, OSError):
            columns = 0
    return columns or 80


class _Parser(argparse.ArgumentParser):
    # subparsers are built with the parent's class, so every command gets the formatter
    def __init__(self, *args, formatter_class=_Formatter, **kwargs):
        super().__init__(*args, formatter_class=formatter_class, **kwargs)


def _command_word(argv: list[str]) -> str | None:
    for a in argv:
        if not a.startswith("-"):
            return a
    return None


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The full parser, or (``command``: a client command) one with just that command."""
    parser = _Parser(
        prog="tactiled",
        description="Optical three-axis tactile sensing and stiffness-controlled grasping daemon.",
        epilog="Exit codes: 0 ok, 1 negative result, 2 usage, 65 bad data, 66 missing input, "
        "69 daemon unreachable, 70 internal error (a bug), 74 cannot write output, 75 timeout, "
        "77 not permitted, 78 config error, 79 ended in fault/emergency stop, "
        "130 interrupted.",
    )
    parser.add_argument("--version", action="version", version=f"tactiled {tactiled.__version__}")
    parser.add_argument(
        "-v", "--verbose", action="count", default=0, help="more log output (-vv: debug)"
    )
    parser.add_argument("-q", "--quiet", action="store_true", help="only warnings and errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    if command in CLIENT_MODULES:
        # a client: no twin (its cameras and drives import OpenCV, canopen), no module scan
        module = importlib.import_module(f"tactiled.commands.{CLIENT_MODULES[command]}")
        module.register(sub, only=command)
        return parser
    import pkgutil  # here: a client command needs no module scan

    importlib.import_module("tactiled.sim")  # plugs the twin's camera and drives in
    for name in sorted(m.name for m in pkgutil.iter_modules(tactiled.commands.__path__)):
        if name.startswith("_"):
            continue
        module = importlib.import_module(f"tactiled.commands.{name}")
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    command = _command_word(argv)
    client = command in CLIENT_MODULES
    parser = build_parser(command)
    args = parser.parse_args(argv)
    if not client or args.verbose or args.quiet:
        # a client command logs nothing unless asked to: it need not import logging
        from tactiled.logsetup import setup_logging

        setup_logging(verbose=args.verbose, quiet=args.quiet)
    if not getattr(args, "func", None):
        parser.print_help(sys.stderr)
        return Exit.USAGE
    try:
        return int(args.func(args) or 0)
    except TactiledError as e:
        print(f"tactiled: {e}", file=sys.stderr)
        return int(e.exit_code)
    except KeyboardInterrupt:
        print("tactiled: interrupted", file=sys.stderr)
        return Exit.INTERRUPTED
    except BrokenPipeError:
        return Exit.OK
    except Exception as e:  # a bug: one line for the user, the traceback at debug level
        import logging

        logging.getLogger("tactiled").debug("internal error", exc_info=True)
        print(
            f"tactiled: internal error: {type(e).__name__}: {e} (run with -vv for details)",
            file=sys.stderr,
        )
        return Exit.SOFTWARE


if __name__ == "__main__":
    sys.exit(main())
