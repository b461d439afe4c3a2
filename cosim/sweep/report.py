"""What a sweep reports to CI: JUnit XML (:func:`junit_xml`) and a Markdown summary (:func:`markdown_summary`).

JUnit: one ``<testsuite>`` in a ``<testsuites>`` root, one ``<testcase>`` per point, named by the
point's name (made unique by `` [point N]`` where two collide: GitLab keys test cases by class and
name and drops duplicates), class ``cosim.sweep``, ``time`` its wall time [s].  A test case is

- ``<error type=STATUS>`` when the point did not finish (status other than ``ok``: failed,
  rejected, crashed, timeout) and a gate judged it, or no gate was given: it could not be judged as
  meant.  The message is the status and the reason; the text lists the gates it fails;
- ``<failure type="fail-if">`` when it finished and broke one or more gates: the message names
  each metric, its value, the operator and the bound (``error_rms = 0.0712 > 0.05``), the text
  repeats them one a line with the gate as given;
- ``<skipped>`` when gates were given and none judges the point (their ``when`` excludes it);
- passed otherwise.

Each has exactly one of these elements (or none) and a ``<system-out>`` with its inputs and the
metrics that have a value; the suite's counts are those of its test cases, and
``<testsuite><properties>`` holds the gates.
What the readers make of it: Jenkins' JUnit plugin counts an error and a failure alike as a failed
test (the build goes unstable) and shows the message and text; GitLab's unit test report shows a
``failed`` or an ``error`` status per case and the element's text (not always its message, hence
both); GitHub has no reader of its own, and the common report actions (mikepenz/action-junit-report,
dorny/test-reporter) count error and failure as failed and show the message.  None of them changes
the job's result: the exit status of ``cosim sweep`` does.

With ``--predict`` (a :class:`PredictionReport`): the summary has a section comparing each point's
simulated RMS error with its linear prediction (the points that differ by more than the factor,
with why when the row tells; the points without a prediction, with the model's note; a line for
those that agree), and each test case's ``<system-out>`` has the prediction and that verdict.  A
difference is no failure of the test case: only ``--fail-if`` gates fail points.
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import sys
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import quote

from ..mk_metrics import METRIC_NAMES
from .axes import Axis, is_number
from .gates import Failure, Gate
from .point import STATUSES
from .predicted import PREDICTED_COLUMNS, Comparison, compare, simulated_metric

__all__ = [
    "CLASSNAME",
    "SUMMARY_VARIABLE",
    "PredictionReport",
    "append_step_summary",
    "input_columns",
    "junit_xml",
    "markdown_summary",
    "unique_names",
]

#: The ``classname`` of every test case.
CLASSNAME = "cosim.sweep"
#: The environment variable naming GitHub Actions' job summary file.
SUMMARY_VARIABLE = "GITHUB_STEP_SUMMARY"
#: The columns of a row that are neither inputs nor metrics.
_BOOKKEEPING = ("point", "name", "status", "reason", "wall_time", "digest", *PREDICTED_COLUMNS)
# XML 1.0 has no other characters (a worker's reason may quote a crash's bytes)
_NOT_XML = re.compile("[^\t\n\r\x20-\ud7ff\ue000-\ufffd\U00010000-\U0010ffff]")
_CONTROL = re.compile("[\x00-\x08\x0b\x0c\x0e-\x1f\x7f]")  # no terminal escapes in a Markdown cell
_SAID = {"skipped": "not judged", "error": "**error**"}  # a verdict in the summary's table
_REASON_CHARS = 200  # of a reason in the summary's table
_WHY_CHARS = 500  # of the reasons a prediction may not hold (every one of them, and a note)
_TABLE_ROWS = 200  # most points the prediction's table lists (the table has them all)
_AGREE_NAMED = 20  # the line of the points that agree names them when there are at most this many


@dataclass(frozen=True)
class PredictionReport:
    """How to judge the rows of a ``--predict`` sweep: the factor, whether it has a window, each point's settings."""

    factor: float
    window: bool
    settings: dict[int, dict[str, Any]] = field(default_factory=dict)

    @property
    def metric(self) -> str:
        return simulated_metric(self.window)

    def judge(self, row: Mapping[str, Any]) -> Comparison:
        index = row.get("point")
        return compare(row, self.metric, self.factor, self.settings.get(index) if isinstance(index, int) else None)


def _ratio(comparison: Comparison) -> str:
    r = comparison.ratio
    return "—" if r is None else ("∞" if math.isinf(r) else f"{r:.3g}")


