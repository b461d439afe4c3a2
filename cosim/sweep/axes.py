"""An axis of a study: one input column and the values it takes.

:class:`Axis` is what the spec hands the figures and the summary: the column's name
as the table has it (``controller.Ts``, ``exchange``), its values in the order the
study gives them, whether it is meant on a log scale, and its kind: a ``grid`` axis
enters the Cartesian product, ``zip`` axes vary together, and a ``random`` axis is
drawn (its values are in the table's rows, not here).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from itertools import pairwise
from typing import Any, TypeGuard

from ..errors import ConfigError

__all__ = ["AXIS_KINDS", "Axis", "is_number", "log_spaced"]

#: The kinds of axis: ``grid`` (Cartesian product), ``zip`` (varies with the other zip axes), ``random`` (drawn).
AXIS_KINDS = ("grid", "zip", "random")


@dataclass(frozen=True)
class Axis:
    """One input column of a study.

    Parameters
    ----------
    name : str
        The column in the table: ``instance.parameter`` (``controller.Ts``), ``exchange`` or ``trajectory``.
    values : tuple
        The values of a grid or zip axis, in the study's order (numbers in the parameter's unit,
        ``controller.Ts`` in s; or names); ``()`` for a random axis, whose values are in the rows.
    log : bool
        Whether the axis is meant on a log scale (a ``log`` range).
    kind : str
        One of :data:`AXIS_KINDS`.
    """

    name: str
    values: tuple[Any, ...]
    log: bool = False
    kind: str = "grid"

    def __post_init__(self) -> None:
        if self.kind not in AXIS_KINDS:
            raise ConfigError(
                f"axis {self.name}: unknown kind {self.kind!r}: use one of {', '.join(AXIS_KINDS)}",
                parameter=self.name,
                value=self.kind,
                reason=f"the kind must be one of {', '.join(AXIS_KINDS)}",
            )
        if self.kind == "random" and self.values:
            raise ConfigError(
                f"axis {self.name}: a random axis has no values of its own (they are in the rows)",
                parameter=self.name,
                value=self.values,
                reason="a random axis has no values of its own",
            )
        if self.kind != "random" and not self.values:
            raise ConfigError(
                f"axis {self.name}: a {self.kind} axis needs at least one value",
                parameter=self.name,
                value=self.values,
                reason="it needs at least one value",
            )


def is_number(value: object) -> TypeGuard[int | float]:
    """Whether ``value`` is a real number (an int or a float, not a bool)."""
    return isinstance(value, int | float) and not isinstance(value, bool)


def log_spaced(values: Iterable[Any]) -> bool:
    """Whether ``values`` look log-spaced: positive numbers spanning a decade or more, evenly spread in log.

    Three or more distinct values are log-spaced when their logarithms are more evenly spaced than
    the values themselves (0.002, 0.005, 0.01, 0.02, 0.04 are; 1, 2, 3, 4 are not); two values are
    when they span two decades or more.
    """
    given = list(values)
    if not all(is_number(v) and math.isfinite(v) for v in given):
        return False
    distinct = sorted({float(v) for v in given})
    if len(distinct) < 2 or distinct[0] <= 0:
        return False
    span = distinct[-1] / distinct[0]
    if len(distinct) == 2:
        return span >= 100.0
    if span < 10.0:
        return False
    logs = [math.log(v) for v in distinct]
    return _spread([b - a for a, b in pairwise(distinct)]) > _spread([b - a for a, b in pairwise(logs)])


def _spread(steps: list[float]) -> float:
    """Coefficient of variation of ``steps`` (all > 0)."""
    mean = sum(steps) / len(steps)
    return math.sqrt(sum((s - mean) ** 2 for s in steps) / len(steps)) / mean
