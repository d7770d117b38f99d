"""The one subcommand dispatcher behind the ``obu`` and ``simbridge`` command lines (shell)."""

from __future__ import annotations

import argparse
import importlib
import logging
import math

LOG_FORMAT = "%(asctime)s %(name)s %(levelname)s %(message)s"  # every command line's, and their children's


def run_subcommands(prog: str, description: str | None, subcommands: dict[str, tuple[str, str, str]],
                    argv: list[str] | None = None) -> int:
    """Parse ``argv`` and run one subcommand.

    ``subcommands`` maps a name to (module, function, help); each module exposes
    ``add_arguments(parser)`` and the function takes the parsed arguments.
    """
    parser = argparse.ArgumentParser(prog=prog, description=description)
    parser.add_argument("--log-level", default="INFO", type=log_level,
                        help="logging level: DEBUG, INFO, WARNING, ERROR or CRITICAL (default INFO)")
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (module_name, func_name, help_text) in subcommands.items():
        module = importlib.import_module(module_name)
        p = sub.add_parser(name, help=help_text, description=help_text)
        module.add_arguments(p)
        p.set_defaults(_func=getattr(module, func_name))
    args = parser.parse_args(argv)
    # force: a process forked by ``obu zygote`` has the zygote's handler already
    logging.basicConfig(level=args.log_level, force=True, format=LOG_FORMAT)
    return int(args._func(args) or 0)


# --- argument types: a bad value is argparse's one-line usage error (exit 2), never a traceback

LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL")


def log_level(text: str) -> str:
    level = text.upper()
    if level not in LOG_LEVELS:
        raise argparse.ArgumentTypeError(f"{text!r} is not one of {', '.join(LOG_LEVELS)}")
    return level


def _integer_in(text: str, lo: int, hi: int, what: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not {what}") from None
    if not lo <= n <= hi:
        raise argparse.ArgumentTypeError(f"{n} is not {what} in {lo}..{hi}")
    return n


def port_number(text: str) -> int:
    """A TCP port, 0 for a free one."""
    return _integer_in(text, 0, 65535, "a port number")


def positive_int(text: str) -> int:
    return _integer_in(text, 1, 2**63 - 1, "an integer")


def _finite(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return v


def positive_float(text: str) -> float:
    v = _finite(text)
    if v <= 0:
        raise argparse.ArgumentTypeError(f"{v} is not a number > 0")
    return v


def non_negative_float(text: str) -> float:
    v = _finite(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"{v} is not a number >= 0")
    return v
