"""The command line's habits (hil.cli): the common flags before or after a subcommand's name, `hil --version`, and
one example at the end of every --help, which parses as the command it shows. In process, through `hil.cli.main`
(the path the command takes); `hil ctl` against a running service: tests/test_control_process.py."""

from __future__ import annotations

import importlib.metadata
import shlex

import pytest

from hil.cli import COMMON_FLAGS, EXAMPLE, EXAMPLES, SUBCOMMANDS, command_parser, hoist_common_flags, main
from hil.service.ctl import COMMANDS as CTL_COMMANDS

pytestmark = pytest.mark.compute  # argument parsing only: no timing, no I/O beyond imports

HELPS = [[], *([name] for name in SUBCOMMANDS), *(["ctl", name] for name in CTL_COMMANDS)]


def _help(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    with pytest.raises(SystemExit) as exit_:
        main([*argv, "--help"])
    assert exit_.value.code == 0, argv
    return capsys.readouterr().out


@pytest.mark.parametrize("argv", HELPS, ids=lambda argv: " ".join(["hil", *argv]))
def test_every_help_ends_with_one_example_of_that_command(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    lines = _help(argv, capsys).rstrip().splitlines()
    assert lines[-2] == "example:" and lines[-1].startswith("  "), lines[-3:]
    assert lines[-1].strip().startswith(" ".join(["hil", *argv])), lines[-1]
    assert sum(line == "example:" for line in lines) == 1


def _example_argv(example: str) -> list[str]:
    """The example's own arguments: up to a shell operator or a comment, without the leading `hil`."""
    words = shlex.split(example, comments=True)
    cut = next((i for i, w in enumerate(words) if w in ("&&", ">", "|", ";")), len(words))
    assert words[0] == "hil"
    return words[1:cut]


@pytest.mark.parametrize("example", [EXAMPLE, *EXAMPLES.values(), *(e for _, e in CTL_COMMANDS.values())])
def test_each_example_parses_as_the_command_it_shows(example: str) -> None:
    """An example that names a flag the command does not have (renamed, removed) fails here, not in a user's hands."""
    argv = hoist_common_flags(_example_argv(example))
    _, parser = command_parser(argv[0])
    parser.parse_args(argv[1:])  # SystemExit(2) with argparse's line on a stale example


def test_every_subcommand_has_an_example() -> None:
    assert set(EXAMPLES) == set(SUBCOMMANDS), "add the new subcommand's example to hil.cli.EXAMPLES"


def test_version_is_the_installed_package_version(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_:
        main(["--version"])
    assert exit_.value.code == 0
    assert capsys.readouterr().out == f"hil {importlib.metadata.version('eiknn-hil')}\n"


def test_common_flags_before_the_name_are_moved_after_it() -> None:
    assert hoist_common_flags(["--json", "demo", "--seconds", "5"]) == ["demo", "--json", "--seconds", "5"]
    assert hoist_common_flags(["--connect", "tcp/127.0.0.1:1", "--prefix=leg2", "--json", "ctl", "status"]) == [
        "ctl", "--connect", "tcp/127.0.0.1:1", "--prefix=leg2", "--json", "status"]  # fmt: skip
    assert hoist_common_flags(["--config", "demo", "run"]) == ["run", "--config", "demo"]  # a value, not a name
    for unchanged in (["--version"], ["--json"], ["--connect"], ["--json", "--version"], ["--seconds", "5", "demo"],
                      ["demo", "--json"], ["--json", "nonsense"]):  # fmt: skip
        assert hoist_common_flags(unchanged) == unchanged


@pytest.mark.parametrize(
    ("name", "common", "rest"),
    [
        ("monitor", ["--json", "--connect", "tcp/127.0.0.1:1", "--prefix", "leg2"], ["--count", "1"]),
        ("ctl", ["--json", "--connect", "tcp/127.0.0.1:1", "--config", "c.json5", "--prefix", "leg2"], ["status"]),
        ("demo", ["--json", "--config", "hil.toml"], ["--seconds", "1"]),
        ("run", ["--config", "hil.toml"], ["--seconds", "1"]),
    ],
)
def test_a_common_flag_means_the_same_before_or_after_the_name(name: str, common: list[str], rest: list[str]) -> None:
    """`hil --json monitor --count 1` reads as `hil monitor --count 1 --json`; ctl's, around its own command too."""
    _, parser = command_parser(name)
    hoisted = hoist_common_flags([*common, name, *rest])
    assert hoisted[0] == name
    assert parser.parse_args(hoisted[1:]) == parser.parse_args([*rest, *common])


def test_ctl_flags_after_the_command_keep_what_was_given_before() -> None:
    """A value given before the command survives the command's own defaults; the later of two wins."""
    _, parser = command_parser("ctl")
    args = parser.parse_args(["--json", "--connect", "tcp/127.0.0.1:1", "status"])
    assert args.json is True and args.connect == "tcp/127.0.0.1:1" and args.wait == 3.0
    assert parser.parse_args(["--connect", "tcp/a:1", "arm", "--connect", "tcp/b:2"]).connect == "tcp/b:2"
    plain = parser.parse_args(["status"])
    assert plain.json is False and plain.prefix == "eiknn/leg" and plain.config is None


def test_a_subcommand_without_the_flag_refuses_it(capsys: pytest.CaptureFixture[str]) -> None:
    """`hil --json report` is `hil report --json`: report has no --json, so exit 2 with argparse's one error line."""
    assert set(COMMON_FLAGS) == {"--json", "--connect", "--prefix", "--config"}
    with pytest.raises(SystemExit) as exit_:
        main(["--json", "report", "run.mcap"])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert "hil report: error: unrecognized arguments: --json" in err
