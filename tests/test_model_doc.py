"""docs/model.md is the project's own model document: every section the code cites exists there."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

pytestmark = pytest.mark.compute  # nothing here is timed by the wall clock (tests/conftest.py)

REPO = Path(__file__).resolve().parent.parent
DOC = REPO / "docs" / "model.md"
# "docs/model.md §3.2" (the shared spec's numbering, which docs/model.md keeps) or "docs/model.md §3.2"
CITATION = re.compile(r"(?:MODEL\.md|model\.md) §(\d+(?:\.\d+)?)")


def test_every_cited_section_is_in_the_document() -> None:
    headings = set(re.findall(r"^#{2,3} (\d+(?:\.\d+)?)\.? ", DOC.read_text(), flags=re.MULTILINE))
    cited: dict[str, str] = {}
    for folder in ("hil", "firmware_sim", "tests", "docs", "ops"):
        for path in (REPO / folder).rglob("*"):
            if path.suffix in (".py", ".md", ".toml") and path != DOC:
                for section in CITATION.findall(path.read_text(encoding="utf-8", errors="replace")):
                    cited.setdefault(section, str(path.relative_to(REPO)))
    assert cited, "no citations found: the pattern is wrong"
    missing = {s: where for s, where in cited.items() if s not in headings}
    assert not missing, f"sections cited but not in docs/model.md: {missing}"
