"""``obu`` command line: one entry point, each subcommand implemented in its own shell module."""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

# subcommand -> (module, function, help); each module also exposes add_arguments(parser)
SUBCOMMANDS: dict[str, tuple[str, str, str]] = {
    "run": ("obu.node", "main_run", "run one OBU on a CAN bus and the zenoh radio"),
    "fleet": ("obu.fleet", "main_fleet", "host many OBUs in one process on the same protocol"),
    "replay": ("obu.replay", "main_replay", "run the OBU core over a recorded candump .log"),
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="obu", description=__doc__)
    parser.add_argument("--log-level", default="INFO", help="logging level (default INFO)")
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (module_name, func_name, help_text) in SUBCOMMANDS.items():
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name != module_name:
                raise
            continue  # subcommand not built yet
        p = sub.add_parser(name, help=help_text, description=help_text)
        module.add_arguments(p)
        p.set_defaults(_func=getattr(module, func_name))
    args = parser.parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(),
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    return int(args._func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
