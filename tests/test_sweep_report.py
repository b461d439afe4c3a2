"""``cosim sweep``'s reporting: ``--fail-if`` gates, JUnit XML, the Markdown summary, the figures, the CI examples.

Pure Python on hand-made rows (no FMU is built or run).  The JUnit file is validated with xmlschema
against ``tests/data/junit-jenkins.xsd`` (written for this project from the format's description, see
its header) and, when ``COSIM_JUNIT_XSD`` names one, against that schema too (e.g. the Jenkins xunit
plugin's ``junit-10.xsd``).
"""

from __future__ import annotations

import math
import os
import re
import shlex
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import pytest
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Rectangle

from cosim.errors import ConfigError
from cosim.mk_metrics import METRIC_NAMES
from cosim.sweep.axes import Axis, log_spaced
from cosim.sweep.figures import FAILED_COLOUR, build_figures, draw_figures
from cosim.sweep.gates import OPERATORS, evaluate, parse_gate
from cosim.sweep.report import CLASSNAME, SUMMARY_VARIABLE, append_step_summary, junit_xml, markdown_summary

DATA = Path(__file__).parent / "data"
DOCS = Path(__file__).parent.parent / "docs" / "ci"
PNG = b"\x89PNG\r\n\x1a\n"
INPUTS = ("controller.Ts", "controller.encoder_counts", "trajectory", "exchange", "plant.mc")
TS = (0.002, 0.005, 0.01, 0.02, 0.04)


def row(point: int, name: str | None = None, status: str = "ok", reason: str = "", **values: Any) -> dict[str, Any]:
    """A table row: every metric None unless given (``error_rms=...``), inputs as given (``Ts=`` for controller.Ts)."""
    inputs = {("controller.Ts" if k == "Ts" else k): v for k, v in values.items() if k not in METRIC_NAMES}
    out: dict[str, Any] = {"point": point, "name": name or f"point {point}", **inputs}
    out.update({"status": status, "reason": reason, "wall_time": 0.25 + point, "digest": f"d{point}"})
    out.update({m: values.get(m) for m in METRIC_NAMES})
    return out


def gate(text: str):  # type: ignore[no-untyped-def]
    return parse_gate(text, METRIC_NAMES, INPUTS)


def ts_rows() -> list[dict[str, Any]]:
    """A period sweep: error grows with Ts; Ts = 0.04 crashed."""
    rows = [row(i, f"controller.Ts={t}", Ts=t, trajectory="circle", error_rms=t**2 * 50) for i, t in enumerate(TS[:4])]
    rows.append(row(4, "controller.Ts=0.04", "crashed", "worker died: signal 11", Ts=0.04, trajectory="circle"))
    return rows


# --------------------------------------------------------------------------------------------------- gates


@pytest.mark.parametrize(
    ("op", "failing"),
    [("<", {0}), ("<=", {0, 1}), (">", {2}), (">=", {1, 2}), ("==", {1}), ("!=", {0, 2})],
)
def test_every_operator_fails_the_points_it_should(op: str, failing: set[int]) -> None:
    rows = [row(i, error_rms=v) for i, v in enumerate((0.04, 0.05, 0.06))]
    g = gate(f"error_rms{op}0.05")
    assert (g.metric, g.op, g.bound, g.when) == ("error_rms", op, 0.05, ())
    assert {f.point for f in evaluate([g], rows)} == failing


def test_operators_are_the_documented_six() -> None:
    assert set(OPERATORS) == {"<", "<=", ">", ">=", "==", "!="}


def test_a_gate_with_conditions_parses_with_spaces() -> None:
    g = gate("  error_rms_window > 1e-3 when controller.Ts<=0.02 and trajectory==circle ")
    assert (g.metric, g.op, g.bound) == ("error_rms_window", ">", 1e-3)
    assert [(c.column, c.op, c.value) for c in g.when] == [
        ("controller.Ts", "<=", 0.02),
        ("trajectory", "==", "circle"),
    ]
    assert g.text == "error_rms_window > 1e-3 when controller.Ts<=0.02 and trajectory==circle"


@pytest.mark.parametrize(
    ("condition", "judged"),
    [
        ("controller.Ts<0.01", {0, 1}),
        ("controller.Ts<=0.01", {0, 1, 2}),
        ("controller.Ts>0.01", {3, 4}),
        ("controller.Ts>=0.01", {2, 3, 4}),
        ("controller.Ts==0.01", {2}),
        ("controller.Ts!=0.01", {0, 1, 3, 4}),
        ("exchange==jacobi", {0, 2, 4}),
        ("exchange!=jacobi", {1, 3}),
        ("controller.encoder_counts==256", {1, 3}),
    ],
)
def test_conditions_choose_the_points_judged(condition: str, judged: set[int]) -> None:
    # every point fails the metric bound, so the failures are exactly the points judged
    rows = [
        row(
            i,
            Ts=t,
            exchange=("jacobi", "gauss-seidel")[i % 2],
            error_rms=1.0,
            **{"controller.encoder_counts": 256 * (i % 2)},
        )
        for i, t in enumerate(TS)
    ]
    g = gate(f"error_rms>0.5 when {condition}")
    assert {f.point for f in evaluate([g], rows)} == judged


