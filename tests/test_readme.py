"""Every command the README shows works as written (issue: `ops/vcan-vm -- ops/rig-scenario` failed as the README
wrote it). The blocks are tagged (ops/readme_commands.py): CI runs the setup, tests and ci blocks through that
script; here the quick ones run, every block must carry a tag, and every subcommand and option of the command
table must exist in the program's own parser."""

from __future__ import annotations

import argparse
import importlib
import re
import shlex
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "ops"))
import readme_commands  # noqa: E402

from hil.cli import SUBCOMMANDS  # noqa: E402

README = (ROOT / "README.md").read_text()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_every_block_is_tagged_and_ci_runs_the_readmes_own_commands() -> None:
    found = readme_commands.blocks(README)
    assert {b.kind for b in found} >= {"setup", "ci", "output", "python"}
    main_job, tests = readme_commands.setup_commands(found)
    assert main_job.startswith("bash ops/setup.sh") and "hil demo" in main_job
    assert "pytest" in tests
    ci = (ROOT / ".ci" / "run").read_text()
    for step in ("readme_commands.py setup", "readme_commands.py tests", "readme_commands.py ci"):
        assert step in ci, f".ci/run does not run {step}"


def test_an_untagged_block_is_refused_with_the_fix() -> None:
    with pytest.raises(readme_commands.ReadmeError, match="without a tag line"):
        readme_commands.blocks("text\n\n```\nhil demo\n```\n")
    with pytest.raises(readme_commands.ReadmeError, match="unknown kind"):
        readme_commands.blocks("<!-- commands: sometimes -->\n```\nhil demo\n```\n")
    assert readme_commands.main(["nonsense"]) == 2


def _options(parser: argparse.ArgumentParser) -> set[str]:
    """Every option of the parser and of its subcommands' parsers (`hil ctl load --kind`)."""
    found = {opt for action in parser._actions for opt in action.option_strings}
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                found |= _options(sub)
    return found


def test_the_command_tables_options_exist() -> None:
    """Each `hil SUB ...` synopsis of the README names a subcommand the program has, with options its parser has."""
    rows = re.findall(r"^\| `(hil [a-z]+[^`]*)` \|", README, flags=re.M)
    assert len(rows) >= 8, rows
    for row in rows:
        name = row.split()[1]
        assert name in SUBCOMMANDS, f"README names `hil {name}`, which the program does not have"
        parser = argparse.ArgumentParser(prog=f"hil {name}")
        importlib.import_module(SUBCOMMANDS[name][0]).configure(parser)
        for option in re.findall(r"(?<![\w-])(--[a-z][a-z0-9-]*)", row):
            assert option in _options(parser), f"README: `hil {name}` has no option {option}"


def test_the_parsed_blocks_parse_and_each_input_is_made_before_it_is_read() -> None:
    """The offline pipeline (many minutes of DP and training on two cores, too long for CI) and the two-terminal
    lab tutorial: each `hil` command parses with the program's own parser, and every file it reads exists or an
    earlier command wrote it."""
    blocks = [b for b in readme_commands.blocks(README) if b.kind == "parsed"]
    assert len(blocks) >= 2
    made: set[str] = set()
    parsed = 0
    for command in (part for b in blocks for c in b.commands for part in c.split("&&")):
        words = shlex.split(command, comments=True)
        if ">" in words:  # a redirect of the output: the shell's, not the program's
            made.add(words[words.index(">") + 1])
            words = words[: words.index(">")]
        if words[0] != "hil":
            continue  # a shell command (activating the virtualenv, writing a file)
        assert words[1] in SUBCOMMANDS, command
        parser = argparse.ArgumentParser(prog=f"hil {words[1]}", exit_on_error=False)
        importlib.import_module(SUBCOMMANDS[words[1]][0]).configure(parser)
        try:
            args = parser.parse_args(words[2:])
        except (argparse.ArgumentError, SystemExit) as exc:
            raise AssertionError(f"README: `{command}` does not parse: {exc}") from None
        parsed += 1
        out = getattr(args, "out", None)
        for word in words[2:]:
            if word.endswith((".npz", ".csv")) and word != str(out):
                assert word in made or (ROOT / word).exists(), f"README: `{command}` reads {word}, never made"
        if out is not None:
            made.add(str(out))
    assert parsed >= 10


def test_the_readmes_subscriber_prints_the_services_telemetry(tmp_path: Path) -> None:
    """The Python block of "Telemetry", as written, against a running `hil demo` on a free port."""
    (program,) = [b.text for b in readme_commands.blocks(README) if b.kind == "python"]
    script = tmp_path / "subscriber.py"
    script.write_text(program)
    port = free_port()
    demo = subprocess.Popen([sys.executable, "-m", "hil.cli", "demo", "--seconds", "20",
                             "--log-dir", str(tmp_path / "logs"), "--port", str(port)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, cwd=tmp_path)  # fmt: skip
    sub = None
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:  # the demo listens once its warm-up is done
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    break
            assert demo.poll() is None, demo.stderr.read().decode()[-2000:] if demo.stderr else ""
            time.sleep(0.1)
        sub = subprocess.Popen([sys.executable, str(script), f"tcp/127.0.0.1:{port}"], stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)  # fmt: skip
        assert sub.stdout is not None
        line = sub.stdout.readline()  # blocks until the first sample (the test's timeout bounds it)
        assert line.startswith("eiknn/leg/"), (line, sub.stderr.read() if sub.poll() is not None else "")
        assert "{" in line
    finally:
        for p in (sub, demo):
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGINT)
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
