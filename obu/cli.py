"""The one subcommand dispatcher behind the ``obu`` and ``simbridge`` command lines (shell)."""

from __future__ import annotations

import argparse
import importlib
import logging

LOG_FORMAT = "%(asctime)s %(name)s %(levelname)s %(message)s"  # every command line's, and their children's


def run_subcommands(prog: str, description: str | None, subcommands: dict[str, tuple[str, str, str]],
                    argv: list[str] | None = None) -> int:
    """Parse ``argv`` and run one subcommand.

    ``subcommands`` maps a name to (module, function, help); each module exposes
    ``add_arguments(parser)`` and the function takes the parsed arguments.
    """
    parser = argparse.ArgumentParser(prog=prog, description=description)
    parser.add_argument("--log-level", default="INFO", help="logging level (default INFO)")
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (module_name, func_name, help_text) in subcommands.items():
        module = importlib.import_module(module_name)
        p = sub.add_parser(name, help=help_text, description=help_text)
        module.add_arguments(p)
        p.set_defaults(_func=getattr(module, func_name))
    args = parser.parse_args(argv)
    # force: a process forked by ``obu zygote`` has the zygote's handler already
    logging.basicConfig(level=args.log_level.upper(), force=True, format=LOG_FORMAT)
    return int(args._func(args) or 0)