def test_known_failing_and_passing_sweeps() -> None:
    rows = ts_rows()[:4]  # error_rms = 50 Ts²: 2e-4, 1.25e-3, 5e-3, 0.02
    assert evaluate([gate("error_rms>0.05")], rows) == []
    failures = evaluate([gate("error_rms>0.004")], rows)
    assert [(f.point, f.name) for f in failures] == [(2, "controller.Ts=0.01"), (3, "controller.Ts=0.02")]
    first = failures[0]
    assert (first.metric, first.op, first.bound, first.gate, first.reason) == (
        "error_rms",
        ">",
        0.004,
        "error_rms>0.004",
        "",
    )
    assert first.value == pytest.approx(5e-3, rel=1e-12)  # 50 * 0.01**2 in floating point
    assert first.message == "error_rms = 0.005 > 0.004"
    assert str(first) == "controller.Ts=0.01: error_rms = 0.005 > 0.004 (--fail-if 'error_rms>0.004')"


def test_a_point_without_a_value_fails_with_its_reason() -> None:
    failures = evaluate([gate("error_rms>0.05")], ts_rows())
    assert len(failures) == 1
    (crashed,) = failures
    assert (crashed.point, crashed.value) == (4, None)
    assert crashed.reason == "no value: crashed: worker died: signal 11"
    assert crashed.message == "error_rms: no value: crashed: worker died: signal 11"


def test_a_finished_point_without_the_metric_fails_too() -> None:
    rows = [row(0, error_rms=0.01)]  # error_rms_window None: no --window
    (failure,) = evaluate([gate("error_rms_window>0.05")], rows)
    assert failure.reason == "no value"
    del rows[0]["error_rms_window"]
    (failure,) = evaluate([gate("error_rms_window>0.05")], rows)
    assert failure.reason == "no value (not in the table)"


def test_an_unfinished_point_fails_whatever_its_value() -> None:
    rows = [row(0, "diverged", "failed", "diverged at t = 3 s", error_rms=0.001)]
    (failure,) = evaluate([gate("error_rms>0.05")], rows)
    assert failure.value == 0.001
    assert failure.reason.startswith("failed: diverged at t = 3 s")


def test_rows_that_the_condition_excludes_are_not_judged() -> None:
    rows = ts_rows()
    rows[3]["error_rms"] = 99.0  # Ts = 0.02: judged, fails
    # Ts = 0.04 crashed but is excluded: not judged, so not failed
    failures = evaluate([gate("error_rms>0.05 when controller.Ts<=0.02")], rows)
    assert [f.point for f in failures] == [3]


def test_a_status_gate_compares_the_status() -> None:
    failures = evaluate([gate("status!=ok")], ts_rows())
    assert [(f.point, f.value, f.bound) for f in failures] == [(4, "crashed", "ok")]
    assert evaluate([gate("status==timeout")], ts_rows()) == []


def test_failures_come_point_by_point_gate_by_gate() -> None:
    gates = [gate("error_rms>0.004"), gate("status!=ok")]
    assert [(f.point, f.gate) for f in evaluate(gates, ts_rows())] == [
        (2, "error_rms>0.004"),
        (3, "error_rms>0.004"),
        (4, "error_rms>0.004"),
        (4, "status!=ok"),
    ]


@pytest.mark.parametrize(
    ("text", "said"),
    [
        ("", "empty --fail-if"),
        ("   ", "empty --fail-if"),
        ("eror_rms>0.05", "unknown metric 'eror_rms' (did you mean error_rms?): use one of status, error_rms,"),
        ("error_rms>0.05 when Ts<0.01", "unknown input 'Ts' (did you mean controller.Ts?): use one of controller.Ts,"),
        ("error_rms>0.05 when controller.dt<0.01", "unknown input 'controller.dt'"),
        ("error_rms=0.05", "bad operator '=' in 'error_rms=0.05': use one of < <= > >= == !="),
        ("error_rms=>0.05", "bad operator '=>'"),
        ("error_rms=<0.05", "bad operator '=<'"),
        ("error_rms<>0.05", "bad operator '<>'"),
        ("error_rms>>0.05", "bad operator '>>'"),
        ("error_rms ~ 0.05", "bad operator '~'"),
        ("error_rms 0.05", "no comparison in 'error_rms 0.05'"),
        ("error_rms>0.05m", "malformed number '0.05m' after error_rms>"),
        ("error_rms>nan", "malformed number 'nan'"),
        ("error_rms>1e", "malformed number '1e'"),
        ("error_rms>", "no value after error_rms>"),
        ("error_rms>0.05 0.1", "malformed value '0.05 0.1'"),
        ("error_rms>0.05 when", "'when' needs a condition"),
        ("error_rms>0.05 when controller.Ts<0.01 and", "'and' needs a condition"),
        ("error_rms>0.05 when controller.Ts<0.01m", "malformed number '0.01m' after controller.Ts<"),
        ("error_rms>0.05 when trajectory<circle", "< compares numbers; a name such as 'circle' takes == or !="),
        (">0.05", "no name before '>0.05'"),
        ("status>ok", "status is compared by == or !=, not >"),
        ("status!=okay", "unknown status 'okay' (did you mean ok?): use one of ok, failed, rejected, crashed, timeout"),
        ("status!=0", "unknown status '0'"),
    ],
)
def test_bad_gates_say_what_is_wrong_in_one_line(text: str, said: str) -> None:
    with pytest.raises(ConfigError) as caught:
        gate(text)
    message = str(caught.value)
    assert said in message
    assert "\n" not in message


