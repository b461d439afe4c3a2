"""``--fail-if``: a gate says when a point of a sweep fails, and :func:`evaluate` judges the table's rows.

A gate is ``METRIC OP VALUE [when CONDITION [and CONDITION ...]]``: the point fails when
``row[METRIC] OP VALUE`` is true, and only the points whose inputs meet every condition are
judged.  ``OP`` is one of ``< <= > >= == !=``::

    error_rms>0.05
    error_rms_window > 1e-3 when controller.Ts<=0.02 and trajectory==circle
    status!=ok

``METRIC`` is a name of the table's metrics (:data:`cosim.mk_metrics.METRIC_NAMES`) compared with a
number, or ``status`` compared (``==``, ``!=``) with a status name (:data:`.point.STATUSES`).  A
condition compares an input column with a number (``controller.Ts<=0.02``) or, by ``==``/``!=``, with a
name (``exchange==jacobi``).  A point that a gate judges and whose metric has no value (it crashed,
timed out, was rejected, diverged, or the metric is undefined for it) fails that gate, with the reason;
so does a judged point that did not finish (a status other than ``ok``) whatever its metric, since the
metrics of an unfinished run are of the part that ran.  A gate on ``status`` judges the status alone.
"""

from __future__ import annotations

import difflib
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from ..errors import ConfigError
from .axes import is_number
from .point import STATUSES

__all__ = ["OPERATORS", "Condition", "Failure", "Gate", "evaluate", "parse_gate"]

#: The comparisons of a gate and of a condition.
OPERATORS = ("<", "<=", ">", ">=", "==", "!=")
_COMPARE = {
    "<": lambda a, b: a < b,
    "<=": lambda a, b: a <= b,
    ">": lambda a, b: a > b,
    ">=": lambda a, b: a >= b,
    "==": lambda a, b: a == b,
    "!=": lambda a, b: a != b,
}
_CLAUSE = re.compile(r"^(?P<name>[^<>=!\s]+)\s*(?P<op><=|>=|==|!=|<|>)\s*(?P<value>.*)$")
_WHEN = re.compile(r"\s+when\s+")
_AND = re.compile(r"\s+and\s+")
_SYNTAX = "METRIC OP VALUE [when INPUT OP VALUE [and ...]], OP one of < <= > >= == !=, e.g. 'error_rms>0.05'"


@dataclass(frozen=True)
class Condition:
    """``column OP value``: which points a gate judges.

    ``value`` is a float when the text is a number, else the name as given (compared by ``==``/``!=``).
    """

    column: str
    op: str
    value: float | str

    def holds(self, row: Mapping[str, Any]) -> bool:
        """Whether ``row``'s input ``column`` meets the condition (a missing or None input does not).

        Raises :class:`~cosim.errors.ConfigError` when ``<``, ``<=``, ``>``, ``>=`` meet a column
        whose value is a name, not a number.
        """
        actual = row.get(self.column)
        if actual is None:
            return False
        if isinstance(self.value, float) and is_number(actual):
            return bool(_COMPARE[self.op](float(actual), self.value))
        if self.op in ("==", "!="):
            text = self.value if isinstance(self.value, str) else f"{self.value:g}"
            return bool(_COMPARE[self.op](str(actual), text))
        raise ConfigError(
            f"--fail-if condition {self.column}{self.op}{self.value}: {self.column} is {actual!r} in point "
            f"{row.get('point')}, not a number: a name takes == or !=",
            parameter=self.column,
            value=actual,
            reason=f"{self.op} compares numbers",
        )

    def __str__(self) -> str:
        value = self.value if isinstance(self.value, str) else f"{self.value:g}"
        return f"{self.column}{self.op}{value}"


@dataclass(frozen=True)
class Gate:
    """A parsed ``--fail-if``: a point that the conditions ``when`` admit fails when ``metric op bound``.

    ``text`` is the gate as given; ``bound`` is a float, or a status name when ``metric`` is ``status``.
    """

    text: str
    metric: str
    op: str
    bound: float | str
    when: tuple[Condition, ...] = ()

    def applies(self, row: Mapping[str, Any]) -> bool:
        """Whether the gate judges ``row`` (every condition holds)."""
        return all(condition.holds(row) for condition in self.when)

    def violated(self, value: float | int | str) -> bool:
        """Whether a point with this ``value`` of the metric fails the gate."""
        if isinstance(self.bound, str):
            return bool(_COMPARE[self.op](str(value), self.bound))
        return bool(_COMPARE[self.op](float(value), self.bound))


