"""The README's variable tables say what the built FMUs' model descriptions say."""

from __future__ import annotations

from pathlib import Path

import pytest
from fmpy import read_model_description

README = Path(__file__).resolve().parents[1] / "README.md"


def _table(model: str) -> list[list[str]]:
    text = README.read_text()
    section = text.split(f"#### `{model}`", 1)[1].split("\n\n", 2)[1]
    rows = [line for line in section.splitlines() if line.startswith("| `")]
    return [[cell.strip().strip("`") for cell in row.strip("|").split(" | ")] for row in rows]


@pytest.mark.parametrize(("instance", "model"), [("plant", "MKRobotPlant"), ("controller", "MKRobotController")])
def test_variable_table_matches_model_description(fmus: dict[str, Path], instance: str, model: str) -> None:
    md = read_model_description(str(fmus[instance]))
    expected = [[v.name, v.causality, v.unit or "", v.start or "", v.description or ""] for v in md.modelVariables]
    assert _table(model) == expected