def test_an_unknown_metric_lists_every_metric_once() -> None:
    with pytest.raises(ConfigError) as caught:
        parse_gate("nothing>1", [*METRIC_NAMES, "status"], INPUTS)  # as the command passes them
    listed = str(caught.value).split("use one of ")[1].split(", ")
    assert listed == ["status", *METRIC_NAMES]


def test_an_ordering_condition_on_a_name_column_is_refused_when_judged() -> None:
    rows = [row(0, exchange="jacobi", error_rms=1.0)]
    with pytest.raises(ConfigError, match="exchange is 'jacobi' in point 0, not a number"):
        evaluate([gate("error_rms>0.5 when exchange<1")], rows)


# --------------------------------------------------------------------------------------------------- JUnit


def _schemas() -> list[Path]:
    extra = os.environ.get("COSIM_JUNIT_XSD")
    return [DATA / "junit-jenkins.xsd", *([Path(extra)] if extra else [])]


@pytest.fixture(params=_schemas(), ids=lambda p: p.name)
def schema(request: pytest.FixtureRequest) -> Any:
    xmlschema = pytest.importorskip("xmlschema")
    return xmlschema.XMLSchema(str(request.param))


def mixed_rows() -> list[dict[str, Any]]:
    """Two passing, one gate failure, one crash, one timeout, one excluded; two share a name."""
    return [
        row(0, "Ts=0.002", Ts=0.002, error_rms=0.001),
        row(1, "Ts=0.002", Ts=0.002, error_rms=0.002),  # the same name as point 0
        row(2, "Ts=0.01", Ts=0.01, error_rms=0.07),
        row(3, "Ts=0.02", "crashed", "worker died: signal 11 \x00\x1b[0m", Ts=0.02),
        row(4, "Ts=0.02 b", "timeout", "ran past --point-timeout 60 s", Ts=0.02),
        row(5, "Ts=0.04", Ts=0.04, error_rms=0.5),  # excluded by the condition
    ]


GATES = ("error_rms>0.05 when controller.Ts<=0.02",)


def test_junit_validates_and_counts_agree(schema: Any) -> None:
    rows, gates = mixed_rows(), [gate(g) for g in GATES]
    data = junit_xml(rows, gates, evaluate(gates, rows), "sweep")
    schema.validate(data.decode())
    root = ET.fromstring(data)
    suite = root.find("testsuite")
    assert suite is not None
    cases = suite.findall("testcase")
    assert len(cases) == len(rows)
    kinds = [next((c.tag for c in case if c.tag in ("failure", "error", "skipped")), "passed") for case in cases]
    assert kinds == ["passed", "passed", "failure", "error", "error", "skipped"]
    for element in (root, suite):
        assert element.get("tests") == "6"
        assert element.get("failures") == str(kinds.count("failure")) == "1"
        assert element.get("errors") == str(kinds.count("error")) == "2"
        assert element.get("time") == f"{sum(r['wall_time'] for r in rows):.3f}"
    assert suite.get("skipped") == "1"
    assert [p.get("value") for p in suite.iter("property")] == list(GATES)


@pytest.mark.parametrize(
    ("change", "where"),
    [
        (lambda r: r.find("testsuite/testcase").attrib.pop("name"), "name"),
        (lambda r: r.find("testsuite/testcase").set("time", "0.250000"), "0.250000"),
        (lambda r: r.find("testsuite/testcase").set("time", "2.5e-1"), "2.5e-1"),
        (lambda r: r.set("skipped", "1"), "skipped"),
        (lambda r: r.find("testsuite").set("tests", "six"), "six"),
        (
            lambda r: (
                r.find("testsuite/testcase").insert(0, ET.Element("system-out"))
                or r.find("testsuite/testcase").append(ET.Element("failure"))
            ),
            "failure",
        ),
    ],
)
def test_the_schema_refuses_malformed_reports(change: Any, where: str) -> None:
    # tests/data's schema only: it is stricter than some copies of Jenkins' (which take times and counts as text)
    schema = pytest.importorskip("xmlschema").XMLSchema(str(DATA / "junit-jenkins.xsd"))
    root = ET.fromstring(junit_xml(mixed_rows(), [], [], "sweep"))
    change(root)
    assert not schema.is_valid(ET.tostring(root, encoding="unicode"))
    with pytest.raises(Exception, match=re.escape(where)):
        schema.validate(ET.tostring(root, encoding="unicode"))