@dataclass(frozen=True)
class Failure:
    """A point that failed a gate.

    ``value`` is the point's value of ``metric`` (None when it has none); ``reason`` is empty when the
    value broke the bound, else it says why the point fails without it (no value, or the run did not
    finish); ``bound`` is the gate's value; ``gate`` the gate's text.
    """

    point: int
    name: str
    gate: str
    metric: str
    op: str
    value: float | int | str | None
    bound: float | str
    reason: str = ""

    @property
    def message(self) -> str:
        """One line: ``error_rms = 0.0712 > 0.05`` or ``error_rms: no value: crashed: worker died``."""
        if self.reason or self.value is None:
            return f"{self.metric}: {self.reason or 'no value'}"
        return f"{self.metric} = {_show(self.value)} {self.op} {_show(self.bound)}"

    def __str__(self) -> str:
        return f"{self.name}: {self.message} (--fail-if {self.gate!r})"


def parse_gate(text: str, metrics: Sequence[str], inputs: Sequence[str]) -> Gate:
    """The gate of ``--fail-if text``.

    Parameters
    ----------
    text : str
        ``METRIC OP VALUE [when CONDITION [and CONDITION ...]]`` (see the module's documentation).
    metrics : sequence of str
        The metric names a gate may name (besides ``status``).
    inputs : sequence of str
        The input columns a condition may name.

    Raises
    ------
    ConfigError
        An empty text, an unknown metric or input, a bad operator, a malformed number, or a name
        compared by ``<``, ``<=``, ``>``, ``>=``: one line naming what is wrong and what is allowed.
    """
    given = text.strip()
    if not given:
        raise ConfigError(f"empty --fail-if: give {_SYNTAX}", parameter="fail-if", value=text, reason="it is empty")
    head, *rest = _WHEN.split(given, maxsplit=1)
    for word in ("when", "and"):
        if given.endswith(f" {word}") or given.startswith(f"{word} "):
            raise ConfigError(f"--fail-if {given!r}: {word!r} needs a condition: give {_SYNTAX}", parameter="fail-if")
    metric, op, raw = _clause(head, given)
    bound = _bound(metric, op, raw, given, metrics)
    conditions: list[Condition] = []
    if rest:
        for part in _AND.split(rest[0]):
            column, cop, craw = _clause(part, given)
            if column not in inputs:
                raise _unknown("input", column, given, inputs)
            conditions.append(Condition(column, cop, _condition_value(column, cop, craw, given)))
    return Gate(given, metric, op, bound, tuple(conditions))


def evaluate(gates: Sequence[Gate], rows: Sequence[Mapping[str, Any]]) -> list[Failure]:
    """The failures of ``rows`` (the table's rows) against ``gates``, point by point, gate by gate.

    A row that a gate's conditions exclude is not judged by it; a judged row whose metric is
    None, missing or not finite fails, with the row's status and reason as the reason; so does a
    judged row whose status is not ``ok``.  A condition that orders a column holding names raises
    :class:`~cosim.errors.ConfigError`: to refuse such a gate before running anything, call
    :meth:`Gate.applies` on the planned points' inputs.
    """
    failures: list[Failure] = []
    for row in rows:
        for gate in gates:
            if not gate.applies(row):
                continue
            value = row.get(gate.metric)
            if gate.metric == "status":
                if gate.violated(str(value)):
                    failures.append(_failure(row, gate, str(value)))
            elif value is None or not is_number(value) or not math.isfinite(value):
                failures.append(_failure(row, gate, None, _no_value(row, gate.metric, value)))
            elif row.get("status", "ok") != "ok":
                failures.append(_failure(row, gate, value, _unfinished(row, value)))
            elif gate.violated(value):
                failures.append(_failure(row, gate, value))
    return failures


def _failure(row: Mapping[str, Any], gate: Gate, value: float | int | str | None, reason: str = "") -> Failure:
    name = str(row.get("name", row.get("point")))
    return Failure(int(row["point"]), name, gate.text, gate.metric, gate.op, value, gate.bound, reason)


def _no_value(row: Mapping[str, Any], metric: str, value: object) -> str:
    """Why ``row`` has no ``metric``: ``no value: crashed: worker died: signal 11``."""
    status, reason = str(row.get("status", "")), str(row.get("reason", "") or "")
    if value is not None:
        what = f"no value ({value!r})"
    elif metric not in row:
        what = "no value (not in the table)"
    else:
        what = "no value"
    if status and status != "ok":
        return f"{what}: {status}: {reason}" if reason else f"{what}: {status}"
    return f"{what}: {reason}" if reason else what


