"""Rewrite the README's FMU variable tables from the built FMUs: ``python docs/variable_tables.py``.

The tables sit between the markers ``<!-- variables:start -->`` and
``<!-- variables:end -->``; ``tests/test_readme.py`` checks that they match.
"""

from __future__ import annotations

from pathlib import Path

from fmpy import read_model_description

from cosim.build import ensure_fmus

README = Path(__file__).resolve().parents[1] / "README.md"
START, END = "<!-- variables:start -->", "<!-- variables:end -->"


def tables() -> str:
    fmus = ensure_fmus()
    parts = []
    for instance in ("plant", "controller"):
        md = read_model_description(str(fmus[instance]))
        parts.append(f"#### `{md.modelName}` (instance `{instance}`)\n")
        parts.append("| variable | causality | unit | default | description |")
        parts.append("| --- | --- | --- | --- | --- |")
        for v in md.modelVariables:
            start = v.start if v.start is not None else ""
            parts.append(f"| `{v.name}` | {v.causality} | {v.unit or ''} | {start} | {v.description or ''} |")
        parts.append("")
    return "\n".join(parts)


def main(argv: list[str] | None = None) -> None:
    import argparse

    argparse.ArgumentParser(description=__doc__.splitlines()[0]).parse_args(argv)  # --help, nothing else
    text = README.read_text()
    head, rest = text.split(START, 1)
    _, tail = rest.split(END, 1)
    README.write_text(f"{head}{START}\n\n{tables()}\n{END}{tail}")


if __name__ == "__main__":
    main()
