"""``simbridge`` command line: one entry point, each subcommand implemented in its own module."""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

# subcommand -> (module, function, help); each module also exposes add_arguments(parser)
SUBCOMMANDS: dict[str, tuple[str, str, str]] = {
    "run": ("simbridge.runner", "main_run",
            "run a scenario (traffic + OBUs) and write a run folder with data and figures"),
    "traffic": ("simbridge.traffic_run", "main_traffic",
                "run only the traffic of a scenario and write trajectories and the space-time figure"),
    "sweep": ("simbridge.sweep", "main_sweep",
              "run every combination of config values and tabulate detection and prediction quality"),
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="simbridge", description=__doc__)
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