def test_junit_names_are_unique_and_the_class_stable() -> None:
    rows = mixed_rows()
    root = ET.fromstring(junit_xml(rows, [], [], "sweep"))
    names = [case.get("name") for case in root.iter("testcase")]
    assert len(set(names)) == len(rows)
    assert names[:3] == ["Ts=0.002 [point 0]", "Ts=0.002 [point 1]", "Ts=0.01"]
    assert {case.get("classname") for case in root.iter("testcase")} == {CLASSNAME}
    assert [case.get("time") for case in root.iter("testcase")] == [f"{r['wall_time']:.3f}" for r in rows]


def test_junit_failure_carries_metric_value_and_bound() -> None:
    rows, gates = mixed_rows(), [gate(g) for g in GATES]
    root = ET.fromstring(junit_xml(rows, gates, evaluate(gates, rows), "sweep"))
    (failure,) = root.iter("failure")
    assert failure.get("message") == "error_rms = 0.07 > 0.05"
    assert failure.get("type") == "fail-if"
    assert "--fail-if 'error_rms>0.05 when controller.Ts<=0.02'" in (failure.text or "")
    crash, timeout = root.iter("error")
    assert crash.get("type") == "crashed"
    assert crash.get("message", "").startswith("crashed: worker died: signal 11")
    assert "error_rms: no value: crashed" in (crash.text or "")
    assert timeout.get("message") == "timeout: ran past --point-timeout 60 s"


def test_junit_without_gates_reports_points_that_did_not_finish_as_errors(schema: Any) -> None:
    rows = mixed_rows()
    data = junit_xml(rows, [], [], "sweep")
    schema.validate(data.decode())
    root = ET.fromstring(data)
    assert [case.find("error") is not None for case in root.iter("testcase")] == [
        False,
        False,
        False,
        True,
        True,
        False,
    ]
    assert root.find("testsuite/properties") is None
    assert root.get("failures") == "0"


def test_junit_keeps_only_characters_xml_can_hold() -> None:
    rows = mixed_rows()
    data = junit_xml(rows, [], [], "sweep")
    assert b"\x00" not in data
    assert b"\x1b" not in data
    root = ET.fromstring(data)  # parses: nothing XML 1.0 refuses
    assert "worker died: signal 11" in (next(root.iter("error")).get("message") or "")


def test_junit_system_out_lists_inputs_and_metrics_with_values() -> None:
    root = ET.fromstring(junit_xml(mixed_rows(), [], [], "sweep"))
    out = next(root.iter("system-out")).text or ""
    assert "controller.Ts = 0.002" in out.splitlines()
    assert "error_rms = 0.001" in out.splitlines()
    assert "error_max" not in out  # None: left out


# ------------------------------------------------------------------------------------------------ summary


def test_summary_lists_failures_first(tmp_path: Path) -> None:
    rows, gates = mixed_rows(), [gate(g) for g in GATES]
    figure = tmp_path / "figures" / "error_rms vs Ts.png"
    text = markdown_summary(
        rows,
        [Axis("controller.Ts", (0.002, 0.01, 0.02, 0.04))],
        gates,
        evaluate(gates, rows),
        [figure],
        "Sweep",
        tmp_path,
    )
    assert text.startswith("# Sweep\n")
    assert "**6 points**: 4 ok, 0 failed, 1 crashed, 1 timeout." in text
    assert "| `error_rms>0.05 when controller.Ts&lt;=0.02` | 5 | 3 | **fails** |" in text.replace("<=", "&lt;=")
    table = [line for line in text.splitlines() if line.startswith("| Ts=")]
    assert [line.split("|")[1].strip() for line in table] == [
        "Ts=0.01",
        "Ts=0.02",
        "Ts=0.02 b",
        "Ts=0.002 [point 0]",
        "Ts=0.002 [point 1]",
        "Ts=0.04",
    ]
    assert "**failure**: error_rms = 0.07 &gt; 0.05" in table[0]
    assert "| crashed | **error**: error_rms: no value: crashed: worker died: signal 11 [0m |" in table[1]  # no ESC
    assert "| ok | not judged | 0.5 |" in table[5]
    assert "![error_rms vs Ts](figures/error_rms%20vs%20Ts.png)" in text


def test_summary_when_gates_hold_and_cells_are_escaped(tmp_path: Path) -> None:
    rows = [row(0, "a|b", error_rms=0.01, exchange="jacobi"), row(1, "c", error_rms=0.02, exchange="gauss-seidel")]
    gates = [gate("error_rms>0.05")]
    text = markdown_summary(rows, [], gates, evaluate(gates, rows), [], "T", tmp_path, metrics=["error_max"])
    assert "**all gates hold**" in text
    assert "| `error_rms>0.05` | 2 | 0 | holds |" in text
    header = next(line for line in text.splitlines() if line.startswith("| point"))
    assert header == "| point | exchange | status | verdict | error_rms | error_max | reason |"
    assert "| a\\|b | jacobi | ok | passed | 0.01 | — |  |" in text
    assert "## Figures" not in text


