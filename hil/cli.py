"""`hil` command line: one subcommand per tool, each a module with ``configure(parser)`` and ``main(args) -> int``.

Modules are imported only when their subcommand runs, so `hil monitor` does not pay for torch.
Exit status: 0 success, 1 runtime failure, 2 bad input (arguments, configuration, files).

The common flags (COMMON_FLAGS: --json, --connect, --prefix, --config) mean the same wherever a subcommand has them,
and may stand before its name or after it: `hil --json demo` is `hil demo --json`, `hil ctl --json status` is
`hil ctl status --json`. A subcommand without the flag refuses it (exit 2), wherever it was given. Each
subcommand's --help ends with one example (EXAMPLES).
"""

from __future__ import annotations

import argparse
import importlib
import importlib.metadata
import sys
from typing import Any

SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "dp": ("hil.offline.dp_cli", "generate minimum-energy DP labels along foot trajectories"),
    "field": ("hil.offline.field_cli", "fit the exact-closure hip-angle field to energy; write it as labels"),
    "train": ("hil.offline.train_cli", "train the EIKNN network on DP labels"),
    "policy": ("hil.offline.policy_cli", "train the policy network (the default) on the DP's policy with DAgger"),
    "evaluate": ("hil.offline.evaluate_cli", "compare EIKNN with DP and the baselines (error, energy, limits)"),
    "run": ("hil.service.run", "run the controller service on a CAN bus"),
    "demo": ("hil.sim.demo", "run the simulated rig and the service together on a virtual bus"),
    "monitor": ("hil.service.monitor", "show live telemetry from Zenoh"),
    "ctl": ("hil.service.ctl", "operate the running service: status, arm, disarm, rearm, load, stream, target"),
    "report": ("hil.service.report", "summarise an MCAP log and plot it"),
    "identify": ("hil.identify.cli", "identify the rig's leg from its MCAP logs; write a leg file"),
    "view": ("hil.view.cli", "serve the leg to Foxglove (3D, plots), live from Zenoh or from a log"),
    "bench": ("hil.bench", "measure the headline performance figures"),
}

# The last line of `hil --help`, and of each subcommand's --help (a new subcommand adds its line to EXAMPLES)
EXAMPLE = "hil --json demo --seconds 10  # the same as: hil demo --seconds 10 --json"
EXAMPLES: dict[str, str] = {
    "dp": "hil dp --out labels.npz --trajectories 32 --seed 1",
    "field": "hil field --model model.npz --out field.npz",
    "train": "hil train --labels labels.npz --out model.npz --hidden 13 --fk-weight 20",
    "policy": "hil policy --out model.npz --preview 0.5 --rounds 3",
    "evaluate": "hil evaluate --table8 --out results --json > results.json",
    "run": "hil run --config /etc/eiknn-hil/hil.toml --seconds 2",
    "demo": "hil demo --seconds 30",
    "monitor": "hil monitor --connect tcp/127.0.0.1:7447 --count 5",
    "ctl": "hil ctl status --json",
    "report": "hil report logs/demo/*.mcap --out report",
    "identify": "hil identify logs/*.mcap --out leg.toml",
    "bench": "hil bench --quick --json",
    "view": "hil view  # then in Foxglove: open ws://127.0.0.1:8765 and import ops/foxglove/eiknn-leg.json",
}

# The flags several subcommands share (the value's name, None for a switch): given before the subcommand's name they
# are moved after it, so each subcommand's own parser reads them (and refuses those it does not have)
COMMON_FLAGS: dict[str, str | None] = {
    "--json": None,
    "--connect": "ENDPOINT",
    "--prefix": "PREFIX",
    "--config": "FILE",
}
DISTRIBUTION = "eiknn-hil"  # pyproject.toml's project name: `hil --version` reports its installed version


class UsageError(Exception):
    """Bad input from the user: printed as one line, exit status 2."""


def example_epilog(command: str) -> str:
    """The last lines of a --help: one example (use with argparse.RawDescriptionHelpFormatter, which keeps them)."""
    return f"example:\n  {command}"


def version() -> str:
    try:
        return importlib.metadata.version(DISTRIBUTION)
    except importlib.metadata.PackageNotFoundError:  # run from a source tree that was never installed
        return "unknown (not installed: pip install -e .)"


def hoist_common_flags(argv: list[str]) -> list[str]:
    """`--json demo --seconds 5` -> `demo --json --seconds 5`: the common flags before the subcommand's name, moved
    right after it. Anything else before the name (or a flag without its value) leaves argv as it is, for the
    top-level parser to answer (help, version, or one error line)."""
    i = 0
    while i < len(argv):
        flag, inline, _ = argv[i].partition("=")
        if flag not in COMMON_FLAGS:
            break
        i += 1 if inline or COMMON_FLAGS[flag] is None else 2
    if 0 < i < len(argv) and argv[i] in SUBCOMMANDS:
        return [argv[i], *argv[:i], *argv[i + 1 :]]
    return argv


def top_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="hil", description=__doc__.splitlines()[0],
                                     epilog=example_epilog(EXAMPLE),
                                     formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    parser.add_argument("--version", action="version", version=f"%(prog)s {version()}")
    common = parser.add_argument_group("common flags", "before or after COMMAND, for the commands that have them "
                                                       "(`hil COMMAND --help` lists its own)")  # fmt: skip
    common.add_argument("--json", action="store_true", help="print JSON instead of text")
    common.add_argument("--connect", metavar=COMMON_FLAGS["--connect"], help="the service's Zenoh endpoint")
    common.add_argument("--prefix", metavar=COMMON_FLAGS["--prefix"], help="the service's Zenoh key prefix")
    common.add_argument("--config", metavar=COMMON_FLAGS["--config"], help="the command's configuration file")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_, summary) in SUBCOMMANDS.items():
        sub.add_parser(name, help=summary, add_help=False)
    return parser


def command_parser(name: str) -> tuple[Any, argparse.ArgumentParser]:
    """The subcommand's module (imported now) and its parser, as `hil NAME` reads its arguments."""
    module = importlib.import_module(SUBCOMMANDS[name][0])
    parser = argparse.ArgumentParser(prog=f"hil {name}", description=SUBCOMMANDS[name][1],
                                     epilog=example_epilog(EXAMPLES[name]) if name in EXAMPLES else None,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    module.configure(parser)
    return module, parser


def main(argv: list[str] | None = None) -> int:
    argv = hoist_common_flags(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in SUBCOMMANDS:
        top_parser().parse_args(argv)  # prints help or the version (exit 0), or a clear error (exit 2)
        top_parser().print_help()
        return 2
    name = argv[0]
    module, cmd_parser = command_parser(name)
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
