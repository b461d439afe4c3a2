"""Rewrite the README's variable tables and connection list from the system's declarations.

    python docs/variable_tables.py

The tables sit between ``<!-- variables:start -->`` and ``<!-- variables:end -->``,
the connections between ``<!-- connections:start -->`` and ``<!-- connections:end -->``;
both are derived from :data:`cosim.mk_system.MK` (whose variables are declared once, in
``fmu_src/mk_variables.py``).  ``tests/test_readme.py`` checks that the README matches,
and ``tests/test_system.py`` that the built FMUs' model descriptions match the declarations.
"""

from __future__ import annotations

from pathlib import Path

from cosim.mk_system import MK
from cosim.system import System
from fmu_src.mk_variables import limits_text

README = Path(__file__).resolve().parents[1] / "README.md"
BLOCKS = {
    "variables": ("<!-- variables:start -->", "<!-- variables:end -->"),
    "connections": ("<!-- connections:start -->", "<!-- connections:end -->"),
}


def _start(v: object) -> str:
    return format(v, ".10g")


def tables(system: System = MK) -> str:
    """Markdown: one table per component, every variable with causality, type, unit, start, limits, description."""
    parts = []
    for c in system.components:
        parts.append(f"#### `{c.model}` (instance `{c.name}`)\n")
        parts.append("| variable | causality | type | unit | start | limits | description |")
        parts.append("| --- | --- | --- | --- | --- | --- | --- |")
        for v in c.variables:
            start = "" if v.causality == "output" else _start(v.start)
            limits = limits_text(v).replace("|", "\\|")
            parts.append(
                f"| `{v.name}` | {v.causality} | {v.type} | {v.unit or ''} | {start} | {limits} | {v.description} |"
            )
        parts.append("")
    return "\n".join(parts)


def connections(system: System = MK) -> str:
    """Markdown: every connection, with its unit, in the system's order."""
    lines = ["| from | to | unit |", "| --- | --- | --- |"]
    for c in system.connections:
        lines.append(f"| `{c.source}` | `{c.target}` | {system.endpoint(c.source).unit or ''} |")
    return "\n".join(lines) + "\n"


def render(text: str) -> str:
    """``text`` (the README) with both blocks rewritten."""
    for key, body in (("variables", tables()), ("connections", connections())):
        start, end = BLOCKS[key]
        head, rest = text.split(start, 1)
        _, tail = rest.split(end, 1)
        text = f"{head}{start}\n\n{body}\n{end}{tail}"
    return text


def main(argv: list[str] | None = None) -> None:
    import argparse

    argparse.ArgumentParser(description=__doc__.splitlines()[0]).parse_args(argv)  # --help, nothing else
    README.write_text(render(README.read_text()))


if __name__ == "__main__":
    main()
