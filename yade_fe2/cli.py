"""The ``yade-fe2`` command line (also ``python3 -m yade_fe2``).

Every subcommand lives in a module of :mod:`yade_fe2.commands` that defines ``add_parser(sub)``
(registering its arguments and ``set_defaults(run=...)``) and a ``run(args)`` that writes its files
and returns a dict of summary figures. With ``--json`` that dict is printed as one JSON object on
the last line of standard output. Errors of yade-fe2 (:class:`~yade_fe2.errors.Fe2Error`) are
printed as ``yade-fe2: error: ...`` with exit code 2; anything else is a bug and propagates.
"""
import argparse
import importlib
import json
import sys

from .errors import Fe2Error

#: Modules of yade_fe2.commands, in the order of ``yade-fe2 --help``.
COMMANDS = ("pack", "cell", "dem", "fe2", "demo")


def build_parser():
    """The argument parser with every subcommand registered."""
    parser = argparse.ArgumentParser(
        prog="yade-fe2",
        description="FE² multiscale analysis of granular soils with GEM periodic cells (SI units, compression negative).",
    )
    from . import __version__

    parser.add_argument("--version", action="version", version=f"yade-fe2 {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMANDS:
        importlib.import_module(f".commands.{name}", __package__).add_parser(sub)
    return parser


def add_json_flag(parser):
    """Give a computing subcommand the ``--json`` flag."""
    parser.add_argument("--json", action="store_true", help="print a JSON summary as the last line")


def main(argv=None):
    """Run the command line; returns the process exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        summary = args.run(args)
    except Fe2Error as exc:
        print(f"yade-fe2: error: {exc}", file=sys.stderr)
        return 2
    if getattr(args, "json", False):
        sys.stdout.flush()
        print(json.dumps(summary, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