def test_summary_caps_its_table(tmp_path: Path) -> None:
    rows = [row(i, error_rms=float(i)) for i in range(10)]
    text = markdown_summary(rows, [], [], [], [], "T", tmp_path, max_rows=4)
    assert sum(line.startswith("| point ") for line in text.splitlines()) == 4 + 1  # the header and 4 rows
    assert "… and 6 more points" in text


def test_step_summary_unset_does_nothing(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.delenv(SUMMARY_VARIABLE, raising=False)
    assert append_step_summary("# x") is False
    monkeypatch.setenv(SUMMARY_VARIABLE, "")
    assert append_step_summary("# x") is False
    assert list(tmp_path.iterdir()) == []


def test_step_summary_appends(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    target = tmp_path / "summary.md"
    target.write_text("before\n", encoding="utf-8")
    monkeypatch.setenv(SUMMARY_VARIABLE, str(target))
    assert append_step_summary("# one") is True
    assert append_step_summary("# two ζ\n") is True
    assert target.read_text(encoding="utf-8") == "before\n# one\n# two ζ\n"


def test_step_summary_unwritable_is_a_warning(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv(SUMMARY_VARIABLE, str(tmp_path))  # a folder: cannot be opened to append
    assert append_step_summary("# x") is False
    err = capsys.readouterr().err
    assert err.count("\n") == 1  # one line
    assert err.startswith(f"cosim sweep: warning: {SUMMARY_VARIABLE}=")
    assert "cannot append the summary" in err


# ------------------------------------------------------------------------------------------------ figures


def _red_crosses(fig: Figure) -> list[Line2D]:
    return [
        line
        for ax in fig.axes
        for line in ax.get_lines()
        if line.get_marker() == "x" and line.get_color() == FAILED_COLOUR
    ]


def _legend_texts(fig: Figure) -> list[str]:
    return [t.get_text() for ax in fig.axes if ax.get_legend() for t in ax.get_legend().get_texts()]


def _assert_pngs(paths: list[Path], count: int) -> None:
    assert len(paths) == count
    for path in paths:
        assert path.read_bytes()[:8] == PNG


def test_one_axis_draws_the_metric_and_marks_the_crash(tmp_path: Path) -> None:
    rows, axes = ts_rows(), [Axis("controller.Ts", TS)]
    _assert_pngs(draw_figures(rows, axes, "error_rms", tmp_path), 1)
    ((stem, fig),) = build_figures(rows, axes, "error_rms")
    assert stem == "error_rms-vs-controller.Ts"
    (cross,) = _red_crosses(fig)
    assert list(cross.get_xdata()) == [0.04]  # at the crashed point's Ts, on the top edge
    assert "no value: controller.Ts=0.04 (crashed)" in _legend_texts(fig)
    ax = fig.axes[0]
    assert ax.get_xscale() == "log"  # 2, 5, 10, 20, 40 ms: log-spaced
    line = next(line for line in ax.get_lines() if line.get_marker() == "o")
    assert list(line.get_xdata()) == list(TS[:4])


def test_a_point_that_did_not_finish_is_drawn_at_its_value(tmp_path: Path) -> None:
    rows = ts_rows()
    rows[2].update(status="failed", reason="diverged")
    ((_, fig),) = build_figures(rows, [Axis("controller.Ts", TS)], "error_rms")
    crosses = {tuple(c.get_xdata()): list(c.get_ydata()) for c in _red_crosses(fig)}
    assert crosses[(0.01,)] == [rows[2]["error_rms"]]
    assert "not finished: controller.Ts=0.01 (failed)" in _legend_texts(fig)


@pytest.mark.parametrize(
    ("values", "log", "scale"),
    [
        ((1.0, 2.0, 3.0, 4.0), False, "linear"),
        ((1.0, 2.0, 3.0, 4.0), True, "log"),
        ((0.001, 0.01, 0.1, 1.0), False, "log"),
    ],
)
def test_log_x_where_the_axis_says_or_its_values_are_log_spaced(
    values: tuple[float, ...], log: bool, scale: str
) -> None:
    rows = [row(i, x=v, error_rms=1.0 + i) for i, v in enumerate(values)]
    ((_, fig),) = build_figures(rows, [Axis("x", values, log=log)], "error_rms")
    assert fig.axes[0].get_xscale() == scale
    assert fig.axes[0].get_yscale() == "linear"  # 1 to 4: less than two decades


def test_log_y_where_the_metric_spans_more_than_two_decades() -> None:
    rows = [row(i, x=float(i), error_rms=10.0 ** (-i)) for i in range(4)]
    ((_, fig),) = build_figures(rows, [Axis("x", (0.0, 1.0, 2.0, 3.0))], "error_rms")
    assert fig.axes[0].get_yscale() == "log"


@pytest.mark.parametrize(
    ("values", "expected"),
    [
        ((0.002, 0.005, 0.01, 0.02, 0.04), True),
        ((1, 10, 100, 1000), True),
        ((1e-3, 1e-1), True),
        ((1e-3, 1e-2), False),
        ((1, 2, 3, 4), False),
        ((0, 1, 10, 100), False),
        ((0.01, 0.02, 0.03), False),
        (("a", "b"), False),
        ((1.0,), False),
    ],
)
def test_log_spaced(values: tuple[Any, ...], expected: bool) -> None:
    assert log_spaced(values) is expected


def test_two_axes_draw_lines_and_a_heat_map_with_the_failed_cell(tmp_path: Path) -> None:
    counts = (0, 256, 1024)
    rows = [
        row(len(counts) * i + j, f"Ts={t} n={n}", Ts=t, error_rms=t * (1 + n), **{"controller.encoder_counts": n})
        for i, t in enumerate(TS)
        for j, n in enumerate(counts)
    ]
    crashed = rows[-2]  # Ts = 0.04, 256 counts
    crashed.update(status="timeout", reason="ran past --point-timeout", error_rms=None)
    axes = [Axis("controller.Ts", TS), Axis("controller.encoder_counts", counts)]
    _assert_pngs(draw_figures(rows, axes, "error_rms", tmp_path), 2)
    (lines_stem, lines), (map_stem, heat) = build_figures(rows, axes, "error_rms")
    assert lines_stem == "error_rms-vs-controller.Ts-by-controller.encoder_counts"
    assert map_stem == "error_rms-map-controller.Ts-controller.encoder_counts"
    texts = _legend_texts(lines)
    assert [t for t in texts if t.startswith("controller.encoder_counts")] == [
        f"controller.encoder_counts = {n}" for n in counts
    ]
    assert "no value: Ts=0.04 n=256 (timeout)" in texts
    ax = heat.axes[0]
    hatched = [p for p in ax.patches if isinstance(p, Rectangle) and p.get_hatch() == "xx"]
    assert [p.get_xy() for p in hatched] == [(4 - 0.5, 1 - 0.5)]  # column Ts = 0.04, line 256 counts
    assert "timeout" in [t.get_text() for t in ax.texts]
    assert _legend_texts(heat) == ["not finished or no value: Ts=0.04 n=256 (timeout)"]
    image = ax.get_images()[0].get_array()
    assert image.shape == (3, 5)
    assert bool(image.mask[1, 4])  # no colour for the timed-out cell
    assert not bool(image.mask[0, 4])


def test_a_categorical_axis_keeps_its_order_and_marks_the_failed_category(tmp_path: Path) -> None:
    names = ("jacobi", "gauss-seidel", "other")
    rows = [row(i, f"exchange={x}", exchange=x, error_rms=0.1 * (i + 1)) for i, x in enumerate(names)]
    rows[1].update(status="rejected", reason="refused", error_rms=None)
    axes = [Axis("exchange", names)]
    _assert_pngs(draw_figures(rows, axes, "error_rms", tmp_path), 1)
    ((_, fig),) = build_figures(rows, axes, "error_rms")
    ax = fig.axes[0]
    assert [t.get_text() for t in ax.get_xticklabels()] == list(names)
    (cross,) = _red_crosses(fig)
    assert list(cross.get_xdata()) == [1.0]  # the position of gauss-seidel


def test_zip_axes_count_once_and_a_third_axis_makes_one_figure_per_value() -> None:
    rows = [
        row(len(TS) * k + i, Ts=t, dt=t / 2, trajectory=traj, counts=n, error_rms=t + n)
        for k, (traj, n) in enumerate((("circle", 0), ("circle", 256), ("lissajous", 0), ("lissajous", 256)))
        for i, t in enumerate(TS)
    ]
    axes = [
        Axis("controller.Ts", TS, kind="zip"),
        Axis("dt", tuple(t / 2 for t in TS), kind="zip"),
        Axis("counts", (0, 256)),
        Axis("trajectory", ("circle", "lissajous")),
    ]
    figures = build_figures(rows, axes, "error_rms")
    assert [stem for stem, _ in figures] == [
        "error_rms-vs-controller.Ts-by-counts-1",
        "error_rms-map-controller.Ts-counts-1",
        "error_rms-vs-controller.Ts-by-counts-2",
        "error_rms-map-controller.Ts-counts-2",
    ]
    first = figures[0][1].axes[0]
    assert first.get_xlabel() == "controller.Ts (with dt)"
    assert first.get_title() == "error_rms against controller.Ts, trajectory = circle"


def test_random_draws_draw_a_histogram_a_scatter_and_the_indices(tmp_path: Path) -> None:
    rows = [
        row(
            i,
            f"draw {i}",
            **{"plant.mc": 0.9 + 0.002 * i, "plant.m": 2.0 + (i * 7 % 10) / 10},
            error_rms=0.01 + 1e-4 * i,
        )
        for i in range(100)
    ]
    for i in (10, 20, 30, 40):
        rows[i].update(status="crashed", reason="signal 11", error_rms=None)
    axes = [Axis("plant.mc", (), kind="random"), Axis("plant.m", (), kind="random")]
    sobol = {
        "method": "sobol",
        "metric": "error_rms",
        "parameters": ["plant.mc", "plant.m"],
        "S1": [0.97, 0.01],
        "ST": [0.99, 0.02],
        "S1_conf": [0.05, 0.02],
        "ST_conf": [0.04, 0.01],
    }
    _assert_pngs(draw_figures(rows, axes, "error_rms", tmp_path, sobol), 3)
    (h_stem, histogram), (s_stem, scatter), (i_stem, indices) = build_figures(rows, axes, "error_rms", sobol)
    assert (h_stem, s_stem, i_stem) == ("error_rms-histogram", "error_rms-scatter", "sensitivity-sobol-error_rms")
    assert "96 points" in _legend_texts(histogram)
    assert "not in the histogram: not finished or no value: 4 points (crashed)" in _legend_texts(histogram)
    crosses = _red_crosses(scatter)
    assert sorted(float(x) for c in crosses for x in c.get_xdata()) == sorted(
        [rows[i]["plant.mc"] for i in (10, 20, 30, 40)] + [rows[i]["plant.m"] for i in (10, 20, 30, 40)]
    )
    bars = [p for p in indices.axes[0].patches if isinstance(p, Rectangle)]
    assert sorted(round(p.get_width(), 12) for p in bars) == sorted([0.97, 0.01, 0.99, 0.02])
    assert indices.axes[0].get_title() == "Sobol' sensitivity indices of error_rms"


def test_morris_indices_are_drawn() -> None:
    rows = [row(i, **{"plant.mc": 1.0 + i / 10}, error_rms=1.0 + i) for i in range(5)]
    morris = {"parameters": ["plant.mc"], "mu_star": [0.5], "sigma": [0.1], "mu_star_conf": [0.05]}
    figures = build_figures(rows, [Axis("plant.mc", (), kind="random")], "error_rms", morris)
    stem, fig = figures[-1]
    assert stem == "sensitivity-morris-error_rms"
    widths = sorted(p.get_width() for p in fig.axes[0].patches if isinstance(p, Rectangle))
    assert widths == [0.1, 0.5]


def test_indices_with_gaps_draw_and_unavailable_ones_do_not() -> None:
    rows = [row(i, **{"a": float(i), "b": 1.0 - i}, error_rms=1.0 + i) for i in range(5)]
    axes = [Axis("a", (), kind="random"), Axis("b", (), kind="random")]
    gaps = {"method": "sobol", "parameters": ["a", "b"], "S1": [0.5, None], "ST": [0.6, 0.1], "S1_conf": [None, None]}
    stem, fig = build_figures(rows, axes, "error_rms", gaps)[-1]
    assert stem == "sensitivity-sobol-error_rms"
    widths = [p.get_width() for p in fig.axes[0].patches if isinstance(p, Rectangle)]
    assert sorted(w for w in widths if not math.isnan(w)) == [0.1, 0.5, 0.6]
    unavailable = {
        "method": "sobol",
        "parameters": ["a", "b"],
        "points": 5,
        "unavailable": "1 of 5 points have no value",
    }
    assert [stem for stem, _ in build_figures(rows, axes, "error_rms", unavailable)] == [
        "error_rms-histogram",
        "error_rms-scatter",
    ]


@pytest.mark.parametrize(
    ("indices", "said"),
    [
        ({"parameters": ["a", "b"], "S1": [0.1], "ST": [0.2, 0.3]}, "S1 has 1 values for 2 parameters"),
        ({"parameters": ["a"], "S1": [0.1]}, "no 'ST'"),
        ({"parameters": [], "mu_star": [], "sigma": []}, "no parameters"),
    ],
)
def test_bad_sensitivity_indices_are_refused(indices: dict[str, Any], said: str) -> None:
    rows = [row(0, **{"a": 1.0}, error_rms=1.0)]
    with pytest.raises(ValueError, match=re.escape(said)):
        build_figures(rows, [Axis("a", (), kind="random")], "error_rms", indices)


def test_no_varying_axis_draws_the_metric_per_point(tmp_path: Path) -> None:
    rows = [row(0, "only", Ts=0.01, error_rms=0.5)]
    _assert_pngs(draw_figures(rows, [Axis("controller.Ts", (0.01,))], "error_rms", tmp_path), 1)


def test_every_point_crashed_still_draws() -> None:
    rows = [row(i, Ts=t, status="crashed", reason="signal 11") for i, t in enumerate(TS)]
    ((_, fig),) = build_figures(rows, [Axis("controller.Ts", TS)], "error_rms")
    (cross,) = _red_crosses(fig)
    assert len(cross.get_xdata()) == len(TS)


@pytest.mark.parametrize(
    ("kwargs", "said"),
    [
        ({"name": "a", "values": (1,), "kind": "grd"}, "unknown kind 'grd'"),
        ({"name": "a", "values": (1,), "kind": "random"}, "a random axis has no values of its own"),
        ({"name": "a", "values": ()}, "a grid axis needs at least one value"),
    ],
)
def test_bad_axes_are_refused(kwargs: dict[str, Any], said: str) -> None:
    with pytest.raises(ConfigError, match=re.escape(said)):
        Axis(**kwargs)


# ----------------------------------------------------------------------------------------- CI examples


def _sweep_command(text: str) -> list[str]:
    """The ``cosim sweep`` command of a workflow file, as words (YAML folding undone by joining lines)."""
    joined = re.sub(r"\n\s+(?=--)", " ", text)  # a folded command: its options on lines of their own
    line = next(line for line in joined.splitlines() if "cosim sweep" in line and not line.lstrip().startswith("#"))
    words = shlex.split(line[line.index("cosim sweep") :])
    return words


@pytest.mark.parametrize(("name", "report_key"), [("github-actions.yml", "report_paths"), ("gitlab-ci.yml", "junit")])
def test_ci_examples_run_a_gate_and_publish_its_junit_file(name: str, report_key: str) -> None:
    text = (DOCS / name).read_text(encoding="utf-8")
    assert "\t" not in text  # YAML forbids tabs in indentation
    words = _sweep_command(text)
    assert words[:2] == ["cosim", "sweep"]
    options = dict(zip(words[2::2], words[3::2], strict=True))
    assert options["--fail-if"] == "error_rms_window>0.01"
    gate(options["--fail-if"])  # a gate this module parses
    assert options["--grid"] == "controller.Ts=0.005,0.01,0.02"
    junit = options["--junit"]
    assert re.search(rf"^\s*{report_key}: {re.escape(junit)}\s*$", text, re.MULTILINE)
    assert "pip install ." in text


def test_ci_examples_are_valid_yaml() -> None:
    yaml = pytest.importorskip("yaml", reason="PyYAML is not a dependency: the structure is checked without it above")
    github = yaml.safe_load((DOCS / "github-actions.yml").read_text(encoding="utf-8"))
    steps = github["jobs"]["sweep"]["steps"]
    assert github.get("on", github.get(True)) is not None  # YAML 1.1 reads the key on as True
    run = next(step["run"] for step in steps if "cosim sweep" in step.get("run", ""))
    junit = shlex.split(run)[shlex.split(run).index("--junit") + 1]
    report = next(step for step in steps if "junit-report" in step.get("uses", ""))
    assert report["with"]["report_paths"] == junit
    assert report["if"] == "${{ !cancelled() }}"
    gitlab = yaml.safe_load((DOCS / "gitlab-ci.yml").read_text(encoding="utf-8"))
    job = gitlab["sweep"]
    command = next(line for line in job["script"] if line.startswith("cosim sweep"))
    assert job["artifacts"]["reports"]["junit"] == shlex.split(command)[shlex.split(command).index("--junit") + 1]
    assert job["artifacts"]["when"] == "always"


def test_zipped_axes_draw_one_line_per_combination_and_a_repeated_value_once(tmp_path: Path) -> None:
    """A zip group with a value repeated (1024 with two estimators): one line per pair, each value once."""
    from cosim.sweep.figures import build_figures

    counts = (0, 1024, 1024)
    estimators = ("backward", "backward", "least_squares")
    axes = [
        Axis("controller.Ts", (0.01, 0.02)),
        Axis("controller.encoder_counts", counts, kind="zip"),
        Axis("controller.velocity_estimator", estimators, kind="zip"),
    ]
    rows = []
    for ts in (0.01, 0.02):
        for c, e in zip(counts, estimators, strict=True):
            rows.append(
                {
                    "point": len(rows),
                    "name": f"p{len(rows)}",
                    "controller.Ts": ts,
                    "controller.encoder_counts": c,
                    "controller.velocity_estimator": e,
                    "status": "ok",
                    "error_rms": ts * (1 + c),
                }
            )
    figures = dict(build_figures(rows, axes, "error_rms"))
    (stem,) = [s for s in figures if "-vs-" in s]
    labels = figures[stem].axes[0].get_legend_handles_labels()[1]
    assert len(labels) == 3
    assert labels[2].endswith("1024, least_squares")
    # a zipped axis whose value repeats (Ts with delays) is one line per distinct value
    rows2 = [
        {"point": i, "name": f"q{i}", "controller.delay": d, "controller.Ts": ts, "status": "ok", "error_rms": d + ts}
        for i, (d, ts) in enumerate([(0.0, 0.01), (0.005, 0.01), (0.0, 0.04), (0.02, 0.04)])
    ]
    axes2 = [
        Axis("controller.delay", (0.0, 0.005, 0.0, 0.02), kind="zip"),
        Axis("controller.Ts", (0.01, 0.01, 0.04, 0.04), kind="zip"),
    ]
    figures2 = dict(build_figures(rows2, axes2, "error_rms"))
    (stem2,) = [s for s in figures2 if "-vs-" in s]
    assert len(figures2[stem2].axes[0].get_legend_handles_labels()[1]) == 2