def _unfinished(row: Mapping[str, Any], value: float | int) -> str:
    """Why a value of a run that did not finish does not count: ``failed: diverged (value 0.01 of part of the run)``."""
    reason = str(row.get("reason", "") or "")
    status = f"{row.get('status')}: {reason}" if reason else str(row.get("status"))
    return f"{status} (the value {_show(value)} is of the part that ran)"


def _clause(part: str, given: str) -> tuple[str, str, str]:
    """``name``, ``op``, ``value`` text of ``name OP value``."""
    match = _CLAUSE.match(part.strip())
    if part.strip()[:1] in ("<", ">", "=", "!"):
        raise ConfigError(f"--fail-if {given!r}: no name before {part.strip()!r}: give {_SYNTAX}", parameter="fail-if")
    if match is None:
        found = re.search(r"[<>=!~]+", part)
        what = f"bad operator {found.group()!r}" if found else "no comparison"
        raise ConfigError(
            f"--fail-if {given!r}: {what} in {part.strip()!r}: use one of {' '.join(OPERATORS)}",
            parameter="fail-if",
            value=given,
            reason=f"the operator must be one of {' '.join(OPERATORS)}",
        )
    name, op, raw = match["name"], match["op"], match["value"].strip()
    if raw[:1] in ("<", ">", "=", "!"):
        bad = op + re.match(r"[<>=!]+", raw).group()  # type: ignore[union-attr]  # raw starts with one
        raise ConfigError(
            f"--fail-if {given!r}: bad operator {bad!r} in {part.strip()!r}: use one of {' '.join(OPERATORS)}",
            parameter="fail-if",
            value=given,
            reason=f"the operator must be one of {' '.join(OPERATORS)}",
        )
    if not raw or any(c.isspace() for c in raw):
        what = "no value" if not raw else f"malformed value {raw!r}"
        raise ConfigError(f"--fail-if {given!r}: {what} after {name}{op}: give {_SYNTAX}", parameter="fail-if")
    return name, op, raw


def _bound(metric: str, op: str, raw: str, given: str, metrics: Sequence[str]) -> float | str:
    if metric == "status":
        if op not in ("==", "!="):
            raise ConfigError(
                f"--fail-if {given!r}: status is compared by == or !=, not {op}",
                parameter="fail-if",
                value=given,
                reason="status takes == or !=",
            )
        if raw not in STATUSES:
            raise _unknown("status", raw, given, STATUSES)
        return raw
    if metric not in metrics:
        raise _unknown("metric", metric, given, ["status", *metrics])
    return _number(raw, f"{metric}{op}", given)


def _condition_value(column: str, op: str, raw: str, given: str) -> float | str:
    try:
        return _number(raw, f"{column}{op}", given)
    except ConfigError:
        if not re.fullmatch(r"[A-Za-z_][\w.\-]*", raw):
            raise
    if op not in ("==", "!="):
        raise ConfigError(
            f"--fail-if {given!r}: {column}{op}{raw}: {op} compares numbers; a name such as {raw!r} takes == or !=",
            parameter=column,
            value=raw,
            reason=f"{op} compares numbers",
        )
    return raw  # a name: exchange==jacobi, trajectory==circle


def _number(raw: str, after: str, given: str) -> float:
    try:
        value = float(raw)
    except ValueError:
        value = math.nan
    if math.isnan(value):
        raise ConfigError(
            f"--fail-if {given!r}: malformed number {raw!r} after {after}: give a number such as 0.05 or 1e-3",
            parameter="fail-if",
            value=raw,
            reason="it must be a number",
        )
    return value


def _unknown(what: str, name: str, given: str, names: Sequence[str]) -> ConfigError:
    valid = list(dict.fromkeys(names))  # a caller may name status among the metrics too
    close = [v for v in valid if v.endswith(f".{name}")] or difflib.get_close_matches(name, valid, n=1)
    hint = f" (did you mean {close[0]}?)" if close else ""
    return ConfigError(
        f"--fail-if {given!r}: unknown {what} {name!r}{hint}: use one of {', '.join(valid)}",
        parameter="fail-if",
        value=name,
        reason=f"the {what} must be one of {', '.join(valid)}",
    )


def _show(value: float | int | str) -> str:
    return value if isinstance(value, str) else f"{value:.6g}"
