"""The README's variable tables and connection list say what the system declares."""

from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "docs"))

import variable_tables  # noqa: E402

from cosim.mk_system import MK  # noqa: E402

README = ROOT / "README.md"


def test_readme_blocks_are_derived_from_the_declarations() -> None:
    """Regenerate with ``python docs/variable_tables.py`` when this fails."""
    text = README.read_text()
    assert variable_tables.render(text) == text


def test_readme_lists_every_connection() -> None:
    """The connection list a user of another tool follows: every connection of the system, no other."""
    text = README.read_text()
    block = text.split("<!-- connections:start -->", 1)[1].split("<!-- connections:end -->", 1)[0]
    rows = [line.split(" | ")[:2] for line in block.splitlines() if line.startswith("| `")]
    listed = {(a.strip("| `"), b.strip("` ")) for a, b in rows}
    assert listed == {(c.source, c.target) for c in MK.connections}
    assert ("plant.phi1", "controller.phi1") in listed  # the odometry's inputs (once missing from the README)


def test_readme_container_description_is_the_tested_one() -> None:
    """The README's ``mk.json`` parses and is the description ``tests/test_container.py`` builds and runs."""
    text = README.read_text()
    block = text.split("<!-- container:start -->", 1)[1].split("<!-- container:end -->", 1)[0]
    shown = json.loads(block.split("```json", 1)[1].split("```", 1)[0])
    assert shown == json.loads(json.dumps(variable_tables.container_description()))
    assert [link[1] for link in shown["link"]] == [c.source.split(".")[1] for c in MK.connections]  # phi1, phi2 too