def _prediction_said(comparison: Comparison, factor: float) -> str:
    """One line for a JUnit test case's output."""
    if comparison.kind == "agrees":
        return f"prediction: agrees within a factor {factor:g} (simulated/predicted = {_ratio(comparison)})"
    if comparison.kind == "differs":
        why = f"; why: {'; '.join(comparison.why)}" if comparison.why else "; why: not told by the row"
        return f"prediction: differs by more than a factor {factor:g} (simulated/predicted = {_ratio(comparison)}){why}"
    if comparison.kind == "no prediction":
        return f"prediction: none ({'; '.join(comparison.why)})"
    return "prediction: not compared (the point did not finish)"


def _prediction_section(rows: Sequence[Mapping[str, Any]], names: Sequence[str], report: PredictionReport) -> list[str]:
    judged = [report.judge(row) for row in rows]
    kinds = [c.kind for c in judged]
    metric, factor = report.metric, report.factor
    lines = ["", f"## Prediction (`--predict`, factor {factor:g})", ""]
    lines.append(
        f"Simulated `{metric}` against the linear prediction `predicted.error_rms`: "
        f"{kinds.count('agrees')} agree within a factor {factor:g}, **{kinds.count('differs')} differ**, "
        f"{kinds.count('no prediction')} have no prediction, {kinds.count('not compared')} not compared "
        "(did not finish)."
    )
    shown = [i for i, kind in enumerate(kinds) if kind in ("differs", "no prediction")]
    if shown:
        lines += ["", f"| point | {_md(metric)} | predicted | simulated/predicted | why |"]
        lines.append("| --- | ---: | ---: | ---: | --- |")
        for i in shown[:_TABLE_ROWS]:
            c = judged[i]
            why = "; ".join(c.why) if c.why else "not told by the row"
            if c.kind == "no prediction":
                why = "no prediction: " + why
            cells = [names[i], _cell(c.simulated), _cell(c.predicted), _ratio(c), _clip(why, _WHY_CHARS)]
            lines.append("| " + " | ".join(_md(cell) for cell in cells) + " |")
        if len(shown) > _TABLE_ROWS:
            lines += ["", f"… and {len(shown) - _TABLE_ROWS} more points (differ, no prediction): see the table."]
    agree = [i for i, kind in enumerate(kinds) if kind == "agrees"]
    if agree:
        ratios = [r for i in agree if (r := judged[i].ratio) is not None]
        worst = max((abs(r - 1.0) for r in ratios), default=0.0)
        span = (
            f" (simulated/predicted {min(ratios):.4g} … {max(ratios):.4g}; |simulated/predicted − 1| ≤ {worst:.2g})"
            if ratios
            else ""
        )
        who = ": " + ", ".join(names[i] for i in agree) if len(agree) <= _AGREE_NAMED else ""
        said = "1 point agrees" if len(agree) == 1 else f"{len(agree)} points agree"
        lines += ["", f"**{said}** within a factor {factor:g}{span}{_md(who)}."]
    return lines


