#!/usr/bin/env python3
"""Runs the README's command blocks as written, so that a command which drifts from its script fails CI.

Every fenced block of README.md is preceded by a tag line, ``<!-- commands: KIND -->``, that says how it is checked:

- ``setup``: the two commands of "Setup" (the main job, then the tests). ``.ci/run`` runs them through this script,
  ``setup`` for the first and ``tests`` for the second: CI runs the README's test command, not a copy of it.
- ``ci``: shell blocks too slow for the test suite (the VM rig); ``.ci/run`` runs each.
- ``suite``: shell blocks quick enough for the test suite (tests/test_readme.py runs them).
- ``parsed``: ``hil`` pipelines too slow even for CI (the offline pipeline: many minutes of DP and training on two
  cores) and interactive walk-throughs (two terminals, a service that runs until stopped): tests/test_readme.py
  parses every ``hil`` command with the program's own parser and checks that each file it reads is the
  checkout's or made by an earlier command of the README's parsed blocks.
- ``python``: a Python program the test suite runs against a live service (tests/test_readme.py).
- ``output``: what a command prints; not run.

An untagged block, an unknown kind or a setup block that is not two commands is an error (exit 2). Blocks run with
``bash -euo pipefail`` in the checkout's root, each in its own shell, in README order. Standard library only: it runs
before ``.venv`` exists.

    python3 ops/readme_commands.py setup | tests | ci | list
"""

from __future__ import annotations

import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
KINDS = ("setup", "ci", "suite", "parsed", "python", "output")
_TAG = re.compile(r"^<!--\s*commands:\s*(\S+)\s*-->\s*$")


class ReadmeError(ValueError):
    pass


@dataclass(frozen=True)
class Block:
    kind: str
    line: int  # 1-based line of the opening fence
    text: str

    @property
    def commands(self) -> list[str]:
        """The block's shell commands: one per line, continuation lines joined, comments and blanks dropped."""
        joined = re.sub(r"\\\n\s*", " ", self.text)
        return [c for c in (ln.strip() for ln in joined.splitlines()) if c and not c.startswith("#")]


def blocks(text: str) -> list[Block]:
    """Every fenced block with its tag; raises ReadmeError on a block without one."""
    lines = text.splitlines()
    out: list[Block] = []
    i = 0
    while i < len(lines):
        if not lines[i].startswith("```"):
            i += 1
            continue
        start = i
        j = i + 1
        while j < len(lines) and not lines[j].startswith("```"):
            j += 1
        if j == len(lines):
            raise ReadmeError(f"README.md:{start + 1}: a code block that is never closed")
        tag = _TAG.match(lines[start - 1]) if start > 0 else None
        if tag is None:
            raise ReadmeError(f"README.md:{start + 1}: a code block without a tag line before it; add "
                              f"'<!-- commands: KIND -->' with KIND one of {', '.join(KINDS)}")  # fmt: skip
        if tag.group(1) not in KINDS:
            raise ReadmeError(f"README.md:{start}: unknown kind {tag.group(1)!r}; allowed: {', '.join(KINDS)}")
        out.append(Block(tag.group(1), start + 1, "\n".join(lines[start + 1 : j])))
        i = j + 1
    return out


def setup_commands(found: list[Block]) -> tuple[str, str]:
    """(the main job, the tests): the only setup block's two commands."""
    setup = [b for b in found if b.kind == "setup"]
    if len(setup) != 1 or len(setup[0].commands) != 2:
        raise ReadmeError("README.md: exactly one 'setup' block with two commands (the main job, then the tests)")
    first, second = setup[0].commands
    return first, second


def run_shell(command: str, what: str) -> int:
    print(f"readme-commands: {what}: {command}", file=sys.stderr, flush=True)
    rc = subprocess.run(["bash", "-euo", "pipefail", "-c", command], cwd=ROOT).returncode
    if rc != 0:
        print(f"readme-commands: {what} failed with exit status {rc}: {command}", file=sys.stderr)
    return rc


def main(argv: list[str]) -> int:
    if len(argv) != 1 or argv[0] not in ("setup", "tests", "ci", "list"):
        print("usage: ops/readme_commands.py setup | tests | ci | list", file=sys.stderr)
        return 2
    try:
        found = blocks(README.read_text())
        main_job, tests = setup_commands(found)
    except ReadmeError as exc:
        print(f"readme-commands: {exc}", file=sys.stderr)
        return 2
    what = argv[0]
    if what == "list":
        for b in found:
            print(f"{b.line:5d} {b.kind:7s} {b.text.splitlines()[0] if b.text else ''}")
        return 0
    if what == "setup":
        return run_shell(main_job, "the README's main job")
    if what == "tests":
        return run_shell(tests, "the README's tests")
    for b in (b for b in found if b.kind == "ci"):
        rc = run_shell(b.text, f"README.md:{b.line}")
        if rc != 0:
            return rc
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
