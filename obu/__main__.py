"""``obu`` command line: one entry point, each subcommand implemented in its own shell module."""

from __future__ import annotations

import sys

from obu.cli import run_subcommands

# subcommand -> (module, function, help); each module also exposes add_arguments(parser)
SUBCOMMANDS: dict[str, tuple[str, str, str]] = {
    "run": ("obu.run", "main_run", "run one OBU on a CAN bus and the zenoh radio"),
    "fleet": ("obu.cosim.commands", "main_fleet", "host many OBUs in one process on the same protocol"),
    "replay": ("obu.io.replay", "main_replay", "run the OBU core over a recorded candump .log"),
    "router": ("obu.cosim.mesh", "main_router", "one zenoh router of a co-simulation mesh (one per machine)"),
    "tls": ("obu.io.tls", "main_tls", "a certificate of the run's CA for a router or host elsewhere"),
    "zygote": ("obu.cosim.zygote", "main_zygote", "fork server for OBU processes (used by simbridge)"),
}


def main(argv: list[str] | None = None) -> int:
    from obu.io import parttimes  # a measuring aid, off unless OBU_PART_TIMES is set

    parts = parttimes.from_env()
    if parts is None:
        return run_subcommands("obu", __doc__, SUBCOMMANDS, argv)
    args = sys.argv[1:] if argv is None else argv
    command = next((a for a in args if a in SUBCOMMANDS), "")
    try:
        return run_subcommands("obu", __doc__, SUBCOMMANDS, argv)
    finally:
        parttimes.write_report(parts, command)


if __name__ == "__main__":
    sys.exit(main())
