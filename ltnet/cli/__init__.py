"""The ``ltnet`` command line: ``ltnet predict ...``, ``ltnet info``, ``ltnet train ...``.

One module per command (``ltnet.cli.<command>``, ``-`` written ``_``): :mod:`.predict`,
:mod:`.info`, :mod:`.export`, :mod:`.train`, :mod:`.evaluate`, :mod:`.distill`,
:mod:`.teacher_labels`, :mod:`.cross_validate`, :mod:`.adapt`; the options that several commands
take, and the one help convention, in :mod:`.options`; what the training commands share in
:mod:`.training`. The commands only parse arguments and call library functions.

Adding a command:

1. write ``ltnet/cli/<name>.py`` with ``add_<name>_parser(subparsers)``: it calls
   :func:`ltnet.cli.options.new_parser` (the help convention), adds the arguments (the shared
   ones from :mod:`.options`) and ``set_defaults(handler=<function(args) -> int>)``;
2. append it to :data:`SUBCOMMANDS` (through :func:`_command`, so that ``import ltnet.cli``
   does not import it).

``import ltnet.cli`` imports no torch, numpy or OpenCV, and not the training package (only
``predict``, ``info`` and ``export`` are imported with it): handlers import what they need inside
the function and return an exit code (:mod:`ltnet.exit_codes`). For a user error (missing
file, bad value) they raise ``OSError`` or ``ValueError`` with a message naming the culprit:
:func:`main` prints it as one line, ``ltnet <command>: error: <message>``, and exits with 2,
without a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Callable, Sequence

from ..exit_codes import EXIT_INTERRUPTED, EXIT_USAGE
from .export import add_export_parser
from .info import add_info_parser
from .predict import add_predict_parser

__all__ = [
    "SUBCOMMANDS",
    "build_parser",
    "main",
    "add_predict_parser",
    "add_info_parser",
    "add_export_parser",
]


def _command(module: str, name: str) -> Callable[[argparse._SubParsersAction], argparse.ArgumentParser]:
    """``ltnet.cli.<module>.<name>``, imported when the parser is built rather than with this
    package (``import ltnet.cli`` must not import the training code)."""

    def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
        return getattr(importlib.import_module(f"{__name__}.{module}"), name)(subparsers)

    add_parser.__name__ = add_parser.__qualname__ = name
    return add_parser


# One function per command; append yours (see the module docstring).
SUBCOMMANDS: list[Callable[[argparse._SubParsersAction], argparse.ArgumentParser]] = [
    add_predict_parser,
    add_info_parser,
    add_export_parser,
    _command("train", "add_train_parser"),
    _command("evaluate", "add_evaluate_parser"),
    _command("distill", "add_distill_parser"),
    _command("teacher_labels", "add_teacher_labels_parser"),
    _command("cross_validate", "add_cross_validate_parser"),
    _command("adapt", "add_adapt_parser"),
]


def build_parser() -> argparse.ArgumentParser:
    """The ``ltnet`` parser with every command of :data:`SUBCOMMANDS`."""
    from .. import __version__

    parser = argparse.ArgumentParser(prog="ltnet", description="LTNet stereo matching on CPUs.")
    parser.add_argument("--version", action="version", version=f"ltnet {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for add_parser in SUBCOMMANDS:
        add_parser(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``ltnet`` command line.

    Args:
        argv: the arguments without the program name. Default: ``sys.argv[1:]``.

    Returns:
        the exit code (:mod:`ltnet.exit_codes`): 0; 1 when some items of a run failed (each
        named on stderr); 2 for a user error (printed as one line on stderr; usage errors exit
        through argparse's ``SystemExit(2)``); 130 on Ctrl-C, with a line on stderr.
    """
    args = build_parser().parse_args(argv)
    try:
        return args.handler(args)
    except (OSError, ValueError, ImportError, MemoryError) as error:
        # User errors: a missing or unreadable file, a bad value, a request past the memory limit
        # (ltnet.ops.OpMemoryLimitError, raised before the allocation). Bugs keep their traceback.
        print(f"ltnet {args.command}: error: {error}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        # Commands that can say what was done and how to go on catch it themselves (predict).
        print(f"ltnet {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
