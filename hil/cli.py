"""`hil` command line: one subcommand per tool, each a module with ``configure(parser)`` and ``main(args) -> int``.

Modules are imported only when their subcommand runs, so `hil monitor` does not pay for torch.
Exit status: 0 success, 1 runtime failure, 2 bad input (arguments, configuration, files).
"""

from __future__ import annotations

import argparse
import importlib
import sys

SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "dp": ("hil.offline.dp_cli", "generate minimum-energy DP labels along foot trajectories"),
    "field": ("hil.offline.field_cli", "fit the exact-closure hip-angle field to energy; write it as labels"),
    "train": ("hil.offline.train_cli", "train the EIKNN network on DP labels"),
    "policy": ("hil.offline.policy_cli", "train the policy network (the default) on the DP's policy with DAgger"),
    "evaluate": ("hil.offline.evaluate_cli", "compare EIKNN with DP and the baselines (error, energy, limits)"),
    "run": ("hil.service.run", "run the controller service on a CAN bus"),
    "demo": ("hil.service.demo", "run the simulated rig and the service together on a virtual bus"),
    "monitor": ("hil.service.monitor", "show live telemetry from Zenoh"),
    "ctl": ("hil.service.ctl", "operate the running service: status, arm, disarm, rearm, load, stream, target"),
    "report": ("hil.service.report", "summarise an MCAP log and plot it"),
    "view": ("hil.view.cli", "serve the leg to Foxglove (3D, plots), live from Zenoh or from a log"),
    "bench": ("hil.bench", "measure the headline performance figures"),
}


class UsageError(Exception):
    """Bad input from the user: printed as one line, exit status 2."""


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(prog="hil", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_, summary) in SUBCOMMANDS.items():
        sub.add_parser(name, help=summary, add_help=False)
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in SUBCOMMANDS:
        args = parser.parse_args(argv)  # prints help or a clear "invalid choice" error (exit 2)
        parser.print_help()
        return 2
    name = argv[0]
    module = importlib.import_module(SUBCOMMANDS[name][0])
    cmd_parser = argparse.ArgumentParser(prog=f"hil {name}", description=SUBCOMMANDS[name][1])
    module.configure(cmd_parser)
    args = cmd_parser.parse_args(argv[1:])
    try:
        return int(module.main(args))
    except UsageError as exc:
        print(f"hil {name}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    # run the imported module's main, not this __main__ copy: the subcommands raise hil.cli.UsageError, which must be
    # the class the except clause catches
    from hil.cli import main as _main

    sys.exit(_main())
