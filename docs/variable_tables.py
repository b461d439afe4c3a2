"""Rewrite the README's variable tables and connection list from the system's declarations.

    python docs/variable_tables.py

The tables sit between ``<!-- variables:start -->`` and ``<!-- variables:end -->``,
the connections between ``<!-- connections:start -->`` and ``<!-- connections:end -->``, and
fmu-manipulation-toolbox's container description between ``<!-- container:start -->`` and
``<!-- container:end -->``;
all three are derived from :data:`cosim.mk_system.MK` (whose variables are declared once, in
``fmu_src/mk_variables.py``).  ``tests/test_readme.py`` checks that the README matches,
and ``tests/test_system.py`` that the built FMUs' model descriptions match the declarations.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path

from cosim.mk_system import MK
from cosim.system import System
from fmu_src.mk_variables import limits_text

README = Path(__file__).resolve().parents[1] / "README.md"
BLOCKS = {
    "variables": ("<!-- variables:start -->", "<!-- variables:end -->"),
    "connections": ("<!-- connections:start -->", "<!-- connections:end -->"),
    "container": ("<!-- container:start -->", "<!-- container:end -->"),
}
#: The start values the README's container description shows: not the defaults, so a reader sees the form.
CONTAINER_START = {"plant": {"mc": 7.5}, "controller": {"K0_1": 12.0}}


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


def container_description(
    system: System = MK,
    *,
    name: str = "mk.fmu",
    step: float = 0.01,
    outputs: tuple[str, ...] = ("plant.x", "plant.y", "plant.theta"),
    start: Mapping[str, Mapping[str, float | int]] = CONTAINER_START,
) -> dict[str, object]:
    """fmu-manipulation-toolbox's ``fmucontainer`` description of ``system``: its FMUs in the Gauss–Seidel order.

    Every connection (no automatic links by name), ``outputs`` exposed under their variable
    names, ``start`` as the container's start values; each FMU is ``<model>.fmu`` beside it.
    ``tests/test_container.py`` builds and runs this very description.
    """
    file = {c.name: f"{c.model}.fmu" for c in system.components}

    def port(variable: str) -> list[str]:
        instance, _, name = variable.partition(".")
        return [file[instance], name]

    return {
        "name": name,
        "step_size": step,
        "auto_link": False,
        "auto_input": False,
        "auto_output": False,
        "fmu": [file[instance] for instance in system.order],  # the order -sequential steps them in
        "link": [[*port(c.source), *port(c.target)] for c in system.connections],
        "output": [[*port(v), v.partition(".")[2]] for v in outputs],
        "start": [[file[i], p, repr(v)] for i, values in start.items() for p, v in values.items()],
    }


def container_json(description: Mapping[str, object] | None = None) -> str:
    """The README's ``mk.json``: :func:`container_description` as JSON, a list entry per line."""
    items = dict(container_description() if description is None else description)
    lines = []
    for key, value in items.items():
        if isinstance(value, list):
            rows = ",\n  ".join(json.dumps(row) for row in value)
            lines.append(f"{json.dumps(key)}: [\n  {rows}\n ]")
        else:
            lines.append(f"{json.dumps(key)}: {json.dumps(value)}")
    return "```json\n{" + ",\n ".join(lines) + "}\n```\n"


def render(text: str) -> str:
    """``text`` (the README) with its generated blocks rewritten."""
    for key, body in (("variables", tables()), ("connections", connections()), ("container", container_json())):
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