def unique_names(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """The points' names, one per row, made unique: a repeated name gets `` [point N]``."""
    names = [str(row.get("name", "")) or f"point {row['point']}" for row in rows]
    seen: set[str] = set()
    repeated = {n for n in names if names.count(n) > 1}
    out: list[str] = []
    for name, row in zip(names, rows, strict=True):
        candidate = f"{name} [point {row['point']}]" if name in repeated else name
        while candidate in seen:
            candidate += "'"
        seen.add(candidate)
        out.append(candidate)
    return out


def input_columns(rows: Sequence[Mapping[str, Any]], axes: Sequence[Axis] = ()) -> list[str]:
    """The input columns: the axes' names, or, without axes, the rows' columns that are no metric nor bookkeeping."""
    if axes:
        return [axis.name for axis in axes]
    skip = set(_BOOKKEEPING) | set(METRIC_NAMES)
    return [key for key in (rows[0] if rows else {}) if key not in skip]


def _verdicts(
    rows: Sequence[Mapping[str, Any]], gates: Sequence[Gate], failures: Sequence[Failure]
) -> list[tuple[str, list[Failure]]]:
    """Per row: ``"error"``, ``"failure"``, ``"skipped"`` or ``"passed"``, and its failures."""
    by_point: dict[int, list[Failure]] = {}
    for failure in failures:
        by_point.setdefault(failure.point, []).append(failure)
    verdicts = []
    for row in rows:
        own = by_point.get(int(row["point"]), [])
        judged = not gates or any(gate.applies(row) for gate in gates)
        if not judged:
            verdict = "skipped"
        elif row.get("status") != "ok" and (own or not gates):
            verdict = "error"
        elif own:
            verdict = "failure"
        else:
            verdict = "passed"
        verdicts.append((verdict, own))
    return verdicts


def junit_xml(
    rows: Sequence[Mapping[str, Any]],
    gates: Sequence[Gate],
    failures: Sequence[Failure],
    suite_name: str,
    *,
    prediction: PredictionReport | None = None,
) -> bytes:
    """The JUnit XML report of a sweep (UTF-8, with declaration): one test case per row.

    Parameters
    ----------
    rows : sequence of mapping
        The table's rows (``point``, ``name``, inputs, ``status``, ``reason``, ``wall_time`` [s], metrics).
    gates : sequence of Gate
        The gates given (``--fail-if``); none: a point passes when it finished.
    failures : sequence of Failure
        :func:`~cosim.sweep.gates.evaluate` of ``gates`` on ``rows``.
    suite_name : str
        The name of the test suite (and of the report), e.g. the output folder's name.
    prediction : PredictionReport, optional
        A ``--predict`` sweep: each case's output also has the prediction and its comparison.
    """
    verdicts = _verdicts(rows, gates, failures)
    count = {kind: sum(1 for v, _ in verdicts if v == kind) for kind in ("error", "failure", "skipped")}
    total = _seconds(sum(_time(row) for row in rows))
    suite_attrs = {"tests": str(len(rows)), "failures": str(count["failure"]), "errors": str(count["error"])}
    root = ET.Element("testsuites", {"name": _text(suite_name), **suite_attrs, "time": total})
    suite = ET.SubElement(
        root, "testsuite", {"name": _text(suite_name), **suite_attrs, "skipped": str(count["skipped"]), "time": total}
    )
    if gates:
        properties = ET.SubElement(suite, "properties")
        for gate in gates:
            ET.SubElement(properties, "property", {"name": "fail-if", "value": _text(gate.text)})
    columns = input_columns(rows)
    for row, name, (verdict, own) in zip(rows, unique_names(rows), verdicts, strict=True):
        case = ET.SubElement(
            suite, "testcase", {"name": _text(name), "classname": CLASSNAME, "time": _seconds(_time(row))}
        )
        status, reason = str(row.get("status", "")), _text(str(row.get("reason", "") or ""))
        lines = [_text(str(f)) for f in own]
        if verdict == "error":
            message = f"{status}: {reason}" if reason else status
            ET.SubElement(case, "error", {"message": message, "type": status}).text = "\n".join([message, *lines])
        elif verdict == "failure":
            message = "; ".join(_text(f.message) for f in own)
            ET.SubElement(case, "failure", {"message": message, "type": "fail-if"}).text = "\n".join(lines)
        elif verdict == "skipped":
            note = f"not judged: no --fail-if applies to it ({status}{': ' + reason if reason else ''})"
            ET.SubElement(case, "skipped", {"message": note})
        out = [f"{key} = {_cell(row.get(key))}" for key in (*columns, "status", "reason", "digest")]
        out += [f"{key} = {_cell(row[key])}" for key in METRIC_NAMES if row.get(key) is not None]
        if prediction is not None:
            out += [f"{key} = {_cell(row[key])}" for key in PREDICTED_COLUMNS if row.get(key) not in (None, "")]
            out.append(_prediction_said(prediction.judge(row), prediction.factor))
        ET.SubElement(case, "system-out").text = _text("\n".join(out))
    ET.indent(root)
    return ET.tostring(root, encoding="utf-8", xml_declaration=True) + b"\n"


def markdown_summary(
    rows: Sequence[Mapping[str, Any]],
    axes: Sequence[Axis],
    gates: Sequence[Gate],
    failures: Sequence[Failure],
    figures: Sequence[Path],
    title: str,
    relative_to: Path,
    *,
    metrics: Sequence[str] = (),
    max_rows: int = 200,
    prediction: PredictionReport | None = None,
) -> str:
    """The sweep's summary in Markdown (GitHub's flavour): counts, gates, points (failures first), figures.

    Parameters
    ----------
    rows, gates, failures
        As for :func:`junit_xml`.
    axes : sequence of Axis
        The study's axes: the table's input columns (without axes, the rows' columns that are no metric).
    figures : sequence of Path
        PNG files to show, linked relative to ``relative_to`` (the folder the summary is written to).
        Such links resolve next to the file, or in an uploaded artifact; ``$GITHUB_STEP_SUMMARY`` has
        no files to link to (pass no figures for it).
    title : str
        The heading.
    metrics : sequence of str
        Metrics to show besides those the gates name (e.g. the plotted one).
    max_rows : int
        Most points in the table (failing points first); a line says how many more there are.
    prediction : PredictionReport, optional
        A ``--predict`` sweep: the points' table shows ``predicted.error_rms`` too, and a section
        compares it with the simulation.
    """
    verdicts = _verdicts(rows, gates, failures)
    statuses = [str(row.get("status", "")) for row in rows]
    counts = ", ".join(f"{statuses.count(s)} {s}" for s in STATUSES if statuses.count(s) or s != "rejected")
    lines = [f"# {_md(title)}", "", f"**{len(rows)} points**: {counts}."]
    broken = sum(1 for v, _ in verdicts if v in ("error", "failure"))
    if gates:
        verdict = "**all gates hold**" if not failures else f"**{broken} of {len(rows)} points fail**"
        lines += ["", f"Gates (`--fail-if`): {verdict}.", "", "| gate | points judged | points failing | |"]
        lines.append("| --- | ---: | ---: | --- |")
        for gate in gates:
            judged = sum(1 for row in rows if gate.applies(row))
            failed = len({f.point for f in failures if f.gate == gate.text})
            lines.append(f"| `{_code(gate.text)}` | {judged} | {failed} | {'holds' if not failed else '**fails**'} |")
    else:
        lines += ["", "No gates (`--fail-if`)." + (f" {broken} points did not finish." if broken else "")]

    shown = list(dict.fromkeys([*(g.metric for g in gates if g.metric != "status"), *metrics]))
    if prediction is not None:
        shown.append("predicted.error_rms")
    inputs = input_columns(rows, axes)
    order = sorted(range(len(rows)), key=lambda i: (verdicts[i][0] not in ("error", "failure"), i))
    header = ["point", *inputs, "status", "verdict", *shown, "reason"]
    lines += ["", "## Points" + (" (failing first)" if gates else ""), ""]
    lines += ["| " + " | ".join(_md(h) for h in header) + " |", "|" + " --- |" * len(header)]
    names = unique_names(rows)
    for i in order[:max_rows]:
        row, (verdict, own) = rows[i], verdicts[i]
        said = "; ".join(f.message for f in own) if own else ""
        cells = [
            names[i],
            *(_cell(row.get(c)) for c in inputs),
            str(row.get("status", "")),
            f"**{verdict}**: {said}" if verdict in ("error", "failure") and said else _SAID.get(verdict, verdict),
            *(_cell(row.get(m)) for m in shown),
            _clip(str(row.get("reason", "") or "")),
        ]
        lines.append("| " + " | ".join(_md(c) for c in cells) + " |")
    if len(rows) > max_rows:
        lines += ["", f"… and {len(rows) - max_rows} more points: see the table."]
    if prediction is not None:
        lines += _prediction_section(rows, names, prediction)
    if figures:
        lines += ["", "## Figures", ""]
        for path in figures:
            link = quote(Path(os.path.relpath(path, relative_to)).as_posix())
            lines += [f"![{_md(path.stem)}]({link})", ""]
    return "\n".join(lines).rstrip("\n") + "\n"


def append_step_summary(text: str) -> bool:
    """Append ``text`` to the file ``$GITHUB_STEP_SUMMARY`` names; True if it did.

    Does nothing (False) when the variable is unset or empty; a file that cannot be written is a
    one warning line on stderr (False), not an error: the summary is a courtesy, the gate is the exit status.
    """
    target = os.environ.get(SUMMARY_VARIABLE, "")
    if not target:
        return False
    try:
        with open(target, "a", encoding="utf-8") as summary:
            summary.write(text if text.endswith("\n") else text + "\n")
    except OSError as error:
        with contextlib.suppress(OSError, ValueError):
            print(
                f"cosim sweep: warning: {SUMMARY_VARIABLE}={target}: cannot append the summary: "
                f"{error.strerror or error}",
                file=sys.stderr,
                flush=True,
            )
        return False
    return True


def _time(row: Mapping[str, Any]) -> float:
    value = row.get("wall_time")
    return float(value) if is_number(value) and math.isfinite(value) and value > 0 else 0.0


def _seconds(value: float) -> str:
    """Seconds as Jenkins' schema takes them: a plain decimal with at most three decimals (ms), no exponent."""
    return f"{value:.3f}"


def _text(value: str) -> str:
    """``value`` without the characters XML 1.0 cannot hold."""
    return _NOT_XML.sub("\ufffd", value)


def _cell(value: object) -> str:
    if value is None:
        return "—"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def _clip(text: str, chars: int = _REASON_CHARS) -> str:
    return text if len(text) <= chars else text[: chars - 1] + "…"


def _md(text: str) -> str:
    """``text`` for a Markdown table cell: one line, pipes escaped, no HTML."""
    one = " ".join(_CONTROL.sub("", text).split())
    return one.replace("\\", "\\\\").replace("|", "\\|").replace("<", "&lt;").replace(">", "&gt;")


def _code(text: str) -> str:
    """``text`` inside backticks in a table cell (pipes still escaped)."""
    return " ".join(text.split()).replace("|", "\\|").replace("`", "'")
