"""README.md keeps its contract: the two-command Quick start and a current CLI reference."""

import re
from pathlib import Path

from server.cli.dev_cmd import cli_reference

README = (Path(__file__).resolve().parents[1] / "README.md").read_text()


def test_quick_start_is_exactly_two_commands():
    section = README.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    commands = [ln.strip() for ln in section.splitlines() if ln.startswith("    ")]
    assert commands == ["./socnav serve", "./socnav test"]


def test_cli_reference_is_current():
    """Regenerate with: ./socnav cli-reference (between the cli-reference markers)."""
    m = re.search(r"<!-- cli-reference:start -->\n(.*)<!-- cli-reference:end -->", README, re.S)
    assert m is not None
    assert m.group(1) == cli_reference()
